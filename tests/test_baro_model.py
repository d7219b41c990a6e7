"""Barometer model against its definition (standard atmosphere, resolution, noise, drifts)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.sim.baro_model import (
    BaroSettings,
    simulate_baro,
    standard_height_m,
    standard_pressure_pa,
)


def test_standard_atmosphere():
    assert standard_pressure_pa(0.0) == pytest.approx(101325.0)
    h = np.array([0.0, 150.0, 2000.0])
    np.testing.assert_allclose(standard_height_m(standard_pressure_pa(h)), h, atol=1e-6)
    # 0.1 hPa ≈ 0.83 m near sea level (THESIS_NOTES §3.1: ≈ 1 m)
    dh = standard_height_m(101325.0 - 10.0) - standard_height_m(101325.0)
    assert dh == pytest.approx(0.83, abs=0.03)


def test_resolution_and_white_noise():
    t = np.arange(0.0, 600.0, 0.1)
    h = np.full(t.shape, 150.0)
    out = simulate_baro(t, h, BaroSettings(), np.random.default_rng(1))
    np.testing.assert_allclose(out.pressure_pa / 10.0, np.round(out.pressure_pa / 10.0))
    raw = simulate_baro(t, h, BaroSettings(resolution_pa=0.0), np.random.default_rng(1))
    resid = (
        raw.pressure_pa
        - (1 + raw.scale_factor) * raw.pressure_true_pa
        - raw.weather_offset_pa
        - raw.thermal_offset_pa
    )
    assert np.std(resid) == pytest.approx(5.0, rel=0.05)


def test_weather_random_walk_and_thermal_settling():
    t = np.arange(0.0, 3600.0 + 1e-9, 1.0)
    h = np.zeros(t.shape)
    s = BaroSettings(rate_hz=1.0)
    drifts, thermal0, thermal_end = [], [], []
    for seed in range(400):
        out = simulate_baro(t, h, s, np.random.default_rng(seed))
        drifts.append(out.weather_offset_pa[-1] - out.weather_offset_pa[0])
        thermal0.append(out.thermal_offset_pa[0])
        thermal_end.append(out.thermal_offset_pa[-1])
    assert np.std(drifts) == pytest.approx(50.0, rel=0.1)  # 0.5 hPa after one hour
    assert np.std(thermal0) == pytest.approx(30.0, rel=0.15)
    np.testing.assert_allclose(np.array(thermal_end) / np.array(thermal0), np.exp(-0.5))


def test_stairs_visible_and_same_seed_identical():
    t = np.arange(0.0, 60.0, 0.01)
    h = 150.0 + 4.0 * np.clip((t - 20.0) / 10.0, 0.0, 1.0)
    a = simulate_baro(t, h, BaroSettings(), np.random.default_rng(3))
    b = simulate_baro(t, h, BaroSettings(), np.random.default_rng(3))
    np.testing.assert_array_equal(a.pressure_pa, b.pressure_pa)
    before = standard_height_m(a.pressure_pa[a.time_s < 15.0]).mean()
    after = standard_height_m(a.pressure_pa[a.time_s > 35.0]).mean()
    assert after - before == pytest.approx(4.0, abs=1.0)  # weather drift ≈ 0.4 m in 30 s
