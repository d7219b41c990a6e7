"""Pedestrian hybrid EKF on synthetic data: consistency (NEES) of the thesis's white fix-error
model on white errors and of the Gauss–Markov fix-error states on time-correlated errors,
bias/coefficient recovery through an outage, the GPS quality rules with their reasons, the NIS
gate and its recovery after the filter (not the fixes) has drifted."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from estimators.hybrid import GpsEpoch, HybridInputs, HybridSettings, QualityRules, run_hybrid
from estimators.hybrid.gps_quality import QualityMonitor
from estimators.hybrid.loose_ped_ekf import PedestrianHybridEkf


def _walk(seed=0, duration_s=400.0, fs=25.0, outage=(150.0, 250.0), tau_s=None, sig=3.0,
          white_m=1.2):
    """Synthetic walk with 1 Hz fixes; reported σ ``sig`` per axis. ``tau_s`` None: white
    errors of σ ``sig``; else a first-order Gauss–Markov error (σ ``sig``, τ ``tau_s``) plus
    white noise ``white_m``."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, duration_s, 1 / fs)
    mean = 1.0 + 0.1 * np.sin(t / 40)
    freq = 1.8 + 0.1 * np.sin(t / 23)
    std = 2.5 + 0.3 * np.cos(t / 31)
    coef_true = np.array([0.3, 0.45, 0.05])
    v = mean * coef_true[0] + freq * coef_true[1] + std * coef_true[2]
    psi_true = 0.3 * np.sin(t / 50) + t / 200
    drift = np.radians(0.05) * t + np.radians(3.0)  # gyro heading bias (rad)
    north = np.concatenate([[0], np.cumsum(v[:-1] * np.cos(psi_true[:-1]) / fs)])
    east = np.concatenate([[0], np.cumsum(v[:-1] * np.sin(psi_true[:-1]) / fs)])
    clean = np.ones(t.size, bool)
    clean[(t > 100) & (t < 300)] = False
    inp = HybridInputs(t, mean, freq, std, np.ones(t.size, bool), psi_true + drift,
                       psi_true + np.radians(3.0) * rng.standard_normal(t.size), clean,
                       ~clean, coef_true * np.array([1.1, 0.93, 1.2]))
    a = np.exp(-1.0 / tau_s) if tau_s else 0.0
    gm = sig * rng.standard_normal(2)
    epochs = []
    for k in range(0, t.size, int(fs)):
        gm = a * gm + sig * np.sqrt(1 - a * a) * rng.standard_normal(2)
        if outage[0] <= t[k] < outage[1]:
            continue
        err = gm + white_m * rng.standard_normal(2) if tau_s else gm
        vel = v[k] * np.array([np.cos(psi_true[k]), np.sin(psi_true[k])])
        epochs.append(GpsEpoch(int(t[k] * 1e9), np.array([north[k], east[k]]) + err,
                               np.eye(2) * sig**2, vel + 0.1 * rng.standard_normal(2), 1.0, 40.0))
    return inp, epochs, north, east


def _nees_fraction(res, north, east):
    j = np.searchsorted(res.step_index, [r.index for r in res.epochs], side="right") - 1
    nees = []
    for r, jj in zip(res.epochs, j, strict=True):
        d = np.array([north[r.index] - res.north_m[r.index],
                      east[r.index] - res.east_m[r.index]])
        nees.append(d @ np.linalg.solve(res.cov_ne_m2[jj], d))
    nees = np.array(nees)
    return float(np.mean((nees >= chi2.ppf(0.025, 2)) & (nees <= chi2.ppf(0.975, 2))))


def _settings(model, **kw):
    return HybridSettings(q_pos_m2ps=0.02, sigma_speed_mps=0.12, sigma_heading_rad=np.radians(3),
                          sigma_course_extra_rad=0.0, rules=QualityRules(coefficients=False),
                          gps_error_model=model, **kw)


def test_white_model_nees_within_95_percent_bounds_on_white_fix_errors():
    fractions = []
    for seed in range(3):
        inp, epochs, north, east = _walk(seed)
        res = run_hybrid(inp, _settings("white"), epochs, 0, (north[0], east[0]))
        assert np.mean([not r.decision.accepted for r in res.epochs]) <= 0.02  # NIS tail
        fractions.append(_nees_fraction(res, north, east))
        err = np.hypot(res.north_m - north, res.east_m - east)
        assert np.percentile(err, 95) < 6.0
    assert min(fractions) >= 0.9, fractions


