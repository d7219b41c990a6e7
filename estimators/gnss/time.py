"""GPS time scale, UTC conversion and GNSS physical constants.

GPS time (GPST) is continuous since 1980-01-06 00:00:00 UTC; GPST - UTC = the number of leap
seconds inserted since then (18 s since 2017-01-01, IS-GPS-200 §20.3.3.5.2.4). Times are kept as
``(week, tow_s)`` pairs or integer nanoseconds: a float of seconds since 1980 has only ~0.2 us
resolution (70 m of range), too coarse for pseudoranges.
"""

from __future__ import annotations

import numpy as np

# --- physical constants (IS-GPS-200 §20.3.4.3, Table 20-IV; WGS-84) ---------------------------
C_MPS = 299_792_458.0  # speed of light in vacuum, m/s
F_L1_HZ = 1575.42e6  # GPS L1 carrier, Hz (154 x 10.23 MHz)
F_L2_HZ = 1227.60e6  # GPS L2 carrier, Hz (120 x 10.23 MHz)
F_L5_HZ = 1176.45e6  # GPS L5 carrier, Hz (115 x 10.23 MHz)
LAMBDA_L1_M = C_MPS / F_L1_HZ  # L1 wavelength, m (~0.1903)
OMEGA_E_RADPS = 7.2921151467e-5  # WGS-84 Earth rotation rate, rad/s
GM_M3PS2 = 3.986005e14  # WGS-84 gravitational parameter used by GPS, m^3/s^2
F_REL_S_PER_SQRTM = -4.442807633e-10  # relativistic clock constant F = -2 sqrt(GM)/c^2, s/sqrt(m)
GAMMA_L1L2 = (F_L1_HZ / F_L2_HZ) ** 2  # (f1/f2)^2, TGD scaling for L2 (IS-GPS-200 §20.3.3.3.3.2)

WEEK_S = 604_800
DAY_S = 86_400
NS_PER_S = 1_000_000_000
WEEK_NS = WEEK_S * NS_PER_S
GPS_EPOCH_UNIX_S = 315_964_800  # 1980-01-06T00:00:00Z as Unix seconds (UTC)
GPS_EPOCH_UNIX_NS = GPS_EPOCH_UNIX_S * NS_PER_S

# Leap seconds: (Unix UTC second at which the new offset starts, GPST - UTC in seconds).
# From IERS Bulletin C; the last one (2017-01-01) is still current.
LEAP_SECONDS_TABLE: tuple[tuple[int, int], ...] = (
    (362_793_600, 1),  # 1981-07-01
    (394_329_600, 2),  # 1982-07-01
    (425_865_600, 3),  # 1983-07-01
    (489_024_000, 4),  # 1985-07-01
    (567_993_600, 5),  # 1988-01-01
    (631_152_000, 6),  # 1990-01-01
    (662_688_000, 7),  # 1991-01-01
    (709_948_800, 8),  # 1992-07-01
    (741_484_800, 9),  # 1993-07-01
    (773_020_800, 10),  # 1994-07-01
    (820_454_400, 11),  # 1996-01-01
    (867_715_200, 12),  # 1997-07-01
    (915_148_800, 13),  # 1999-01-01
    (1_136_073_600, 14),  # 2006-01-01
    (1_230_768_000, 15),  # 2009-01-01
    (1_341_100_800, 16),  # 2012-07-01
    (1_435_708_800, 17),  # 2015-07-01
    (1_483_228_800, 18),  # 2017-01-01
)
_LEAP_UTC_NS = np.array([t for t, _ in LEAP_SECONDS_TABLE], dtype=np.int64) * NS_PER_S
_LEAP_VALUE = np.array([0] + [n for _, n in LEAP_SECONDS_TABLE], dtype=np.int64)
# the same instants expressed in GPS ns since the GPS epoch
_LEAP_GPS_NS = _LEAP_UTC_NS - GPS_EPOCH_UNIX_NS + _LEAP_VALUE[1:] * NS_PER_S


