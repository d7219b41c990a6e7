"""Format detection (content first, then name) and directory planning.

:func:`detect_file` looks at a file's first bytes: RINEX header labels, RTKLIB time-tag magic,
an RTKLIB ``.pos`` column line, MT Manager ``//`` headers, CSV IMU layouts, then counts valid
UBX, NMEA and Xsens Xbus frames (checksums verified). The name only breaks ties. A readable file
that matches nothing is ``raw`` (kept as bytes).

:func:`plan_directory` detects every file of a directory (recursively) and pairs logs with their
time-tag files. Files that are not data (README, LICENSE, gpsd ``.chk``...) and empty files are
skipped with a note; other undecodable files are kept raw, as when named explicitly. A converted
copy (``imu_1730_sf.csv`` beside ``imu_1730.csv``) is skipped in favour of the raw log. A
directory laid out like rtklibexplorer/GNSS_IMU (``imu_*.csv`` + ``.tag`` and an RTKLIB ``.pos``)
gets the ``rtklibexplorer`` preset: ``.pos`` heights are above MSL, geoid height N = -21.387 m
(overridable with ``--geoid-height``).
"""

from __future__ import annotations

import bz2
import gzip
import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

from recorders import ubx, xsens
from recorders.importers.csv_imu import sniff_layout
from recorders.importers.mtmanager import looks_like_export
from recorders.importers.nmea import is_android_nmea
from recorders.importers.rinex_obs import rinex_kind
from recorders.importers.rtklib_pos import looks_like_pos
from recorders.importers.timetag import MAGIC as TAG_MAGIC

HEAD_BYTES = 64 * 1024
RTKLIBEXPLORER_GEOID_HEIGHT_M = -21.387  # ../shared/data/SOURCES.md: hMSL; ellipsoidal = h - 21.387


@dataclass
class Detection:
    """``format`` (a key of :data:`recorders.importers.FORMATS`, ``"timetag"`` for a companion
    file, ``"skip"`` for non-data in a directory), CSV ``preset`` and a one-line ``reason``."""

    path: Path
    format: str
    preset: str | None = None
    reason: str = ""


def _head(path: Path) -> bytes:
    with Path(path).open("rb") as fh:
        return fh.read(HEAD_BYTES)


def _decompressed_head(head: bytes, path: Path) -> bytes:
    try:
        if head[:2] == b"\x1f\x8b":
            with gzip.open(path, "rb") as fh:
                return fh.read(HEAD_BYTES)
        if head[:3] == b"BZh":
            with bz2.open(path, "rb") as fh:
                return fh.read(HEAD_BYTES)
        if head[:4] == b"PK\x03\x04":
            with zipfile.ZipFile(path) as z:
                names = [n for n in z.namelist() if not n.endswith("/")]
                if len(names) == 1:
                    with z.open(names[0]) as fh:
                        return fh.read(HEAD_BYTES)
    except (OSError, EOFError, zipfile.BadZipFile, io.UnsupportedOperation):
        return b""
    return head


def frame_counts(head: bytes) -> dict[str, int]:
    """Valid UBX frames, NMEA sentences and Xbus frames (with their byte coverage)."""
    parser = ubx.MixedStreamParser()
    items = parser.feed(head)
    n_ubx = sum(isinstance(i, ubx.UbxFrame) for i in items)
    n_nmea = sum(isinstance(i, str) for i in items)
    frames, _ = xsens.parse_frames(head)
    xbus_bytes = sum(len(f.payload) + 5 for f in frames)
    return {"ubx": n_ubx, "nmea": n_nmea, "xbus": len(frames), "xbus_bytes": xbus_bytes}


def identify_binary(head: bytes) -> str | None:
    """Name of a GNSS binary protocol navscope does not decode, recognised by its framing:
    SiRF (``A0 A2 len(u16 BE) payload cksum(u16) B0 B3``) or Trimble TSIP (``DLE id ... DLE
    ETX`` with DLE stuffing), else None."""
    sirf = 0
    i = head.find(b"\xa0\xa2")
    while 0 <= i < len(head) - 8:
        n = int.from_bytes(head[i + 2:i + 4], "big")
        if n < 2048 and head[i + 4 + n + 2:i + 4 + n + 4] == b"\xb0\xb3":
            sirf += 1
        i = head.find(b"\xa0\xa2", i + 2)
    if sirf >= 2:
        return "SiRF binary"
    if head.count(b"\x10\x03\x10") >= 5:
        return "Trimble TSIP"
    return None


