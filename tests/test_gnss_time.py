"""GPS time <-> UTC with leap seconds (IS-GPS-200 §20.3.3.5.2.4)."""

import numpy as np
import pytest

from estimators.gnss import time as gt


def test_gps_epoch_is_unix_315964800():
    assert gt.gps_to_utc_ns(0, 0.0) == 315_964_800 * gt.NS_PER_S
    assert gt.utc_ns_to_gps(315_964_800 * gt.NS_PER_S) == (0, 0.0)


def test_leap_second_2017_boundary():
    # 2017-01-01T00:00:00Z: GPST - UTC became 18 s; GPS week 1930 starts that day
    utc = 1_483_228_800 * gt.NS_PER_S
    assert gt.leap_seconds_at_utc_ns(utc) == 18
    assert gt.leap_seconds_at_utc_ns(utc - 1) == 17
    assert gt.utc_ns_to_gps(utc) == (1930, 18.0)
    # one UTC second before: the leap second 23:59:60 (GPS tow 17) lies in between
    assert gt.utc_ns_to_gps(utc - gt.NS_PER_S) == (1930, 16.0)
    assert gt.gps_to_utc_ns(1930, 18.0) == utc
    assert gt.gps_to_utc_ns(1930, 16.0) == utc - gt.NS_PER_S


def test_calendar_in_gps_time_matches_sp3_header():
    # grg21553.sp3 header: "## 2155 259200.0" for 2021-04-28 00:00:00 GPST
    assert gt.gps_calendar_to_week_tow(2021, 4, 28) == (2155, 259200.0)
    assert gt.gps_calendar_to_week_tow(1980, 1, 6) == (0, 0.0)
    assert gt.gps_calendar_to_week_tow(2017, 1, 1, 0, 0, 18.0) == (1930, 18.0)


def test_round_trip_vectorised_exact_ns():
    rng = np.random.default_rng(3)
    utc = rng.integers(400_000_000, 2_000_000_000, 2000) * gt.NS_PER_S + rng.integers(
        0, gt.NS_PER_S, 2000)
    week, tow = gt.utc_ns_to_gps(utc)
    back = gt.gps_to_utc_ns(week, tow)
    # tow is float seconds (< 604800): ~1e-10 s resolution, rounding back to the exact ns
    np.testing.assert_array_equal(back, utc)
    assert np.all((tow >= 0) & (tow < gt.WEEK_S))


def test_time_difference_and_week_wrap():
    assert gt.time_difference_s(2156, 10.0, 2155, 604790.0) == pytest.approx(20.0)
    assert gt.wrap_week_crossover_s(604790.0) == pytest.approx(-10.0)
    assert gt.wrap_week_crossover_s(-604790.0) == pytest.approx(10.0)


def test_constants():
    assert gt.LAMBDA_L1_M == pytest.approx(0.190293672798, rel=1e-9)
    assert gt.F_L1_HZ / gt.F_L5_HZ == pytest.approx(154 / 115)
    assert gt.F_REL_S_PER_SQRTM == pytest.approx(-2 * np.sqrt(gt.GM_M3PS2) / gt.C_MPS**2,
                                                 rel=1e-8)
