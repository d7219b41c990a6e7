"""Tests of estimators.pedestrian.step_frequency (thesis Appendix D)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage

from estimators.pedestrian import step_frequency as sf
from tests.ped_signals import make_walk


@pytest.fixture(scope="module")
def walk():
    return make_walk(120.0, seed=11, stops=((50.0, 56.0),), freq_range_hz=(1.4, 2.3))


def _interior(w, margin_s=1.5):
    return ndimage.binary_erosion(w.walking, iterations=int(margin_s * w.sample_rate_hz))


def test_periodogram_rms_error_over_2s_windows(walk):
    f = sf.sliding_periodogram_frequency(walk.accel_norm_mps2, 100.0, 2.0, centred=True)
    m = _interior(walk)
    rms = np.sqrt(np.mean((f[m] - walk.step_freq_hz[m]) ** 2))
    assert rms <= 0.05, rms


def test_sliding_periodogram_equals_zero_padded_periodogram(walk):
    a = walk.accel_norm_mps2
    fast = sf.sliding_periodogram_frequency(a, 100.0, 2.0, centred=False)
    lo, hi = sf.window_bounds(a.size, 200, centred=False)
    for k in [2500, 4000, 7000, 11999]:  # walking samples
        ref = sf.periodogram_frequency(a[lo[k]:hi[k]], 100.0, nfft=2**15)
        assert fast[k] == pytest.approx(ref, abs=0.005)


@pytest.mark.parametrize("method,tol_hz", [("welch", 0.06), ("levinson", 0.06),
                                           ("prony", 0.06)])
def test_other_estimators_track_frequency(walk, method, tol_hz):
    f = sf.sliding_frequency(walk.accel_norm_mps2, 100.0, 2.0, method, hop_s=0.5)
    m = _interior(walk)
    rms = np.sqrt(np.mean((f[m] - walk.step_freq_hz[m]) ** 2))
    assert rms <= tol_hz, rms


def test_modcov_mostly_right_but_locks_on_harmonics_sometimes(walk):
    """As in the thesis (Appendix D: HR methods 'fail in many cases' over 2 s windows): modcov
    is accurate when it finds the fundamental but sometimes picks the 2nd harmonic."""
    f = sf.sliding_frequency(walk.accel_norm_mps2, 100.0, 2.0, "modcov", hop_s=0.5)
    m = _interior(walk)
    err = np.abs(f[m] - walk.step_freq_hz[m])
    assert np.median(err) < 0.03
    assert np.mean(err > 0.2) < 0.15


def test_modcov_order_selectable(walk):
    seg = walk.accel_norm_mps2[2000:2200]
    f_true = walk.step_freq_hz[2100]
    for order in (8, 14, 20):
        assert sf.modified_covariance_frequency(seg, 100.0, order=order) == pytest.approx(
            f_true, abs=0.08)


def test_levinson_durbin_matches_toeplitz_solve():
    from scipy.linalg import solve_toeplitz
    rng = np.random.default_rng(0)
    x = rng.normal(size=500)
    x = np.convolve(x, [1, 0.6, -0.3], mode="same")
    r = np.array([np.dot(x[: 500 - k], x[k:]) / 500 for k in range(7)])
    a, _ = sf.levinson_durbin(r, 6)
    np.testing.assert_allclose(a[1:], -solve_toeplitz(r[:6], r[1:7]), atol=1e-10)


def test_step_timing_frequency():
    t = np.cumsum(np.full(10, 0.5))
    tt, ff = sf.step_timing_frequency(t, 2)
    np.testing.assert_allclose(ff, 2.0)
    np.testing.assert_allclose(tt, t[2:])
    q = sf.step_timing_frequency_at(np.array([0.1, 1.6, 9.0]), t, 1)
    assert np.isnan(q[0]) and q[1] == pytest.approx(2.0) and q[2] == pytest.approx(2.0)


def test_kalman_sinusoid_tracker_converges_on_synthetic_tone():
    fs = 100.0
    t = np.arange(0, 30, 1 / fs)
    rng = np.random.default_rng(2)
    f_true = 1.7 + 0.2 * t / 30
    a = 9.81 + 2.0 * np.sin(2 * np.pi * np.cumsum(f_true) / fs) + rng.normal(0, 0.2, t.size)
    f = sf.kalman_tracker_frequency(a, fs, init_freq_hz=1.5)
    late = t > 10
    assert np.sqrt(np.mean((f[late] - f_true[late]) ** 2)) < 0.03
