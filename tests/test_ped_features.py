"""Tests of estimators.pedestrian.features (thesis Table 3.3)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.pedestrian import features as fe


@pytest.mark.parametrize("centred", [False, True])
@pytest.mark.parametrize("window_s", [1.0, 2.0, 5.0])
def test_time_window_features_match_brute_force(centred, window_s):
    rng = np.random.default_rng(3)
    fs = 50.0
    a = 9.8 + np.sin(np.arange(700) * 0.23) * 2 + rng.normal(0, 0.3, 700)
    feat = fe.time_window_features(a, fs, window_s, centred, with_freq=False)
    lo, hi = fe.window_bounds(a.size, int(round(window_s * fs)), centred)
    jerk = np.concatenate([[0.0], np.diff(a) * fs])
    for k in [0, 1, 37, 350, 698, 699]:
        seg = a[lo[k]:hi[k]]
        assert feat.mean_mps2[k] == pytest.approx(seg.mean(), abs=1e-12)
        assert feat.var1_m2ps4[k] == pytest.approx(seg.var(), abs=1e-10)
        assert feat.rms1_mps2[k] == pytest.approx(seg.std(), abs=1e-8)
        assert feat.m3_m3ps6[k] == pytest.approx(np.mean((seg - seg.mean()) ** 3), abs=1e-9)
        assert feat.amp_mps2[k] == pytest.approx(np.ptp(seg), abs=1e-12)
        assert feat.var2_m2ps6[k] == pytest.approx(np.mean(jerk[lo[k]:hi[k]] ** 2), rel=1e-10)
        # ABS: deviation of each sample from the window mean at that sample
        assert feat.abs_mps2[k] == pytest.approx(
            np.mean(np.abs(a[lo[k]:hi[k]] - feat.mean_mps2[lo[k]:hi[k]])), abs=1e-10)


def test_window_bounds_causal_and_centred():
    lo, hi = fe.window_bounds(10, 4, centred=False)
    assert (lo[5], hi[5]) == (2, 6) and (lo[0], hi[0]) == (0, 1)
    lo, hi = fe.window_bounds(10, 4, centred=True)
    assert (lo[5], hi[5]) == (3, 7) and (lo[9], hi[9]) == (7, 10)


def test_features_of_sinusoid_have_closed_forms():
    fs, f0, amp = 100.0, 2.0, 1.5
    t = np.arange(0, 20, 1 / fs)
    a = 9.81 + amp * np.sin(2 * np.pi * f0 * t)
    feat = fe.time_window_features(a, fs, 2.0, centred=True)
    k = slice(300, 1700)
    np.testing.assert_allclose(feat.mean_mps2[k], 9.81, atol=1e-9)
    np.testing.assert_allclose(feat.rms1_mps2[k], amp / np.sqrt(2), rtol=1e-6)
    np.testing.assert_allclose(feat.amp_mps2[k], 2 * amp, rtol=3e-3)  # peaks fall between samples
    np.testing.assert_allclose(feat.abs_mps2[k], 2 * amp / np.pi, rtol=3e-3)
    np.testing.assert_allclose(feat.m3_m3ps6[k], 0.0, atol=1e-6)
    jerk_rms = 2 * fs * np.sin(np.pi * f0 / fs) * amp / np.sqrt(2)
    np.testing.assert_allclose(feat.rms2_mps3[k], jerk_rms, rtol=1e-3)
    # a 2 s rectangular window biases a pure tone by up to ±0.02 Hz (negative-frequency image)
    np.testing.assert_allclose(feat.freq_hz[k], f0, atol=0.03)


def test_step_window_features():
    fs = 100.0
    rng = np.random.default_rng(1)
    a = 9.8 + rng.normal(0, 1, 1000)
    steps = np.array([10, 70, 125, 190, 260])
    feat = fe.step_window_features(a, fs, steps, steps_per_window=2)
    assert feat.mean_mps2.size == 3
    seg = a[70:190]
    assert feat.mean_mps2[1] == pytest.approx(seg.mean())
    assert feat.var1_m2ps4[1] == pytest.approx(seg.var())
    assert feat.abs_mps2[1] == pytest.approx(np.mean(np.abs(seg - seg.mean())))
    assert feat.amp_mps2[1] == pytest.approx(np.ptp(seg))
    assert feat.freq_hz[1] == pytest.approx(2 * fs / 120)


def test_accel_norm():
    f = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, -9.81]])
    np.testing.assert_allclose(fe.accel_norm_mps2(f), [5.0, 9.81])
