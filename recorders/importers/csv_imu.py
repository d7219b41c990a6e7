"""CSV IMU logs -> ``/imu`` (and ``/imu/mag`` when magnetometer columns exist).

Columns are found from the header (names such as ``Gyroscope X (deg/s)``, ``acc_y [g]``,
``Time (s)``: kind from ``acc``/``gyr``/``mag``/``time``, axis from a separate ``x``/``y``/``z``
token, unit from the brackets) or, for header-less files, from a **column mapping**
``name:unit,...`` (``--columns``), names ``ax ay az gx gy gz mx my mz t`` and ``-`` (ignored):

* acceleration (specific force): ``g`` (x 9.80665) or ``m/s2``
* angular rate: ``deg/s`` or ``rad/s``;  magnetic field: ``uT``, ``nT``, ``T``, ``G``, ``mG``
* time: relative device time ``s``, ``ms``, ``us``, ``ns``; absolute ``unix`` (UTC seconds) or
  ``gpst`` (GPS time as Unix-style seconds, RTKLIB's convention)

Vectors are stored in the sensor's own axes as logged (``/imu`` is "device frame as output").

Time: absolute time columns are used as they are (GPST -> UTC with the leap seconds). Relative
device time with an RTKLIB time-tag file beside the log (``<log>.tag``) is mapped to GPST by a
least-squares line through (device time, host receive time) of every line — the receive time of
a line is the middle of the interval between the two tag entries around its last byte — so the
device clock's rate and offset are estimated and the 16 ms host-tick quantisation averages out
(the residual is reported). The unknown transport latency (USB, a few ms) is not removed. Without
a tag file, relative time starts at ``--start`` (default: the Unix epoch).

Partial lines: a stream capture can start in the middle of a line, so with a time-tag file (and
in the ``rtklib-imu`` preset) the **first line is always discarded**; a last line without a line
end is discarded too; rows with a wrong number of fields or unparsable numbers are skipped and
counted.

Presets (``--preset``):

* ``rtklib-imu``: rtklibexplorer/GNSS_IMU ``imu_*.csv`` (TDK ICM45686 through RTKLIB):
  no header, ``ax,ay,az`` g, ``gx,gy,gz`` deg/s, ``t`` ms since power-up, with ``.tag``.
* ``rtklib-imu-sf``: the author's converted ``imu_*_sf.csv``: GPST Unix-style seconds, g,
  rad/s, four unused columns (zero-phase low-pass filtered: prefer the raw log).
* ``xio-fusion``: x-io Fusion ``sensor_data.csv``: header ``Time (s)``, gyroscope deg/s,
  accelerometer g, magnetometer uT; relative time.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorders.importers.base import (
    Collected,
    ImporterError,
    ImportOptions,
    gpst_unix_ns_to_utc_ns,
)
from recorders.importers.timetag import original_offsets, read_timetag, tagged_path
from recorders.messages import Imu, MagneticField

G0_MPS2 = 9.80665

ACCEL_UNITS = {"g": G0_MPS2, "m/s2": 1.0, "m/s^2": 1.0, "mps2": 1.0, "m/s²": 1.0}
GYRO_UNITS = {"deg/s": np.pi / 180.0, "dps": np.pi / 180.0, "°/s": np.pi / 180.0,
              "deg": np.pi / 180.0, "rad/s": 1.0, "radps": 1.0}
MAG_UNITS = {"ut": 1e-6, "µt": 1e-6, "nt": 1e-9, "t": 1.0, "g": 1e-4, "gauss": 1e-4,
             "mg": 1e-7}
TIME_UNITS = {"s": 1e9, "ms": 1e6, "us": 1e3, "ns": 1.0, "unix": None, "gpst": None}
NAMES = ("ax", "ay", "az", "gx", "gy", "gz", "mx", "my", "mz", "t", "-")


@dataclass(frozen=True)
class CsvLayout:
    """A known CSV layout: column mapping (None: read the header), delimiter, whether the
    first line is discarded, and a description."""

    columns: str | None
    delimiter: str = ","
    skip_first_line: bool = False
    description: str = ""


PRESETS: dict[str, CsvLayout] = {
    "rtklib-imu": CsvLayout("ax:g,ay:g,az:g,gx:deg/s,gy:deg/s,gz:deg/s,t:ms", ",", True,
                            "rtklibexplorer imu_*.csv: g, deg/s, ms since power-up, .tag"),
    "rtklib-imu-sf": CsvLayout("t:gpst,ax:g,ay:g,az:g,gx:rad/s,gy:rad/s,gz:rad/s,-,-,-,-", ",",
                               False, "rtklibexplorer imu_*_sf.csv (converted, filtered)"),
    "xio-fusion": CsvLayout(None, ",", False,
                            "x-io Fusion sensor_data.csv: Time (s), deg/s, g, uT"),
}


def parse_columns(spec: str) -> list[tuple[str, str]]:
    """``"ax:g,ay:g,...,t:ms"`` -> [(name, unit), ...]; raises ImporterError when malformed."""
    out = []
    for item in spec.split(","):
        item = item.strip()
        name, _, unit = item.partition(":")
        name, unit = name.strip().lower(), unit.strip()
        if name not in NAMES:
            raise ImporterError(f"--columns: unknown column {name!r} (use {' '.join(NAMES)})")
        if name != "-":
            _scale(name, unit)
        out.append((name, unit))
    have = {n for n, _ in out}
    missing = [n for n in ("ax", "ay", "az", "gx", "gy", "gz", "t") if n not in have]
    if missing:
        raise ImporterError(f"--columns needs {', '.join(missing)}")
    return out


def _scale(name: str, unit: str) -> float | None:
    u = unit.strip()
    table = {"a": ACCEL_UNITS, "g": GYRO_UNITS, "m": MAG_UNITS, "t": TIME_UNITS}[name[0]]
    key = u.lower() if name[0] in "mt" else u
    if name[0] == "a":
        key = u.replace(" ", "")
    if key not in table:
        raise ImporterError(f"column {name}: unknown unit {unit!r} (one of {', '.join(table)})")
    return table[key]


_AXIS = re.compile(r"(?:^|[\s_.\-])([xyz])(?=$|[\s_.\-(\[])")
_UNIT = re.compile(r"[(\[]\s*([^)\]]+?)\s*[)\]]")


def header_columns(cells: list[str]) -> list[tuple[str, str]] | None:
    """Column mapping from header names, or None if the header is not an IMU header."""
    out = []
    for cell in cells:
        low = cell.strip().lower()
        unit_m = _UNIT.search(low)
        unit = unit_m.group(1) if unit_m else ""
        bare = _UNIT.sub("", low).strip()
        if bare in ("t", "time", "timestamp") or bare.startswith("time"):
            out.append(("t", unit or "s"))
            continue
        kind = ("a" if "acc" in bare else "g" if "gyr" in bare else "m" if "mag" in bare
                else None)
        axis = _AXIS.search(bare)
        if kind is None or axis is None:
            out.append(("-", ""))
            continue
        default = {"a": "m/s2", "g": "rad/s", "m": "uT"}[kind]
        unit = unit.replace("^", "").replace("²", "2") if kind == "a" else unit
        unit = {"deg": "deg/s", "dps": "deg/s", "m/s2": "m/s2"}.get(unit, unit)
        out.append((kind + axis.group(1), unit or default))
    names = [n for n, _ in out]
    if not all(n in names for n in ("ax", "ay", "az", "gx", "gy", "gz")):
        return None
    return out


def sniff_layout(head: bytes) -> str | None:
    """Preset name that fits the first bytes of a file, ``"header"`` for an IMU header that
    :func:`header_columns` understands, or None."""
    try:
        text = head.decode("ascii")
    except UnicodeDecodeError:
        return None
    lines = [ln.strip() for ln in text.splitlines()[:-1] if ln.strip()][:20]
    if not lines:
        return None
    first = lines[0].split(",")
    if first[0].strip().lower().startswith("time") and header_columns(first) is not None:
        return "xio-fusion" if "Gyroscope X (deg/s)" in lines[0] else "header"
    if header_columns(first) is not None:
        return "header"
    body = lines[1:] or lines
    rows = [ln.split(",") for ln in body]
    try:
        values = [[float(c) for c in r] for r in rows]
    except ValueError:
        return None
    widths = {len(r) for r in values}
    if widths == {7} and all(float(r[6]).is_integer() for r in values):
        return "rtklib-imu"
    if widths == {11} and all(1e9 < r[0] < 4e9 for r in values):
        return "rtklib-imu-sf"
    return None


def _parse_rows(lines: list[bytes], ncol: int, delimiter: str) -> tuple[np.ndarray, np.ndarray]:
    """Float rows of the lines with exactly ``ncol`` numeric fields; (values, kept indices)."""
    sep = delimiter.encode()
    vals, keep = [], []
    for i, line in enumerate(lines):
        cells = line.strip().split(sep)
        if len(cells) != ncol:
            continue
        try:
            vals.append([float(c) for c in cells])
        except ValueError:
            continue
        keep.append(i)
    return np.array(vals, np.float64).reshape(len(vals), ncol), np.array(keep, np.int64)


def fit_device_clock(dev_ms: np.ndarray, rx_ms: np.ndarray) -> tuple[float, float, float]:
    """Least-squares ``rx = a + b * (dev - dev[0])`` (ms), one pass rejecting residuals beyond
    5 sigma (a line delayed by a host stall); returns (a, b, residual std)."""
    x = dev_ms - dev_ms[0]
    ok = np.isfinite(rx_ms)
    a = b = 0.0
    for _ in range(2):
        A = np.column_stack([np.ones(ok.sum()), x[ok]])
        (a, b), *_ = np.linalg.lstsq(A, rx_ms[ok], rcond=None)
        r = rx_ms - (a + b * x)
        sd = float(np.std(r[ok]))
        ok = ok & (np.abs(r) <= max(5 * sd, 1.0))
    return float(a), float(b), float(np.std((rx_ms - (a + b * x))[ok]))


def import_csv_imu(path: Path, out: Collected, opts: ImportOptions,
                   preset: str | None = None) -> None:
    """Read one CSV IMU log into ``out`` (see the module docstring)."""
    path = Path(path)
    preset = preset or opts.preset
    layout = PRESETS.get(preset) if preset else None
    if preset and layout is None:
        raise ImporterError(f"unknown CSV preset {preset!r} (one of {', '.join(PRESETS)})")
    data = path.read_bytes()
    delimiter = layout.delimiter if layout else ","
    lines = data.split(b"\n")
    tail = lines.pop()  # after the last line end: a partial line (or empty)
    if tail.strip():
        out.note(f"{path.name}: last line has no line end (partial): discarded")
    spec = opts.columns or (layout.columns if layout else None)
    first = 0
    if spec is None:
        header = lines[0].decode("utf-8", "replace").strip().split(delimiter) if lines else []
        mapping = header_columns(header)
        if mapping is None:
            raise ImporterError(f"{path}: no IMU header (ax..gz columns); give --columns")
        first = 1
    else:
        mapping = parse_columns(spec)
    tag_path = tagged_path(path)
    tag = read_timetag(tag_path) if tag_path else None
    skip_first = (layout.skip_first_line if layout else False) or (tag is not None and first == 0)
    if skip_first and lines:
        out.note(f"{path.name}: first line discarded (a stream capture can start mid-line)")
        first = max(first, 1)
    vals, keep = _parse_rows(lines[first:], len(mapping), delimiter)
    keep = keep + first
    bad = len(lines) - first - len(keep)
    if bad:
        out.note(f"{path.name}: {bad} malformed rows skipped")
    if not len(vals):
        raise ImporterError(f"{path}: no IMU rows with {len(mapping)} numeric fields")
    col = {name: vals[:, i] for i, (name, _) in enumerate(mapping) if name != "-"}
    unit = {name: u for name, u in mapping}
    accel = np.column_stack([col[k] * _scale(k, unit[k]) for k in ("ax", "ay", "az")])
    gyro = np.column_stack([col[k] * _scale(k, unit[k]) for k in ("gx", "gy", "gz")])
    t = col["t"]
    tunit = unit["t"].lower()
    log_ns = None
    if tunit == "unix":
        stamp = np.round(t * 1e9).astype(np.int64)
    elif tunit == "gpst":
        stamp = gpst_unix_ns_to_utc_ns(np.round(t * 1e9).astype(np.int64))
    elif tag is not None:
        dev_ms = t * TIME_UNITS[tunit] / 1e6
        ends, converted = original_offsets(data, tag)
        if converted:
            out.note(f"{path.name}: CR/LF line ends were converted to LF after logging; "
                     "tag offsets corrected")
        lo, hi = tag.receive_interval_ms(ends[keep])
        a, b, sd = fit_device_clock(dev_ms, 0.5 * (lo + hi))
        gpst = tag.start_gpst_unix_ns + np.round((a + b * (dev_ms - dev_ms[0])) * 1e6).astype(
            np.int64)
        stamp = gpst_unix_ns_to_utc_ns(gpst)
        log_ns = tag.tick_utc_ns(np.where(np.isfinite(hi), hi, lo))
        out.note(f"{path.name}: device clock fitted to {tag_path.name}: offset {a:.1f} ms, "
                 f"rate {(b - 1) * 1e6:+.1f} ppm, residual {sd:.1f} ms (host tick quantisation)")
    else:
        start = opts.start_utc_ns if opts.start_utc_ns is not None else 0
        stamp = start + np.round((t - t[0]) * TIME_UNITS[tunit]).astype(np.int64)
        if opts.start_utc_ns is None:
            out.note(f"{path.name}: relative time only: starts at the Unix epoch (use --start)")
    back = int(np.sum(np.diff(stamp) <= 0))
    if back:
        out.note(f"{path.name}: {back} samples not after the previous one (kept, sorted)")
    n = len(stamp)
    out.add_columns("/imu", Imu, {"stamp_ns": stamp, "accel_mps2": accel, "gyro_radps": gyro,
                                  "orientation_xyzw": np.full((n, 4), np.nan)}, log_ns)
    if all(k in col for k in ("mx", "my", "mz")):
        mag = np.column_stack([col[k] * _scale(k, unit[k]) for k in ("mx", "my", "mz")])
        out.add_columns("/imu/mag", MagneticField, {"stamp_ns": stamp, "field_T": mag}, log_ns)
