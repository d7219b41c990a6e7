"""RINEX 2.x/3.x observation files -> ``/gnss/raw``; navigation files -> ``/gnss/ephemeris``.

Observation reader (hand-written, no xarray): header ``# / TYPES OF OBSERV`` (2.x) or
``SYS / # / OBS TYPES`` (3.x), ``TIME OF FIRST OBS`` (time system), then epochs. One
:class:`~recorders.messages.GnssRaw` per epoch with flag 0 or 1, one row per satellite and
signal: pseudorange ``C``/``P`` (m), carrier phase ``L`` (cycles), Doppler ``D`` (Hz, positive
when approaching, as RINEX) and signal strength ``S`` (taken as dB-Hz). Signal codes are
RINEX 3 (``1C``, ``5Q``...); for RINEX 2 the code letter is ``C`` for C/A-code observables
(``C1``, and ``L1``/``D1``/``S1`` with them) and ``P`` for P-code ones (``P1``, ``P2``;
``L2``/``D2``/``S2`` go with ``P2`` when the file has it). Blank or zero values are NaN; event
records (flags 2-5) and cycle-slip records (6) are skipped; a malformed epoch is skipped and
counted, never fatal.

Time: the epoch time is in the file's time system (``GPS`` by default; ``GLO`` = UTC + 3 h,
``GAL``/``QZS``/``IRN`` = GPST, ``BDT`` = GPST - 14 s, ``UTC``) and is converted to UTC for
``stamp_ns``; ``week``/``rcv_tow_s`` are GPS time.

Navigation files are read by :func:`recorders.rinex.read_rinex_nav` (GPS LNAV records); each
ephemeris is stamped at the start of its fit interval (toe - fit/2), the earliest time a receiver
could have used it. Files compressed with gzip, bzip2 or zip (one member) are read transparently;
Hatanaka-compressed (CRINEX, ``.crx``/``.??d``) and Unix-compress (``.Z``) files are not decoded.
"""

from __future__ import annotations

import bz2
import gzip
import io
import math
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimators.gnss.time import GPS_EPOCH_UNIX_NS, WEEK_NS, gps_calendar_to_week_tow, gps_to_utc_ns
from recorders import rinex
from recorders.importers.base import (
    Collected,
    ImporterError,
    ImportOptions,
    gpst_unix_ns_to_utc_ns,
    utc_ns_to_gpst_unix_ns,
)
from recorders.messages import Ephemeris, GnssRaw, GpsIono

TIME_SYSTEM_TO_GPST_S = {"GPS": 0.0, "GAL": 0.0, "QZS": 0.0, "IRN": 0.0, "BDT": 14.0}


def read_bytes(path: Path) -> bytes:
    """File content, decompressing gzip / bzip2 / single-member zip (by magic bytes)."""
    raw = Path(path).read_bytes()
    if raw[:2] == b"\x1f\x8b":
        return gzip.decompress(raw)
    if raw[:3] == b"BZh":
        return bz2.decompress(raw)
    if raw[:4] == b"PK\x03\x04":
        with zipfile.ZipFile(io.BytesIO(raw)) as z:
            names = [n for n in z.namelist() if not n.endswith("/")]
            if len(names) != 1:
                raise ImporterError(f"{path}: zip with {len(names)} members (need exactly 1)")
            return z.read(names[0])
    return raw


def rinex_kind(head: bytes) -> str | None:
    """``"obs"``, ``"nav"``, ``"crinex"`` or None from the first header line."""
    first = head.split(b"\n", 1)[0].decode("ascii", "replace")
    label = first[60:].strip()
    if label.startswith("CRINEX VERS"):
        return "crinex"
    if not label.startswith("RINEX VERSION / TYPE"):
        return None
    kind = first[20:21].upper()
    if kind == "O":
        return "obs"
    if kind in ("N", "G", "H", "L", "E", "Q", "C", "J", "I") or "NAV" in first[20:60].upper():
        return "nav"
    return None


@dataclass
class ObsFile:
    """Decoded observation file: epochs (GnssRaw), header facts and counters."""

    version: float
    time_system: str
    epochs: list[GnssRaw] = field(default_factory=list)
    skipped_epochs: int = 0
    event_records: int = 0
    obs_types: dict[str, list[str]] = field(default_factory=dict)


def _num(text: str) -> float:
    s = text.strip()
    if not s:
        return math.nan
    try:
        v = float(s.replace("D", "E"))
    except ValueError:
        return math.nan
    return math.nan if v == 0.0 else v


