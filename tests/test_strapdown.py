"""Tests of estimators.attitude.strapdown: Edwards' update, coning, rest detection, static bias."""

from __future__ import annotations

import math

import numpy as np

from estimators import frames as fr
from estimators.attitude.strapdown import (
    detect_rest,
    edwards_update,
    estimate_static_gyro_bias,
    integrate_gyro,
)
from tests.attitude_synth import make_motion


def test_constant_rate_is_integrated_exactly():
    rate = np.array([0.3, -0.2, 0.5])
    n = 101
    t = np.linspace(0.0, 1.0, n)
    q = integrate_gyro(t, np.tile(rate, (n, 1)), [1.0, 0.0, 0.0, 0.0])
    expected = fr.rotvec_to_quat(rate * 1.0)
    assert abs(abs(np.dot(q[-1], expected)) - 1.0) < 1e-12
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)


def test_edwards_single_step_matches_batch():
    q0 = fr.euler_zyx_to_quat(0.1, -0.2, 0.3)
    th_prev = np.array([0.01, 0.0, -0.02])
    th = np.array([0.02, 0.01, 0.0])
    q1 = edwards_update(q0, th, th_prev)
    t = np.array([0.0, 1.0, 2.0])
    q_batch = integrate_gyro(t, np.array([[0, 0, 0], th_prev, th]), q0)
    q_ref = edwards_update(edwards_update(q0, th_prev, np.zeros(3)), th, th_prev)
    assert np.allclose(q_batch[-1], q_ref, atol=1e-14)
    assert np.isclose(np.linalg.norm(q1), 1.0)


def test_noiseless_motion_reproduces_truth():
    m = make_motion(seed=3, duration_s=60.0, kind="pocket", noise=False, iron=False)
    q = integrate_gyro(m.t_s, m.gyro_frd_radps, m.quat_true[0], coning=False)
    err = fr.quat_to_rotvec(fr.quat_multiply(fr.quat_conjugate(m.quat_true), q))
    assert np.degrees(np.linalg.norm(err, axis=1)).max() < 1e-6


def _coning_increments(rate_hz=100.0, duration_s=2.0, half_angle=0.3, freq_hz=5.0):
    """Classical coning: q(t) = [cos(a/2), sin(a/2)·(cos Ωt, sin Ωt, 0)]; gyro increments are the
    integral of the body rate over each interval (what a sampled gyro delivers)."""
    sub = 200
    dt = 1.0 / rate_hz
    tf = np.arange(int(duration_s * rate_hz) * sub + 1) * (dt / sub)
    om = 2 * np.pi * freq_hz
    a = half_angle
    q = np.stack(
        [np.full_like(tf, np.cos(a / 2)), np.sin(a / 2) * np.cos(om * tf),
         np.sin(a / 2) * np.sin(om * tf), np.zeros_like(tf)], -1
    )
    # body rate ω = 2 q* q̇ (central differences on the fine grid)
    qd = np.gradient(q, tf, axis=0)
    w = 2 * fr.quat_multiply(fr.quat_conjugate(q), qd)[:, 1:]
    # trapezoidal increments per coarse interval
    inc = np.zeros((int(duration_s * rate_hz) + 1, 3))
    seg = 0.5 * (w[1:] + w[:-1]) * (dt / sub)
    inc[1:] = seg.reshape(-1, sub, 3).sum(axis=1)
    return np.arange(inc.shape[0]) * dt, inc / dt, q[::sub]


def test_coning_correction_reduces_error():
    t, gyro, q_true = _coning_increments()
    errs = []
    for coning in (False, True):
        q = integrate_gyro(t, gyro, q_true[0], coning=coning)
        e = fr.quat_to_rotvec(fr.quat_multiply(fr.quat_conjugate(q_true), q))
        errs.append(np.linalg.norm(e[-1]))
    assert errs[1] < 0.2 * errs[0]


def test_rest_detection_and_static_bias():
    m = make_motion(seed=4, duration_s=40.0, kind="walk", rest_s=10.0)
    rest = detect_rest(m.t_s, m.gyro_frd_radps, m.accel_frd_mps2)
    assert rest[m.t_s < 9.5].mean() > 0.99
    assert rest[(m.t_s > 14.0)].mean() < 0.05
    sb = estimate_static_gyro_bias(m.t_s, m.gyro_frd_radps, m.accel_frd_mps2)
    assert sb is not None and 8.5 < sb.rest_end_s <= 10.0
    true_bias = np.radians([0.122, -0.381, -0.622])
    # in-run GM part (σ 0.05 °/s) is in the truth too: 0.15 °/s tolerance, σ below 0.05 °/s
    assert np.all(np.abs(sb.gyro_bias_frd_radps - true_bias) < math.radians(0.15))
    assert np.all(sb.gyro_bias_sigma_frd_radps < math.radians(0.05))


def test_static_bias_none_when_starting_in_motion():
    m = make_motion(seed=5, duration_s=20.0, kind="walk", rest_s=0.0)
    assert estimate_static_gyro_bias(m.t_s, m.gyro_frd_radps, m.accel_frd_mps2) is None
