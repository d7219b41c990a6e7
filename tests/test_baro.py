"""Barometric altimetry: standard atmosphere, filtering, floor changes, GPS calibration."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.baro import (
    BaroBiasConfig,
    BaroBiasFilter,
    altitude_m_from_pressure,
    baro_heights,
    detect_floor_changes,
    differential_height_m,
    moving_average,
    pressure_pa_from_altitude,
    vertical_speed_mps,
)
from estimators.sim.baro_model import BaroSettings, simulate_baro


def test_standard_atmosphere_published_values():
    # ICAO standard atmosphere tables: 1000 m -> 898.7 hPa, 5000 m -> 540.2 hPa
    p = pressure_pa_from_altitude([0.0, 1000.0, 5000.0]) / 100.0
    assert p[0] == pytest.approx(1013.25, abs=1e-9)
    assert p[1] == pytest.approx(898.7, abs=0.1)
    assert p[2] == pytest.approx(540.2, abs=0.1)
    h = np.linspace(-300.0, 9000.0, 50)
    np.testing.assert_allclose(altitude_m_from_pressure(pressure_pa_from_altitude(h)), h,
                               atol=1e-6)
    # 0.1 hPa is about 0.8 m near sea level
    assert differential_height_m(101315.0, 101325.0) == pytest.approx(0.83, abs=0.02)


def test_moving_average_and_vertical_speed():
    t = np.arange(0.0, 30.0, 0.1)
    x = np.where(t < 15.0, 0.0, 1.0)
    avg = moving_average(t, x, 5.0)
    assert avg[0] == 0.0 and avg[-1] == 1.0
    assert avg[np.searchsorted(t, 15.0) - 1] == pytest.approx(0.5, abs=0.03)
    causal = moving_average(t, x, 5.0, causal=True)
    assert causal[np.searchsorted(t, 17.45)] == pytest.approx(0.5, abs=0.03)
    ramp = 0.4 * t  # climbing at 0.4 m/s
    v = vertical_speed_mps(t, ramp, 5.0)
    mid = (t > 5) & (t < 25)
    np.testing.assert_allclose(v[mid], 0.4, atol=0.01)
    assert np.isnan(v[0])


def _stairs_height(t, t0=60.0, rise_m=4.0, speed=0.4):
    return np.clip((t - t0) * speed, 0.0, rise_m)


def test_floor_change_detected_on_noisy_baro():
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 180.0, 0.1)
    h = 150.0 + _stairs_height(t) - _stairs_height(t, t0=130.0)  # up one floor, then down
    b = simulate_baro(t, h, BaroSettings(), rng)
    out = baro_heights(b.time_s, b.pressure_pa)
    assert len(out.floor_changes) == 2
    up, down = out.floor_changes
    assert up.floors == 1 and down.floors == -1
    assert up.height_change_m == pytest.approx(4.0, abs=1.0)
    assert down.height_change_m == pytest.approx(-4.0, abs=1.0)
    assert 55.0 < up.start_s < 65.0 and 65.0 < up.end_s < 75.0
    # stair speed visible after the 5 s average
    climbing = (b.time_s > 63.0) & (b.time_s < 67.0)
    assert np.nanmean(out.vertical_speed_mps[climbing]) == pytest.approx(0.4, abs=0.1)


def test_no_floor_change_on_flat_walk():
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 900.0, 0.1)
    b = simulate_baro(t, np.full(t.size, 150.0) + 0.3 * np.sin(t), BaroSettings(), rng)
    out = baro_heights(b.time_s, b.pressure_pa)
    assert out.floor_changes == []
    # landing pauses are merged into one change
    v = np.where((t > 10) & (t < 15), 0.4, 0.0) + np.where((t > 17) & (t < 22), 0.4, 0.0)
    h = np.cumsum(v) * 0.1
    changes = detect_floor_changes(t, h, v)
    assert len(changes) == 1 and changes[0].floors == 1


def _gps_heights(rng, t_gps, h_true, sigma=3.75, tau=30.0):
    white = rng.standard_normal(t_gps.size)
    a = np.exp(-1.0 / tau)
    e = np.empty(t_gps.size)
    e[0] = sigma * white[0]
    for k in range(1, t_gps.size):
        e[k] = a * e[k - 1] + sigma * np.sqrt(1 - a * a) * white[k]
    return h_true + e


def test_calibration_against_gps_and_weather_drift():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 3600.0, 0.1)
    h = 200.0 + _stairs_height(t, 1200.0) - _stairs_height(t, 2400.0)
    b = simulate_baro(t, h, BaroSettings(), rng)  # weather drift 0.5 hPa/√h + thermal settling
    tg = np.arange(0.0, 3600.0, 1.0)
    hg = _gps_heights(rng, tg, np.interp(tg, t, h))
    hg[1500:1510] += 80.0  # wild fixes (multipath) must be gated
    sig = np.full(tg.size, 3.75)
    held = baro_heights(b.time_s, b.pressure_pa, tg, hg, sig,
                        bias_config=BaroBiasConfig(recalibrate=False))
    kf = baro_heights(b.time_s, b.pressure_pa, tg, hg, sig)
    assert kf.calibrated_at_s == pytest.approx(60.0, abs=1.0)
    err_held = np.abs(held.height_filtered_m - b.height_m)
    err_kf = np.abs(kf.height_filtered_m - b.height_m)
    late = b.time_s > 1800.0
    assert np.nanpercentile(err_kf[late], 95) < 3.5
    assert np.nanpercentile(err_kf[late], 95) < 0.7 * np.nanpercentile(err_held[late], 95)
    assert kf.bias_filter.rejected >= 1
    # the reported bias sigma is honest (normalised error RMS within [0.3, 2])
    z = (kf.height_filtered_m - b.height_m) / kf.bias_sigma_m
    assert 0.5 < np.sqrt(np.nanmean(z[b.time_s > 120] ** 2)) < 2.0


def test_bias_filter_streaming_and_quality_gate():
    f = BaroBiasFilter(BaroBiasConfig(calibration_window_s=10.0, min_calibration_fixes=3))
    assert not f.calibrated and np.isnan(f.bias_at(0.0)[0])
    for k in range(12):
        f.update(float(k), 100.0, 130.0 + (k % 2), 2.0)
        assert not f.update(float(k) + 0.5, 100.0, 500.0, 50.0)  # too poor a fix: ignored
    assert f.calibrated
    assert f.bias_m == pytest.approx(30.5, abs=0.6)
    assert f.bias_at(3600.0)[1] > f.bias_at(11.0)[1]
