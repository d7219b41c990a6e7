"""GPS fix streams against their configured error statistics (σ, τ, outliers, availability)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.sim.gps_fix_model import GpsFixSettings, HsgpsFixSettings, simulate_gps_fixes


def _static(duration_s, env, settings, seed):
    t = np.arange(0.0, duration_s, 0.1)
    zeros = np.zeros((t.size, 3))
    return simulate_gps_fixes(t, zeros, zeros, env, settings, np.random.default_rng(seed))


def _normalised(fix, s, env_sigma):
    # the GM σ is scaled by HDOP/HDOP_ref; undo it to compare with the configured σ and white
    scale = fix.sigma_h_m / env_sigma
    return fix.error_pos_ned_m / scale[:, None]


def test_open_sky_sigma_and_correlation_time():
    s = GpsFixSettings(ttff_s=0.0)
    var, acf = [], []
    for seed in range(3):
        fix = _static(7200.0, [], s, seed)
        e = _normalised(fix, s, s.open_sigma_m)[:, :2]
        var.append(np.mean(e**2))
        lag = int(s.open_tau_s)
        acf.append(np.mean(e[:-lag] * e[lag:]))
    total = s.open_sigma_m**2 + s.open_white_m**2
    assert np.mean(var) == pytest.approx(total, rel=0.15)
    assert np.mean(acf) == pytest.approx(s.open_sigma_m**2 * np.exp(-1.0), rel=0.2)
    fix = _static(3600.0, [], s, 9)
    assert fix.valid.all() and not fix.is_outlier.any()
    assert (fix.hdop >= 0.8).all() and (fix.hdop <= 1.5).all()
    ratio = np.std(fix.error_pos_ned_m[:, 2]) / np.std(fix.error_pos_ned_m[:, :2])
    assert ratio == pytest.approx(1.5, rel=0.2)


def test_urban_outliers_hdop_and_sigma():
    s = GpsFixSettings(ttff_s=0.0)
    fix = _static(3 * 3600.0, [(0.0, 1e9, "urban")], s, 4)
    assert fix.is_outlier.mean() == pytest.approx(0.04, abs=0.01)
    jumps = np.linalg.norm(fix.error_pos_ned_m[fix.is_outlier, :2], axis=1)
    assert np.median(jumps) > 20.0
    clean = _normalised(fix, s, s.urban_sigma_m)[~fix.is_outlier, :2]
    assert np.sqrt(np.mean(clean**2)) == pytest.approx(np.hypot(6.0, 2.0), rel=0.15)
    assert fix.hdop.min() >= 1.5 and fix.hdop.max() <= 4.0
    used = np.sum(np.isfinite(fix.cn0_dbhz), axis=1)
    np.testing.assert_array_equal(used, fix.num_sats)


def test_indoor_outages_ttff_and_reacquisition():
    s = GpsFixSettings()
    env = [(200.0, 320.0, "indoor"), (500.0, 620.0, "indoor")]
    fix = _static(900.0, env, s, 5)
    assert not fix.valid[fix.time_s < 31.0].any() and fix.valid[fix.time_s == 31.0].all()
    indoor = fix.environment == "indoor"
    assert 0.1 <= fix.valid[indoor].mean() <= 0.6
    wild = fix.valid & indoor
    assert np.median(np.abs(fix.error_pos_ned_m[wild, :2])) > 5.0
    assert any(a <= 320.0 and b > 320.0 for a, b in fix.outages) or fix.valid[
        (fix.time_s >= 320.0) & (fix.time_s < 325.0)].all()
    assert np.isnan(fix.pos_ned_m[~fix.valid]).all()
    hs = _static(900.0, env, HsgpsFixSettings(), 5)
    assert not hs.valid[hs.time_s < 150.0].any() and hs.valid[hs.time_s == 150.0].all()


def test_hsgps_about_twice_agps_errors_and_same_seed():
    a = _static(3600.0, [(0.0, 1e9, "urban")], GpsFixSettings(ttff_s=0.0), 6)
    h = _static(3600.0, [(0.0, 1e9, "urban")], HsgpsFixSettings(ttff_s=0.0), 6)
    ok_a, ok_h = ~a.is_outlier, ~h.is_outlier
    ratio = np.std(h.error_pos_ned_m[ok_h, :2]) / np.std(a.error_pos_ned_m[ok_a, :2])
    assert 1.6 <= ratio <= 3.0
    assert h.is_outlier.mean() > a.is_outlier.mean()
    b = _static(3600.0, [(0.0, 1e9, "urban")], GpsFixSettings(ttff_s=0.0), 6)
    np.testing.assert_array_equal(a.error_pos_ned_m, b.error_pos_ned_m)