def _signal_groups(system: str, types: list[str], v2: bool) -> list[tuple[str, dict[str, int]]]:
    """[(signal code, {kind letter: column index})] for one system's observation types."""
    groups: dict[str, dict[str, int]] = {}
    if not v2:
        for i, t in enumerate(types):
            if len(t) >= 3 and t[0] in "CLDS":
                groups.setdefault(t[1:3], {})[t[0]] = i
        return list(groups.items())
    ranges: dict[str, str] = {}  # band -> attribute of the row carrying L/D/S
    for t in types:
        if len(t) >= 2 and t[0] in "CP":
            band = t[1]
            attr = "C" if t[0] == "C" else "P"
            prefer = "C" if band == "1" else "P"
            if band not in ranges or attr == prefer:
                ranges[band] = attr
    for i, t in enumerate(types):
        if len(t) < 2:
            continue
        kind, band = t[0], t[1]
        if kind in "CP":
            groups.setdefault(band + ("C" if kind == "C" else "P"), {})["C"] = i
        elif kind in "LDS":
            groups.setdefault(band + ranges.get(band, "C"), {})[kind] = i
    return list(groups.items())


def _header(lines: list[str]) -> tuple[float, str, dict[str, list[str]], int]:
    first = lines[0]
    try:
        version = float(first[:9])
    except ValueError as exc:
        raise ImporterError("not a RINEX file (no version in the first line)") from exc
    file_sys = (first[40:41] or "G").strip().upper() or "G"
    types: dict[str, list[str]] = {}
    v2_types: list[str] = []
    v2_count = 0
    last_sys = ""
    time_system = ""
    end = None
    for i, line in enumerate(lines):
        label = line[60:].strip()
        if label == "# / TYPES OF OBSERV":
            if line[:6].strip():
                v2_count = int(line[:6])
            v2_types += line[6:60].split()
        elif label == "SYS / # / OBS TYPES":
            if line[0] != " ":
                last_sys = line[0]
                types[last_sys] = []
            types.setdefault(last_sys, []).extend(line[7:60].split())
        elif label == "TIME OF FIRST OBS":
            m = re.search(r"GPS|GLO|GAL|BDT|QZS|IRN|UTC", line[40:60].upper())
            time_system = m.group(0) if m else ""
        elif label == "END OF HEADER":
            end = i
            break
    if end is None:
        raise ImporterError("no END OF HEADER line")
    if version < 3:
        v2_types = v2_types[:v2_count] if v2_count else v2_types
        types = {s: v2_types for s in "GRESCJI"}
    if not time_system:
        time_system = {"R": "GLO", "E": "GAL", "C": "BDT", "J": "QZS"}.get(file_sys, "GPS")
    return version, time_system, types, end


def _epoch_ns(fields: tuple, time_system: str) -> tuple[int, int, float]:
    """(UTC ns, GPS week, GPS tow) of an epoch written in ``time_system``."""
    y, mo, d, h, mi, s = fields
    week, tow = gps_calendar_to_week_tow(y, mo, d, h, mi, 0.0)
    gps_ns = GPS_EPOCH_UNIX_NS + week * WEEK_NS + round(tow * 1e9) + round(s * 1e9)
    if time_system in ("GLO", "UTC"):  # GLONASS time = UTC(SU) + 3 h; GPST = UTC + leap s
        utc = gps_ns - (3 * 3600 * 1_000_000_000 if time_system == "GLO" else 0)
        gps_ns = utc_ns_to_gpst_unix_ns(utc)
    else:
        gps_ns += round(TIME_SYSTEM_TO_GPST_S.get(time_system, 0.0) * 1e9)
    utc_ns = gpst_unix_ns_to_utc_ns(gps_ns)
    rel = gps_ns - GPS_EPOCH_UNIX_NS
    return utc_ns, rel // WEEK_NS, (rel % WEEK_NS) / 1e9


def _make_epoch(utc_ns: int, week: int, tow: float, sats: list[str], obs: list[list[float]],
                types: dict[str, list[str]], v2: bool, groups_cache: dict) -> GnssRaw:
    system, prn, signal, pr, cp, do, cn0 = [], [], [], [], [], [], []
    for sat, values in zip(sats, obs, strict=True):
        sys_ = sat[0] if sat[0] != " " else "G"
        if sys_ not in groups_cache:
            groups_cache[sys_] = _signal_groups(sys_, types.get(sys_, []), v2)
        for code, idx in groups_cache[sys_]:
            row = [values[idx[k]] if k in idx and idx[k] < len(values) else math.nan
                   for k in "CLDS"]
            if all(math.isnan(v) for v in row):
                continue
            system.append(ord(sys_))
            prn.append(int(sat[1:3]))
            signal.append(code)
            pr.append(row[0])
            cp.append(row[1])
            do.append(row[2])
            cn0.append(row[3])
    n = len(prn)
    return GnssRaw(utc_ns, tow, int(week), np.array(system, np.uint8), np.array(prn, np.uint8),
                   signal, np.array(pr), np.array(cp), np.array(do), np.array(cn0),
                   np.full(n, np.nan), np.full(n, np.nan))


def read_rinex_obs(text: str) -> ObsFile:
    """Parse a RINEX 2.x/3.x observation file (text)."""
    lines = text.splitlines()
    if not lines:
        raise ImporterError("empty file")
    version, tsys, types, end = _header(lines)
    out = ObsFile(version, tsys, obs_types=types)
    v2 = version < 3
    cache: dict = {}
    i = end + 1
    n_lines = len(lines)
    while i < n_lines:
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        try:
            if v2:
                i = _v2_epoch(lines, i, out, types, cache)
            else:
                i = _v3_epoch(lines, i, out, types, cache)
        except (ValueError, IndexError):
            out.skipped_epochs += 1
            i += 1
    return out


