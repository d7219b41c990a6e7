"""NMEA 0183 logs -> ``/gps/fix``, ``/gps/velocity``, ``/gps/quality``, ``/gps/nmea`` (decoded by
:mod:`recorders.nmea`: GGA/GNS/RMC/GLL/VTG/GSA/GSV/GST of any talker; checksum failures counted).

NMEA carries only the UTC time of day; the date comes from RMC/ZDA, else ``--date``, else the
``# Date:`` line of a gpsd regression-log header. Android GnssLogger files (``NMEA,<sentence>,
<host ms>`` per line) are accepted. Epochs with no date at all are stamped on
1970-01-01 (noted). Lines that are not sentences (comments, binary) are skipped and counted.
"""

from __future__ import annotations

import datetime as dt
import re
from pathlib import Path

from recorders import nmea
from recorders.importers.base import Collected, ImportOptions
from recorders.importers.ubx import fill_undated

_GPSD_DATE = re.compile(rb"^#\s*Date:\s*(\d{4})-(\d{1,2})-(\d{1,2})", re.M)
_ANDROID = re.compile(rb"^NMEA,([$!][^*\r\n]*\*[0-9A-Fa-f]{2}),?[0-9]*\r?$", re.M)


def is_android_nmea(head: bytes) -> bool:
    """Android GnssLogger NMEA lines: ``NMEA,<sentence>,<host Unix ms>``."""
    return _ANDROID.search(head) is not None


def android_to_plain(data: bytes) -> bytes:
    """The sentences of an Android GnssLogger NMEA file, one per line."""
    return b"\r\n".join(m.group(1) for m in _ANDROID.finditer(data)) + b"\r\n"


def header_date(data: bytes) -> dt.date | None:
    """The date of a gpsd-style ``# Date: YYYY-MM-DD`` header line, if any."""
    m = _GPSD_DATE.search(data[:4096])
    if not m:
        return None
    try:
        return dt.date(int(m[1]), int(m[2]), int(m[3]))
    except ValueError:
        return None


def import_nmea(path: Path, out: Collected, opts: ImportOptions) -> None:
    path = Path(path)
    data = path.read_bytes()
    if is_android_nmea(data[:4096]):
        data = android_to_plain(data)
        out.note(f"{path.name}: Android GnssLogger NMEA lines (NMEA,<sentence>,<ms>)")
    date = opts.date or header_date(data)
    res = nmea.decode_nmea_bytes(data, date=date)
    msgs = res.fixes + res.velocities + res.qualities
    fill_undated(res.sentences)
    out.add("/gps/fix", res.fixes)
    out.add("/gps/velocity", res.velocities)
    out.add("/gps/quality", res.qualities)
    out.add("/gps/nmea", res.sentences)
    st = res.stats
    types = ", ".join(f"{k} {v}" for k, v in sorted(st.by_type.items()))
    skipped = [f"{n} {what}" for n, what in (
        (st.bad_checksum, "bad checksums"), (st.too_long, "over-long lines"),
        (st.decode_errors, "undecodable sentences"), (st.garbage_bytes, "non-NMEA bytes")) if n]
    out.note(f"{path.name}: NMEA {st.sentences} sentences ({types or 'none'}), "
             f"{len(res.fixes)} fixes" + (f"; skipped: {', '.join(skipped)}" if skipped else ""))
    if msgs and date is None and not any(k in st.by_type for k in ("RMC", "ZDA")):
        out.note(f"{path.name}: no date in the log (no RMC/ZDA): fixes dated 1970-01-01 "
                 "(use --date)")
