"""Pedestrian hybrid EKF on synthetic data: consistency (NEES), bias/coefficient recovery through
an outage, and the GPS quality rules with their reasons."""

from __future__ import annotations

import numpy as np
from scipy.stats import chi2

from estimators.hybrid import GpsEpoch, HybridInputs, HybridSettings, QualityRules, run_hybrid
from estimators.hybrid.gps_quality import QualityMonitor


def _walk(seed=0, duration_s=400.0, fs=25.0, outage=(150.0, 250.0)):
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
    sig = 3.0
    epochs = []
    for k in range(0, t.size, int(fs)):
        if outage[0] <= t[k] < outage[1]:
            continue
        pos = np.array([north[k], east[k]]) + sig * rng.standard_normal(2)
        vel = v[k] * np.array([np.cos(psi_true[k]), np.sin(psi_true[k])])
        epochs.append(GpsEpoch(int(t[k] * 1e9), pos, np.eye(2) * sig**2,
                               vel + 0.1 * rng.standard_normal(2), 1.0, 40.0))
    return inp, epochs, north, east


def test_nees_within_95_percent_bounds_for_90_percent_of_epochs():
    fractions = []
    for seed in range(3):
        inp, epochs, north, east = _walk(seed)
        s = HybridSettings(q_pos_m2ps=0.02, sigma_speed_mps=0.12, sigma_heading_rad=np.radians(3),
                           sigma_course_extra_rad=0.0, rules=QualityRules(coefficients=False))
        res = run_hybrid(inp, s, epochs, 0, (north[0], east[0]))
        assert np.mean([not r.decision.accepted for r in res.epochs]) <= 0.02  # NIS tail
        j = np.searchsorted(res.step_index, [r.index for r in res.epochs], side="right") - 1
        nees = []
        for r, jj in zip(res.epochs, j, strict=True):
            d = np.array([north[r.index] - res.north_m[r.index],
                          east[r.index] - res.east_m[r.index]])
            nees.append(d @ np.linalg.solve(res.cov_ne_m2[jj], d))
        nees = np.array(nees)
        fractions.append(np.mean((nees >= chi2.ppf(0.025, 2)) & (nees <= chi2.ppf(0.975, 2))))
        err = np.hypot(res.north_m - north, res.east_m - east)
        assert np.percentile(err, 95) < 6.0
    assert min(fractions) >= 0.9, fractions


def test_outage_bridged_and_states_estimated():
    inp, epochs, north, east = _walk(5)
    res = run_hybrid(inp, HybridSettings(), epochs, 0, (north[0], east[0]))
    err = np.hypot(res.north_m - north, res.east_m - east)
    t = inp.t_s
    assert err[(t > 150) & (t < 250)].max() < 10.0
    last = res.epochs[-1]
    assert np.allclose(last.coefficients @ [1.0, 1.8, 2.5], [0.3, 0.45, 0.05] @ np.array(
        [1.0, 1.8, 2.5]), atol=0.05)
    # no heading-bias aiding after t = 100 s: the bias is tracked through course and position
    # (truth: 3° + 0.05°/s·t)
    assert abs(np.degrees(last.bias_rad) - (3.0 + 0.05 * t[-1])) < 3.0


def test_quality_rules_reasons_and_switches():
    ep = GpsEpoch(0, np.zeros(2), np.eye(2), np.array([2.0, 0.0]), 3.0, 20.0)
    dec = QualityMonitor(QualityRules()).screen(ep, walking=False)
    assert not dec.accepted
    assert any("HDOP 3.0" in r for r in dec.reasons)
    assert any("C/N0 20.0" in r for r in dec.reasons)
    assert any("standing" in r for r in dec.reasons)
    off = QualityRules(hdop=False, cn0=False, motion=False)
    assert QualityMonitor(off).screen(ep, walking=False).accepted
    fast = GpsEpoch(0, np.zeros(2), np.eye(2), np.array([4.0, 0.0]), 1.0, 40.0)
    assert "GPS speed 4.0" in QualityMonitor(QualityRules()).screen(fast, True).reason


def test_nis_gate_rejects_a_jump():
    inp, epochs, north, east = _walk(1, duration_s=120.0, outage=(0, 0))
    epochs[60].pos_ne_m = epochs[60].pos_ne_m + np.array([40.0, 0.0])
    res = run_hybrid(inp, HybridSettings(), epochs, 0, (north[0], east[0]))
    bad = res.epochs[60]
    assert not bad.decision.accepted and "NIS" in bad.decision.reason
    assert sum(not r.decision.accepted for r in res.epochs) <= 3
