"""u-blox logs (UBX, mixed with NMEA/RTCM3) -> ``/gps/fix``, ``/gps/velocity``, ``/gps/quality``
(NAV-PVT, NAV-DOP, NAV-SAT), ``/gnss/raw`` (RXM-RAWX), ``/gnss/ephemeris`` (GPS LNAV from
RXM-SFRBX L1 C/A subframes 1-3, GPS CNAV from L2C/L5 messages 10, 11, 30-37), ``/gps/nmea``
(every NMEA sentence), decoded by :mod:`recorders.ubx` and :mod:`recorders.gps_cnav`.

Device times come from the receiver itself (NAV-PVT UTC date/time, RAWX week/time of week with
the leap seconds). With an RTKLIB time-tag file beside the log (``<log>.tag``) the log is fed in
the pieces the host received, and each message's ``log_time`` is the host receive time; the
arrival latency of RAWX epochs (host clock - receiver GPST) is reported as a check of the common
time base.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from recorders import ubx
from recorders.gps_cnav import is_cnav
from recorders.importers.base import Collected, ImportOptions
from recorders.importers.timetag import read_timetag, tagged_path
from recorders.messages import (
    Ephemeris,
    GnssRaw,
    GpsIono,
    GpsQuality,
    GpsVelocity,
    NavSatFix,
    NmeaSentence,
)

TOPIC_OF = {NavSatFix: "/gps/fix", GpsVelocity: "/gps/velocity", GpsQuality: "/gps/quality",
            GnssRaw: "/gnss/raw", Ephemeris: "/gnss/ephemeris", GpsIono: "/gnss/iono",
            NmeaSentence: "/gps/nmea"}


def decode_log(data: bytes, pieces: list[tuple[int, int]] | None = None, date=None):
    """Decode a log; ``pieces``: (end offset, host receive UTC ns) of consecutive receptions.
    Returns (messages, host receive ns per message or None, parser stats)."""
    parser = ubx.MixedStreamParser()
    dec = ubx.UbxDecoder(nmea_fixes=False, date=date)
    msgs: list = []
    logs: list[int] = []
    pos = 0
    for end, host_ns in pieces or [(len(data), None)]:
        if end <= pos:
            continue
        for item in parser.feed(data[pos:end]):
            if isinstance(item, ubx.Rtcm3Frame):
                continue
            got = dec.feed(item)
            msgs += got
            logs += [host_ns] * len(got)
        pos = end
    last = pieces[-1][1] if pieces else None
    rest = parser.feed(data[pos:]) + parser.finish() if pos < len(data) else parser.finish()
    for item in rest:
        if not isinstance(item, ubx.Rtcm3Frame):
            got = dec.feed(item)
            msgs += got
            logs += [last] * len(got)
    got = dec.flush()
    msgs += got
    logs += [last] * len(got)
    stats = parser.stats
    stats.decode_errors = dec.stats.decode_errors
    stats.by_type = dec.stats.by_type
    stats.cnav_bad_crc = dec.cnav.bad_crc
    return msgs, (logs if pieces else None), stats


def fill_undated(msgs: list) -> int:
    """NMEA sentences seen before the stream gave a date carry stamp 0: give them the stamp of
    the next dated message (else the previous one). Returns how many were changed."""
    n = 0
    nxt = None
    for m in reversed(msgs):
        if m.stamp_ns > 0:
            nxt = m.stamp_ns
        elif nxt is not None:
            m.stamp_ns = nxt
            n += 1
    prev = None
    for m in msgs:
        if m.stamp_ns > 0:
            prev = m.stamp_ns
        elif prev is not None:
            m.stamp_ns = prev
            n += 1
    return n


def import_ubx(path: Path, out: Collected, opts: ImportOptions) -> None:
    path = Path(path)
    data = path.read_bytes()
    tag_path = tagged_path(path)
    pieces = None
    if tag_path is not None:
        tag = read_timetag(tag_path)
        host = tag.tick_utc_ns(tag.tick_ms)
        pieces = [(int(p), int(h)) for p, h in zip(tag.file_pos, host, strict=True)]
    msgs, logs, stats = decode_log(data, pieces, opts.date)
    fill_undated(msgs)
    by_topic: dict[str, tuple[list, list]] = {}
    for i, m in enumerate(msgs):
        topic = TOPIC_OF.get(type(m))
        if topic is None:
            continue
        lst, lg = by_topic.setdefault(topic, ([], []))
        lst.append(m)
        lg.append(m.stamp_ns if logs is None or logs[i] is None else logs[i])
    for topic, (lst, lg) in by_topic.items():
        out.add(topic, lst, lg)
    types = ", ".join(f"{k} {v}" for k, v in sorted(stats.by_type.items()))
    problems = [f"{n} {what}" for n, what in (
        (stats.bad_checksum, "bad UBX checksums"), (stats.bad_header, "bad UBX headers"),
        (stats.truncated, "truncated frames"), (stats.nmea_bad_checksum, "bad NMEA checksums"),
        (stats.decode_errors, "undecodable frames"), (stats.garbage_bytes, "garbage bytes"))
        if n]
    out.note(f"{path.name}: UBX {stats.ubx} ({types or 'none'}), NMEA {stats.nmea}, "
             f"RTCM3 {stats.rtcm3}" + (f"; skipped: {', '.join(problems)}" if problems else ""))
    if pieces is not None and "/gnss/raw" in by_topic:
        raw, lg = by_topic["/gnss/raw"]
        lat = (np.array(lg, np.int64) - np.array([r.stamp_ns for r in raw], np.int64)) / 1e6
        out.note(f"{path.name}: host time-tags {tag_path.name}: RAWX arrival latency median "
                 f"{np.median(lat):.0f} ms (min {lat.min():.0f}, max {lat.max():.0f})")
    eph = by_topic.get("/gnss/ephemeris", ([], []))[0]
    if eph:
        kinds = []
        for name, cnav in (("LNAV", False), ("CNAV", True)):
            prns = sorted({e.ephemeris.prn for e in eph if is_cnav(e.ephemeris) == cnav})
            if prns:
                kinds.append(f"{name} for PRN {', '.join(map(str, prns))}")
        out.note(f"{path.name}: GPS ephemerides: {'; '.join(kinds)}")
    ionos = by_topic.get("/gnss/iono", ([], []))[0]
    if ionos:
        sources = "/".join(sorted({i.source.upper() for i in ionos}))
        out.note(f"{path.name}: Klobuchar α/β: {len(ionos)} broadcast set(s) ({sources}), first "
                 f"α {_sci(ionos[0].alpha)} β {_sci(ionos[0].beta)}")
    if stats.cnav_bad_crc:
        out.note(f"{path.name}: {stats.cnav_bad_crc} GPS CNAV messages failed their CRC-24Q "
                 "(skipped)")


def _sci(values) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in values) + "]"