def test_gauss_markov_states_keep_nees_in_bounds_on_correlated_fix_errors():
    """τ = 30 s errors: the Gauss–Markov states stay consistent, the white model does not."""
    gm, white = [], []
    for seed in range(3):
        inp, epochs, north, east = _walk(seed, tau_s=30.0)
        res = run_hybrid(inp, _settings("gauss_markov", r_scale=1.0), epochs, 0,
                         (north[0], east[0]))
        assert np.mean([not r.decision.accepted for r in res.epochs]) <= 0.01  # NIS tail
        gm.append(_nees_fraction(res, north, east))
        err = np.hypot(res.north_m - north, res.east_m - east)
        assert np.percentile(err, 95) < 12.0
        res_w = run_hybrid(inp, _settings("white", r_scale=1.0), epochs, 0, (north[0], east[0]))
        white.append(_nees_fraction(res_w, north, east))
    assert min(gm) >= 0.9, gm
    assert max(white) < 0.6, white


@pytest.mark.parametrize("model,tau_s", [("white", None), ("gauss_markov", 30.0)])
def test_outage_bridged_and_states_estimated(model, tau_s):
    inp, epochs, north, east = _walk(5, tau_s=tau_s)
    res = run_hybrid(inp, HybridSettings(gps_error_model=model), epochs, 0, (north[0], east[0]))
    err = np.hypot(res.north_m - north, res.east_m - east)
    t = inp.t_s
    assert err[(t > 150) & (t < 250)].max() < 12.0
    last = res.epochs[-1]
    f = np.array([1.0, 1.8, 2.5])
    assert abs(last.coefficients @ f - np.array([0.3, 0.45, 0.05]) @ f) < 0.05
    # no heading-bias aiding after t = 100 s: the bias is tracked through course and position
    # (truth: 3° + 0.05°/s·t)
    assert abs(np.degrees(last.bias_rad) - (3.0 + 0.05 * t[-1])) < 3.0


def test_quality_rules_reasons_and_switches():
    ep = GpsEpoch(0, np.zeros(2), np.eye(2) * 12.0**2, np.array([2.0, 0.0]), 3.0, 20.0)
    dec = QualityMonitor(QualityRules(accuracy=True)).screen(ep, walking=False)
    assert not dec.accepted
    assert any("HDOP 3.0" in r for r in dec.reasons)
    assert any("C/N0 20.0" in r for r in dec.reasons)
    assert any("standing" in r for r in dec.reasons)
    assert any("reported accuracy 12.0 m" in r for r in dec.reasons)
    assert not any("accuracy" in r for r in QualityMonitor(QualityRules()).screen(ep, False)
                   .reasons)  # the accuracy rule is off by default
    off = QualityRules(hdop=False, cn0=False, motion=False)
    assert QualityMonitor(off).screen(ep, walking=False).accepted
    fast = GpsEpoch(0, np.zeros(2), np.eye(2), np.array([4.0, 0.0]), 1.0, 40.0)
    assert "GPS speed 4.0" in QualityMonitor(QualityRules()).screen(fast, True).reason
    nocov = GpsEpoch(0, np.zeros(2), np.full((2, 2), np.nan), np.zeros(2), 1.0, 40.0)
    assert np.isnan(nocov.accuracy_m)
    assert QualityMonitor(QualityRules(accuracy=True)).screen(nocov, True).accepted


def test_nis_gate_rejects_a_jump():
    inp, epochs, north, east = _walk(1, duration_s=120.0, outage=(0, 0), tau_s=30.0)
    epochs[60].pos_ne_m = epochs[60].pos_ne_m + np.array([40.0, 0.0])
    res = run_hybrid(inp, HybridSettings(), epochs, 0, (north[0], east[0]))
    bad = res.epochs[60]
    assert not bad.decision.accepted and "NIS" in bad.decision.reason
    assert sum(not r.decision.accepted for r in res.epochs) <= 3


def test_nis_recovery_after_the_filter_drifted():
    """After an outage every fix is 60 m away (the filter has drifted, the fixes agree): with
    recovery the filter rejoins them after nis_recovery_s; without it, it never does."""
    inp, epochs, north, east = _walk(2, duration_s=240.0, outage=(100.0, 160.0))
    shift = np.array([60.0, 0.0])
    for e in epochs:
        if e.t_ns >= 160e9:
            e.pos_ne_m = e.pos_ne_m + shift  # equivalent to a 60 m filter drift
    t = inp.t_s
    late = t > 200
    for recovery_s, expect_rejoined in ((3.0, True), (0.0, False)):
        s = HybridSettings(gps_error_model="white",
                           rules=QualityRules(nis_recovery_s=recovery_s, coefficients=False))
        res = run_hybrid(inp, s, epochs, 0, (north[0], east[0]))
        err = np.hypot(res.north_m - shift[0] - north, res.east_m - east)  # vs shifted fixes
        after = [r for r in res.epochs if r.t_ns >= 160e9]
        if expect_rejoined:
            first_ok = next(i for i, r in enumerate(after) if r.decision.accepted)
            assert 2 <= first_ok <= 4, first_ok  # ≈ 3 s of 1 Hz fixes rejected first
            assert "inflated" in after[first_ok].decision.reason
            assert np.percentile(err[late], 95) < 6.0
        else:
            assert not any(r.decision.accepted for r in after)
            assert err[late].min() > 40.0


