"""Tests of estimators.pedestrian.steps: step detection, walking detection, motion recognition."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.pedestrian import steps as st
from tests.ped_signals import make_walk


@pytest.mark.parametrize("device,seed", [("pocket", 1), ("hand", 2), ("flat", 3)])
def test_step_count_error_within_1_percent(device, seed):
    w = make_walk(300.0, seed=seed, device=device, stops=((60.0, 70.0), (150.0, 155.0)),
                  freq_range_hz=(1.3, 2.4))
    det = st.detect_steps(w.accel_norm_mps2, 100.0)
    n_true = w.step_times_s.size
    assert abs(det.count - n_true) <= 0.01 * n_true, (det.count, n_true)
    # every true step has a detection within 0.1 s
    j = np.clip(np.searchsorted(det.step_times_s, w.step_times_s), 1, det.count - 1)
    near = np.minimum(np.abs(det.step_times_s[j] - w.step_times_s),
                      np.abs(det.step_times_s[j - 1] - w.step_times_s))
    assert np.percentile(near, 99) < 0.1


def test_no_steps_when_standing():
    rng = np.random.default_rng(0)
    a = 9.81 + rng.normal(0, 0.03, 3000)
    det = st.detect_steps(a, 100.0)
    assert det.count == 0
    assert not det.walking.any()


def test_walking_mask_and_from_steps():
    w = make_walk(120.0, seed=5, stops=((40.0, 50.0),))
    mask = st.detect_walking(w.accel_norm_mps2, 100.0)
    assert np.mean(mask == w.walking) > 0.98
    det = st.detect_steps(w.accel_norm_mps2, 100.0)
    mask2 = st.walking_from_steps(w.time_s, det.step_times_s)
    assert np.mean(mask2 == w.walking) > 0.99
    assert not mask2[(w.time_s > 41.0) & (w.time_s < 49.0)].any()


def test_motion_recognition_three_classes():
    fs = 100.0
    rng = np.random.default_rng(4)
    idle = 9.81 + rng.normal(0, 0.03, 1000)
    t = np.arange(1000) / fs
    vehicle = 9.81 + 0.3 * np.sin(2 * np.pi * 0.7 * t) + rng.normal(0, 0.1, 1000)
    walking = 9.81 + 2.5 * np.sin(2 * np.pi * 1.9 * t) + rng.normal(0, 0.1, 1000)
    a = np.concatenate([idle, vehicle, walking])
    motion, var = st.recognise_motion(a, fs)
    assert np.all(motion[200:1000] == st.MOTION_IDLE)
    assert np.all(motion[1200:2000] == st.MOTION_VEHICLE_OR_UNKNOWN)
    assert np.all(motion[2200:] == st.MOTION_WALKING)
    assert st.motion_class(float(var[2500])) == st.MOTION_WALKING
    custom = st.StepSettings(motion_walking_variance_min_m2ps4=10.0)
    assert np.all(st.recognise_motion(a, fs, custom)[0][2200:] == st.MOTION_VEHICLE_OR_UNKNOWN)
