"""RTKLIB solution files (``.pos``) -> ``/truth/state`` (the reference, replayed as ``truth``)
and ``/truth/events`` (solution quality changes).

Accepted: the header comment lines (``%``) ending with the column line; time as
``yyyy/mm/dd hh:mm:ss.sss`` or ``week tow``, in ``GPST`` (converted to UTC with the leap seconds
of :mod:`estimators.gnss.time`) or ``UTC``; position as ``latitude(deg) longitude(deg)
height(m)`` or ECEF ``x-ecef(m) y-ecef(m) z-ecef(m)``; then ``Q ns`` and, when present, the
standard deviations, age, ratio and velocities ``vn ve vu`` (m/s, RTKLIB's north/east/up).

Heights: RTKLIB writes ellipsoidal heights unless configured for geodetic (MSL) heights. A file
whose heights are above mean sea level needs the geoid height N at the site (``--geoid-height``,
m above the ellipsoid): ellipsoidal = value + N. The ``rtklibexplorer`` preset applies
N = -21.387 m (the rtklibexplorer/GNSS_IMU solutions are the receiver's hMSL; see
``../shared/data/SOURCES.md``).

``/truth/state``: lat/lon/height, ENU metres about the first epoch, velocity NED m/s (from
``vn, ve, -vu``); attitude and heading NaN (a position reference has none).
"""

from __future__ import annotations

import datetime as dt
from pathlib import Path

import numpy as np
import pymap3d

from estimators.gnss.time import GPS_EPOCH_UNIX_NS, WEEK_NS
from recorders.importers.base import Collected, ImporterError, ImportOptions, gpst_unix_ns_to_utc_ns
from recorders.messages import TextEvent, TruthState

QUALITY = {1: "fix", 2: "float", 3: "sbas", 4: "dgps", 5: "single", 6: "ppp"}


def looks_like_pos(head: bytes) -> bool:
    text = head.decode("ascii", "replace")
    return any(ln.startswith("%") and ("GPST" in ln or "UTC" in ln) and
               ("latitude" in ln or "x-ecef" in ln) for ln in text.splitlines())


def read_pos(path: str | Path) -> dict:
    """Columns of a ``.pos`` file: ``stamp_ns`` (UTC), ``lat_deg``, ``lon_deg``, ``height_m``
    (as written), ``q``, ``ns``, ``vel_neu_mps`` (NaN if absent), ``time_system``."""
    path = Path(path)
    header = None
    rows = []
    with path.open("r", encoding="ascii", errors="replace") as fh:
        for line in fh:
            if line.startswith("%"):
                if "latitude" in line or "x-ecef" in line:
                    header = line[1:].split()
                continue
            if line.strip():
                rows.append(line.split())
    if header is None:
        raise ImporterError(f"{path}: no RTKLIB column header line (% GPST latitude...)")
    time_system = header[0].upper()
    if time_system not in ("GPST", "UTC"):
        raise ImporterError(f"{path}: time system {header[0]} not supported (GPST or UTC)")
    ecef = "x-ecef(m)" in header
    if not ecef and "latitude(deg)" not in header:
        raise ImporterError(f"{path}: positions in degrees-minutes-seconds are not supported "
                            "(write the solution with decimal degrees)")
    stamps, pos, q, ns, vel = [], [], [], [], []
    bad = 0
    for r in rows:
        try:
            if "/" in r[0]:
                t = dt.datetime.strptime(f"{r[0]} {r[1]}", "%Y/%m/%d %H:%M:%S.%f").replace(
                    tzinfo=dt.UTC)
                ns_ = int(t.timestamp()) * 1_000_000_000 + t.microsecond * 1000
            else:
                ns_ = (GPS_EPOCH_UNIX_NS + int(r[0]) * WEEK_NS + round(float(r[1]) * 1e9))
            p = [float(x) for x in r[2:5]]
            qq, nn = int(float(r[5])), int(float(r[6]))
            v = [float(x) for x in r[15:18]] if len(r) >= 18 else [np.nan] * 3
        except (ValueError, IndexError):
            bad += 1
            continue
        stamps.append(ns_)
        pos.append(p)
        q.append(qq)
        ns.append(nn)
        vel.append(v)
    if not stamps:
        raise ImporterError(f"{path}: no solution epochs")
    stamps = np.array(stamps, np.int64)
    if time_system == "GPST":
        stamps = gpst_unix_ns_to_utc_ns(stamps)
    pos = np.array(pos, np.float64)
    if ecef:
        lat, lon, h = pymap3d.ecef2geodetic(pos[:, 0], pos[:, 1], pos[:, 2])
    else:
        lat, lon, h = pos[:, 0], pos[:, 1], pos[:, 2]
    return {"stamp_ns": stamps, "lat_deg": np.asarray(lat), "lon_deg": np.asarray(lon),
            "height_m": np.asarray(h), "q": np.array(q), "ns": np.array(ns),
            "vel_neu_mps": np.array(vel, np.float64), "time_system": time_system,
            "bad_rows": bad, "ecef": ecef}


def import_pos(path: Path, out: Collected, opts: ImportOptions) -> None:
    p = read_pos(path)
    n = len(p["stamp_ns"])
    h = p["height_m"].copy()
    if opts.geoid_height_m is not None:
        h = h + opts.geoid_height_m
        out.note(f"{path.name}: heights above MSL: ellipsoidal = value {opts.geoid_height_m:+.3f}"
                 " m (geoid height)")
    lat, lon = p["lat_deg"], p["lon_deg"]
    e, nn, u = pymap3d.geodetic2enu(lat, lon, h, lat[0], lon[0], h[0])
    v = p["vel_neu_mps"]
    cols = {
        "stamp_ns": p["stamp_ns"], "lat_deg": lat, "lon_deg": lon, "height_m": h,
        "pos_enu_m": np.column_stack([e, nn, u]),
        "vel_ned_mps": np.column_stack([v[:, 0], v[:, 1], -v[:, 2]]),
        "quat_wxyz_frd2ned": np.full((n, 4), np.nan), "heading_deg": np.full(n, np.nan),
        "walking_heading_deg": np.full(n, np.nan), "floor": np.zeros(n, np.int32),
    }
    out.add_columns("/truth/state", TruthState, cols)
    q = p["q"]
    events = [TextEvent(int(p["stamp_ns"][0]), "INFO",
                        f"reference {path.name}: solution {QUALITY.get(int(q[0]), q[0])}")]
    for i in np.flatnonzero(np.diff(q)) + 1:
        events.append(TextEvent(int(p["stamp_ns"][i]), "INFO",
                                f"reference solution {QUALITY.get(int(q[i - 1]), q[i - 1])} -> "
                                f"{QUALITY.get(int(q[i]), q[i])}"))
    out.add("/truth/events", events)
    counts = ", ".join(f"{QUALITY.get(int(k), k)} {int(c)}"
                       for k, c in zip(*np.unique(q, return_counts=True), strict=True))
    out.note(f"{path.name}: {n} epochs ({counts}), {p['time_system']} -> UTC"
             + (f", {p['bad_rows']} malformed rows skipped" if p["bad_rows"] else ""))
