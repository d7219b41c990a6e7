"""Small helpers on time series shared by stages and checks."""

from __future__ import annotations

import numpy as np

from estimators.frames import wrap_deg


def break_wraps(t_ns, angle_deg):
    """Insert a NaN sample between consecutive samples that jump across the ±180° wrap, so that a
    plotted heading shows no vertical lines (DESIGN.md: "NaN at wraps")."""
    t_ns = np.asarray(t_ns, np.int64)
    a = wrap_deg(angle_deg)
    if len(a) < 2:
        return t_ns, a
    jumps = np.flatnonzero(np.abs(np.diff(a)) > 180.0)
    if len(jumps) == 0:
        return t_ns, a
    t_mid = (t_ns[jumps] + t_ns[jumps + 1]) // 2
    t_out = np.insert(t_ns, jumps + 1, t_mid)
    a_out = np.insert(a, jumps + 1, np.nan)
    return t_out, a_out


def break_wraps_continued(last, t_ns, angle_deg):
    """:func:`break_wraps` over consecutive blocks: ``last`` is the previous block's last
    ``(t_ns, angle_deg)`` (None for the first), so that a wrap between two blocks is broken as
    within one. Returns ``(t_ns, angle_deg, last)``."""
    t_ns = np.asarray(t_ns, np.int64)
    angle_deg = np.asarray(angle_deg, float)
    new_last = (int(t_ns[-1]), float(angle_deg[-1])) if len(t_ns) else last
    if last is None or not len(t_ns):
        return (*break_wraps(t_ns, angle_deg), new_last)
    t, a = break_wraps(np.r_[last[0], t_ns], np.r_[last[1], angle_deg])
    return t[1:], a[1:], new_last


def course_deg(vel_east_mps, vel_north_mps):
    """Azimuth of motion from north, clockwise, degrees in [-180, 180)."""
    return wrap_deg(np.degrees(np.arctan2(vel_east_mps, vel_north_mps)))