def leap_seconds_at_utc_ns(utc_ns):
    """GPST - UTC (integer seconds) in force at Unix UTC time ``utc_ns`` (ns), vectorised."""
    idx = np.searchsorted(_LEAP_UTC_NS, np.asarray(utc_ns, dtype=np.int64), side="right")
    out = _LEAP_VALUE[idx]
    return int(out) if np.ndim(out) == 0 else out


def leap_seconds_at_gps_ns(gps_ns):
    """GPST - UTC (integer seconds) in force at ``gps_ns`` (ns of GPST since 1980-01-06)."""
    idx = np.searchsorted(_LEAP_GPS_NS, np.asarray(gps_ns, dtype=np.int64), side="right")
    out = _LEAP_VALUE[idx]
    return int(out) if np.ndim(out) == 0 else out


def gps_ns_from_week_tow(week, tow_s):
    """Integer GPST nanoseconds since the GPS epoch from full week and time of week (s)."""
    week = np.asarray(week, dtype=np.int64)
    tow_ns = np.round(np.asarray(tow_s, dtype=np.float64) * NS_PER_S).astype(np.int64)
    out = week * WEEK_NS + tow_ns
    return int(out) if np.ndim(out) == 0 else out


def week_tow_from_gps_ns(gps_ns):
    """(full week, time of week in s) from integer GPST nanoseconds since the GPS epoch."""
    gps_ns = np.asarray(gps_ns, dtype=np.int64)
    week, rem = np.divmod(gps_ns, WEEK_NS)
    tow = rem.astype(np.float64) / NS_PER_S
    if np.ndim(week) == 0:
        return int(week), float(tow)
    return week, tow


def gps_to_utc_ns(week, tow_s):
    """Unix UTC nanoseconds of GPS time (``week`` full GPS week, ``tow_s`` seconds of week).

    Uses the leap-second table (GPST - UTC), vectorised over array inputs.
    """
    gps_ns = np.asarray(gps_ns_from_week_tow(week, tow_s), dtype=np.int64)
    out = gps_ns + GPS_EPOCH_UNIX_NS - np.asarray(leap_seconds_at_gps_ns(gps_ns)) * NS_PER_S
    return int(out) if np.ndim(out) == 0 else out


def utc_ns_to_gps(utc_ns):
    """(full GPS week, time of week in s) of a Unix UTC time in nanoseconds (vectorised)."""
    utc_ns = np.asarray(utc_ns, dtype=np.int64)
    gps_ns = utc_ns - GPS_EPOCH_UNIX_NS + np.asarray(leap_seconds_at_utc_ns(utc_ns)) * NS_PER_S
    return week_tow_from_gps_ns(gps_ns)


def gps_calendar_to_week_tow(year, month, day, hour=0, minute=0, second=0.0):
    """(full week, tow_s) of a calendar date *expressed in GPS time* (e.g. a RINEX nav ``toc``).

    No leap seconds are involved: the calendar is read in the GPS time scale.
    """
    a = (14 - month) // 12
    y = year + 4800 - a
    m = month + 12 * a - 3
    jdn = day + (153 * m + 2) // 5 + 365 * y + y // 4 - y // 100 + y // 400 - 32045
    days = jdn - 2_444_245  # JDN of 1980-01-06
    week, dow = divmod(days, 7)
    return int(week), dow * DAY_S + hour * 3600 + minute * 60 + float(second)


def time_difference_s(week_a, tow_a_s, week_b, tow_b_s):
    """(a - b) in seconds between two GPS times given as (week, tow); exact for float tow."""
    week_a = np.asarray(week_a, dtype=np.int64)
    week_b = np.asarray(week_b, dtype=np.int64)
    return (week_a - week_b).astype(np.float64) * WEEK_S + (
        np.asarray(tow_a_s, dtype=np.float64) - np.asarray(tow_b_s, dtype=np.float64)
    )


def wrap_week_crossover_s(dt_s):
    """Fold a time difference into [-302400, 302400) s (IS-GPS-200 §20.3.3.4.3 ``tk`` rule).

    Used when only times of week are known (week number ambiguous).
    """
    dt_s = np.asarray(dt_s, dtype=np.float64)
    return (dt_s + WEEK_S / 2) % WEEK_S - WEEK_S / 2