def _v2_epoch(lines, i, out: ObsFile, types, cache) -> int:
    line = lines[i].ljust(80)
    flag = int(line[28:29] or 0) if line[28:29].strip() else 0
    n = int(line[29:32])
    if flag > 1:
        out.event_records += 1
        return i + 1 + n  # flags 2-5: n special lines; 6: n cycle-slip satellite records
    yy = int(line[1:3])
    fields = (yy + (2000 if yy < 80 else 1900), int(line[4:6]), int(line[7:9]),
              int(line[10:12]), int(line[13:15]), float(line[15:26]))
    sats_text = line[32:68]
    extra = max(0, math.ceil(n / 12) - 1)  # 12 satellites per line, continued below
    for k in range(extra):
        sats_text += lines[i + 1 + k].ljust(80)[32:68]
    j = i + 1 + extra
    sats = [sats_text[3 * k:3 * k + 3] for k in range(n)]
    ntypes = len(types["G"])
    per_sat = max(1, math.ceil(ntypes / 5))
    obs = []
    for _s in range(n):
        text = "".join(lines[j + k].ljust(80)[:80] for k in range(per_sat))
        j += per_sat
        obs.append([_num(text[16 * k:16 * k + 14]) for k in range(ntypes)])
    utc, week, tow = _epoch_ns(fields, out.time_system)
    out.epochs.append(_make_epoch(utc, week, tow, sats, obs, types, True, cache))
    return j


def _v3_epoch(lines, i, out: ObsFile, types, cache) -> int:
    line = lines[i]
    if not line.startswith(">"):
        out.skipped_epochs += 1
        j = i + 1
        while j < len(lines) and not lines[j].startswith(">"):
            j += 1
        return j
    flag = int(line[31:32]) if line[31:32].strip() else 0
    n = int(line[32:35])
    if flag > 1:
        out.event_records += 1
        return i + 1 + n
    fields = (int(line[2:6]), int(line[7:9]), int(line[10:12]), int(line[13:15]),
              int(line[16:18]), float(line[18:29]))
    sats, obs = [], []
    for k in range(n):
        rec = lines[i + 1 + k]
        if rec.startswith(">"):
            raise ValueError("epoch shorter than its satellite count")
        sat = rec[:3]
        nt = len(types.get(sat[0], []))
        sats.append(sat)
        obs.append([_num(rec[3 + 16 * m:3 + 16 * m + 14]) for m in range(nt)])
    utc, week, tow = _epoch_ns(fields, out.time_system)
    out.epochs.append(_make_epoch(utc, week, tow, sats, obs, types, False, cache))
    return i + 1 + n


def import_rinex(path: Path, out: Collected, opts: ImportOptions) -> None:
    """Import an observation or navigation file (kind from its header)."""
    path = Path(path)
    data = read_bytes(path)
    kind = rinex_kind(data[:200])
    if kind == "obs":
        obs = read_rinex_obs(data.decode("ascii", "replace"))
        out.add("/gnss/raw", obs.epochs)
        rows = sum(len(e.prn) for e in obs.epochs)
        extra = [f"{obs.skipped_epochs} malformed epochs skipped"] if obs.skipped_epochs else []
        extra += [f"{obs.event_records} event records skipped"] if obs.event_records else []
        out.note(f"{path.name}: RINEX {obs.version:.2f} obs, {len(obs.epochs)} epochs, {rows} "
                 f"signal rows, time system {obs.time_system}"
                 + (f" ({', '.join(extra)})" if extra else ""))
        return
    if kind == "nav":
        import tempfile

        with tempfile.NamedTemporaryFile(suffix=".rnx") as tmp:  # reader takes a path
            tmp.write(data)
            tmp.flush()
            try:
                nav = rinex.read_rinex_nav(tmp.name)
            except rinex.RinexError as exc:
                raise ImporterError(f"{path}: {exc}") from None
        msgs = []
        for e in nav.ephemerides:
            t_ns = gps_to_utc_ns(e.week, e.toe_s - e.fit_interval_h * 1800.0)
            msgs.append(Ephemeris(int(t_ns), e))
        out.add("/gnss/ephemeris", msgs)
        if msgs and nav.iono_alpha and nav.iono_beta:
            first = min(m.stamp_ns for m in msgs)
            out.add("/gnss/iono", [GpsIono(first, nav.iono_alpha, nav.iono_beta, "rinex")])
        out.note(f"{path.name}: RINEX {nav.version:.2f} nav, {len(msgs)} GPS ephemerides"
                 + ("" if nav.iono_alpha and nav.iono_beta else ", no GPS Klobuchar α/β")
                 + (f", {nav.skipped_records} records skipped" if nav.skipped_records else "")
                 + ("" if msgs else " (no GPS records)"))
        return
    raise ImporterError(f"{path}: not a RINEX observation or navigation file")