def test_unknown_error_model_is_refused():
    with pytest.raises(ValueError, match="gps_error_model"):
        PedestrianHybridEkf(HybridSettings(gps_error_model="coloured"), np.zeros(2))


def _stream(inp, s, epochs, init):
    """The batch loop of run_hybrid through the streaming API (one propagate per step)."""
    t = inp.t_s
    f = np.column_stack([inp.mean_mps2, inp.freq_hz, inp.std_mps2])
    dt = np.diff(t, append=2 * t[-1] - t[-2])
    ep_idx = np.searchsorted(t, [e.t_ns / 1e9 for e in epochs])
    n_step = int(round(s.step_s / np.median(dt)))
    h_step = int(round(1.0 / s.heading_rate_hz / np.median(dt)))
    starts = sorted(set(range(0, t.size, n_step)) | set(ep_idx) | set(range(0, t.size, h_step)))
    ekf = PedestrianHybridEkf(s, init, inp.coefficients)
    north = np.full(t.size, np.nan)
    recs, covs = [], []
    for a, b in zip(starts, [*starts[1:], t.size], strict=True):
        for j in np.flatnonzero(ep_idx == a):
            recs.append(ekf.gps_epoch(epochs[j], t[a], f[a], bool(inp.walking[a]),
                                      inp.psi_primary_rad[a], 0.0))
        if a % h_step == 0 and inp.field_clean[a]:
            ekf.heading_update(inp.psi_primary_rad[a], inp.psi_aiding_rad[a])
        north[a] = ekf.pos[0]
        covs.append(ekf.P[:2, :2].copy())
        path, _psi, _v = ekf.propagate(dt[a:b], f[a:b], inp.walking[a:b],
                                       inp.psi_primary_rad[a:b], inp.interference[a:b])
        north[a + 1:b] = path[:-1, 0]
    return north, np.array(covs), recs


@pytest.mark.parametrize("model", ["gauss_markov", "white"])
def test_streaming_steps_equal_the_batch_run(model):
    """The streaming filter stepped by hand (as a live caller would) and run_hybrid (several
    steps per compiled call) give the same track, covariances and epoch decisions."""
    inp, epochs, north, east = _walk(3, duration_s=200.0, outage=(80.0, 120.0), tau_s=30.0)
    epochs[50].pos_ne_m = epochs[50].pos_ne_m + np.array([40.0, 0.0])  # one NIS rejection
    s = HybridSettings(gps_error_model=model)
    res = run_hybrid(inp, s, epochs, 0, (north[0], east[0]))
    n_s, covs, recs = _stream(inp, s, epochs, (north[0], east[0]))
    np.testing.assert_allclose(res.north_m, n_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(res.cov_ne_m2, covs, rtol=1e-12, atol=1e-12)
    assert [r.decision.reason for r in res.epochs] == [r.decision.reason for r in recs]
    assert [r.mode for r in res.epochs] == [r.mode for r in recs]
    assert not res.epochs[50].decision.accepted
    assert res.heading_index.size > 50  # the heading aiding ran (clean field before 100 s)


@pytest.mark.parametrize("model", ["white", "gauss_markov"])
def test_reported_accuracy_floor(model):
    """A centimetre (RTK) fix is weighted as one at ``min_fix_sigma_m`` per axis, its shape kept;
    a metre-level fix is used as reported."""
    s = HybridSettings(gps_error_model=model, min_fix_sigma_m=0.3)
    ekf = PedestrianHybridEkf(s, [0.0, 0.0], np.array([0.0, 0.7, 0.0]))
    scale = s.gps_white_fraction ** 2 * s.r_scale if model == "gauss_markov" else s.r_scale
    rtk = np.array([[1.0e-4, 0.5e-4], [0.5e-4, 3.0e-4]])  # m²: σ ≈ 1.4 cm
    _z, _h, r = ekf.position_model(GpsEpoch(0, np.array([1.0, 2.0]), rtk))
    np.testing.assert_allclose(r / scale, rtk * 0.09 / 2.0e-4)  # ½·trace → 0.3²
    metre = np.diag([4.0, 9.0])
    _z, _h, r = ekf.position_model(GpsEpoch(0, np.array([1.0, 2.0]), metre))
    np.testing.assert_allclose(r / scale, metre)