def detect_file(path: str | Path) -> Detection:
    """Detect the format of one file (see the module docstring)."""
    path = Path(path)
    head = _head(path)
    name = path.name.lower()
    if not head:
        return Detection(path, "raw", reason="empty file")
    if head.startswith(TAG_MAGIC):
        return Detection(path, "timetag", reason="RTKLIB time-tag file")
    if head[:2] == b"\x1f\x9d":
        return Detection(path, "raw", reason="Unix-compress (.Z) file: not supported, "
                                             "decompress it first")
    inner = _decompressed_head(head, path)
    kind = rinex_kind(inner[:400]) if inner else None
    if kind == "crinex":
        return Detection(path, "raw", reason="Hatanaka-compressed RINEX (CRINEX) is not "
                                             "supported: decompress with crx2rnx first")
    if kind in ("obs", "nav"):
        return Detection(path, "rinex", reason=f"RINEX {kind}")
    if looks_like_pos(head[:8192]):
        return Detection(path, "rtklib-pos", reason="RTKLIB solution")
    if looks_like_export(head):
        return Detection(path, "mtmanager", reason="MT Manager export")
    layout = sniff_layout(head)
    if layout is not None:
        return Detection(path, "csv-imu", None if layout == "header" else layout,
                         reason=f"CSV IMU ({layout})")
    if is_android_nmea(head):
        return Detection(path, "nmea", reason="Android GnssLogger NMEA")
    c = frame_counts(head)
    if c["ubx"] >= 1 and c["ubx"] >= c["xbus"]:
        return Detection(path, "ubx", reason=f"UBX ({c['ubx']}+ frames)")
    if c["xbus"] >= 2 and c["xbus_bytes"] >= len(head) // 2:
        return Detection(path, "mtb", reason=f"Xsens MT binary ({c['xbus']}+ frames)")
    if c["nmea"] >= 1:
        return Detection(path, "nmea", reason=f"NMEA ({c['nmea']}+ sentences)")
    proto = identify_binary(head)
    if proto is not None:
        return Detection(path, "raw", reason=f"{proto}: a protocol navscope does not decode")
    by_name = {".ubx": "ubx", ".mtb": "mtb", ".nmea": "nmea", ".pos": "rtklib-pos"}
    for suffix, fmt in by_name.items():
        if name.endswith(suffix):
            return Detection(path, "raw", reason=f"named {suffix} but no valid {fmt} content")
    return Detection(path, "raw", reason="no protocol navscope decodes (UBX, NMEA, Xsens MT, "
                                         "RINEX, RTKLIB, MT Manager, CSV IMU)")


NOT_DATA_NAMES = {"license", "license.md", "license.txt", "readme", "readme.md", "readme.txt",
                  "copying", "sources.md"}
NOT_DATA_SUFFIXES = (".chk", ".md", ".py", ".json", ".nc", ".html", ".pdf", ".png", ".jpg")


@dataclass
class Plan:
    """What a directory import will read: detections in order, skip notes, dataset preset."""

    files: list[Detection]
    skipped: list[str]
    preset: str | None = None


def plan_directory(root: str | Path) -> Plan:
    root = Path(root)
    files = sorted(p for p in root.rglob("*") if p.is_file() and not p.name.startswith("."))
    found: list[Detection] = []
    skipped: list[str] = []
    names = {p.name for p in files}
    for p in files:
        low = p.name.lower()
        if low in NOT_DATA_NAMES or low.endswith(NOT_DATA_SUFFIXES):
            skipped.append(f"{p.name}: not a data file")
            continue
        d = detect_file(p)
        if d.format == "timetag":
            base = p.name[:-4]
            if base not in names:
                skipped.append(f"{p.name}: time-tag file without its log {base}")
            continue
        if d.format == "raw" and d.reason == "empty file":
            skipped.append(f"{p.name}: empty file")
            continue
        if d.format == "csv-imu" and p.stem.endswith("_sf") and \
                f"{p.stem[:-3]}{p.suffix}" in names:
            skipped.append(f"{p.name}: converted copy of {p.stem[:-3]}{p.suffix} "
                           "(filtered): the raw log is imported instead")
            continue
        found.append(d)
    preset = None
    has_pos = any(d.format == "rtklib-pos" for d in found)
    has_tagged_imu = any(d.format == "csv-imu" and d.preset == "rtklib-imu" and
                         (d.path.parent / (d.path.name + ".tag")).is_file() for d in found)
    if has_pos and has_tagged_imu:
        preset = "rtklibexplorer"
    return Plan(found, skipped, preset)
