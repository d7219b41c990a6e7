"""Receiver performance analysis (§2.3) on every real NMEA fix stream of ../shared/data (gpsd
regression logs, pyubx2 captures): each log is analysed without an error, and what can be checked
without a reference holds (the RMS² = bias² + σ² identity, TTFF within the log, availability in
[0, 1])."""

import numpy as np
import pytest

from estimators import receiver_analysis as ra
from recorders.nmea import decode_nmea_bytes
from tests.conftest import SHARED_DATA

LOGS = sorted([*(SHARED_DATA / "gpsd" / "daemon").glob("*.log"),
               *(SHARED_DATA / "pyubx2" / "tests").glob("*.log")]) if SHARED_DATA.exists() else []


def analyse(path):
    res = decode_nmea_bytes(path.read_bytes())
    fixes = [f for f in res.fixes if f.status >= 0 and np.isfinite(f.lat_deg)]
    stamps = [s.stamp_ns for s in res.sentences]
    if len(fixes) < 2 or not stamps:
        return None
    t = np.array([f.stamp_ns for f in fixes]) / 1e9
    lat = np.array([f.lat_deg for f in fixes])
    lon = np.array([f.lon_deg for f in fixes])
    h = np.array([f.height_m for f in fixes])
    # no reference in these logs: the log's own median position (statistics are the spread)
    dn, de = ra.ne_errors_m(lat, lon, np.median(lat), np.median(lon))
    du = np.nan_to_num(h - np.nanmedian(h)) if np.isfinite(h).any() else None
    stats = ra.accuracy_stats(dn, de, du)
    # sentences seen before the log gave a date are stamped on day 0: start the trial at the
    # first sentence of the fixes' own day
    stamps = [x for x in stamps if abs(x / 1e9 - t[0]) < 86400]
    start = min(min(stamps) / 1e9, t[0])
    ttff = ra.ttff_s(start, t)
    avail = ra.epoch_availability(t, start, max(max(stamps) / 1e9, t[-1]))
    path_d = ra.distance_to_path_m(np.column_stack([de, dn]), np.column_stack([de, dn]))
    return stats, ttff, avail, path_d


@pytest.mark.skipif(not LOGS, reason="needs ../shared/data (gpsd and pyubx2 logs)")
def test_every_real_nmea_stream_is_analysed():
    analysed = 0
    for path in LOGS:
        out = analyse(path)
        if out is None:
            continue
        stats, ttff, avail, path_d = out
        analysed += 1
        assert stats.rms_2d_m ** 2 == pytest.approx(stats.bias_2d_m ** 2 + stats.sigma_2d_m ** 2,
                                                    rel=1e-9, abs=1e-9), path.name
        assert 0.0 <= ttff < 3600 * 24, path.name
        assert 0.0 < avail <= 1.0, path.name
        np.testing.assert_allclose(path_d, 0.0, atol=1e-6)
    assert analysed >= 30  # the gpsd NMEA logs with fixes
