"""Tests of estimators.attitude.magcal: ellipse/ellipsoid calibration, interference detection."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators import frames as fr
from estimators.attitude.leveling import level_from_accel, tilt_compensated_heading_rad
from estimators.attitude.magcal import (
    apply_ellipsoid,
    apply_horizontal,
    detect_interference,
    fit_ellipsoid,
    fit_horizontal_ellipse,
    flags_to_intervals,
)
from tests.attitude_synth import B_TOTAL_T, DECL_DEG, DIP_DEG, G, field_ned_T, make_motion


def test_ellipsoid_fit_recovers_hard_and_soft_iron():
    m = make_motion(seed=11, duration_s=120.0, kind="tumble", rest_s=0.0)
    cal = fit_ellipsoid(m.mag_frd_T, B_TOTAL_T)
    corrected = apply_ellipsoid(m.mag_frd_T, cal)
    norm_err = np.linalg.norm(corrected, axis=1) / B_TOTAL_T - 1.0
    assert np.sqrt(np.mean(norm_err**2)) < 0.005  # 0.2 % noise
    raw_err = np.linalg.norm(m.mag_frd_T, axis=1) / B_TOTAL_T - 1.0
    assert np.sqrt(np.mean(raw_err**2)) > 0.05  # the distortion was real
    assert np.allclose(cal.hard_iron_frd_T, m.hard_iron_T, atol=0.01 * B_TOTAL_T)
    # W·S must be a rotation (the fit cannot see a rotation of the soft iron)
    ws = cal.soft_iron_correction @ m.soft_iron
    assert np.allclose(ws @ ws.T, np.eye(3), atol=0.02)
    # directions, not only norms: the field angle error after calibration is small
    ang = np.arccos(np.clip(np.sum(corrected * m.mag_clean_frd_T, 1) / (
        np.linalg.norm(corrected, axis=1) * np.linalg.norm(m.mag_clean_frd_T, axis=1)), -1, 1))
    assert np.degrees(np.median(ang)) < 1.5


def test_ellipsoid_fit_rejects_planar_data():
    th = np.linspace(0, 2 * np.pi, 400)
    ring = np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], 1) * B_TOTAL_T
    with pytest.raises(ValueError):
        fit_ellipsoid(ring)


def test_horizontal_ellipse_fit_on_calibration_turn():
    """Level 360° turn (thesis §4.2): fit offsets/scale factors on the levelled field, then the
    magnetic heading error drops from tens of degrees to below 1°."""
    n = 3000
    heading = np.linspace(0, 2 * np.pi, n)
    q = fr.euler_zyx_to_quat(np.zeros(n), np.zeros(n), heading)
    m_true = fr.quat_rotate(fr.quat_conjugate(q), np.tile(field_ned_T(), (n, 1)))
    rng = np.random.default_rng(5)
    distortion = np.diag([1.12, 0.9, 1.0])
    hard = np.array([0.25, -0.18, 0.05]) * B_TOTAL_T
    m = m_true @ distortion.T + hard + rng.normal(0, 0.002 * B_TOTAL_T, (n, 3))
    f = np.tile([0.0, 0.0, -G], (n, 1))
    roll, pitch = level_from_accel(f)
    h_ref = B_TOTAL_T * math.cos(math.radians(DIP_DEG))
    cal = fit_horizontal_ellipse(m[:, 0], m[:, 1], h_ref)
    hx, hy = apply_horizontal(m[:, 0], m[:, 1], cal)
    assert np.isclose(cal.radius_T, h_ref)
    assert cal.residual_rms_T < 0.01 * h_ref
    decl = math.radians(DECL_DEG)
    raw = tilt_compensated_heading_rad(m, roll, pitch, decl)
    fixed = tilt_compensated_heading_rad(np.stack([hx, hy, m[:, 2]], 1), roll, pitch, decl)
    err_raw = np.degrees(np.abs(fr.wrap_rad(raw - heading)))
    err_fix = np.degrees(np.abs(fr.wrap_rad(fixed - heading)))
    assert err_raw.max() > 10.0
    assert err_fix.max() < 1.0


def test_interference_detection_recall_and_false_alarms():
    dist = [(30.0, 8.0, "magnitude"), (60.0, 12.0, "magnitude"), (90.0, 10.0, "rotation")]
    m = make_motion(seed=12, duration_s=120.0, kind="walk", disturbances=dist)
    mag_cal = (m.mag_frd_T - m.hard_iron_T) @ np.linalg.inv(m.soft_iron).T
    # attitude estimate with a realistic 1° tilt error
    q_est = fr.quat_multiply(m.quat_true, fr.euler_zyx_to_quat(math.radians(1.0), 0.0, 0.0))
    det = detect_interference(m.t_s, mag_cal, q_est, B_TOTAL_T, DIP_DEG)
    magdip = m.disturbed == 1
    clean = m.disturbed == 0
    assert det.flags[magdip].mean() >= 0.95
    assert det.flags[clean].mean() <= 0.05
    # a pure rotation of the field keeps magnitude and dip: undetectable by this test (mismatch)
    assert det.flags[m.disturbed == 2].mean() < 0.05
    assert len(det.intervals_s) >= 2
    starts = [a for a, _ in det.intervals_s]
    assert any(abs(s - 30.0) < 1.0 for s in starts) and any(abs(s - 60.0) < 1.0 for s in starts)
    assert np.allclose(np.median(det.dip_deg[clean]), DIP_DEG, atol=1.5)


def test_flags_to_intervals():
    t = np.arange(10.0)
    f = np.array([0, 1, 1, 0, 0, 1, 0, 0, 1, 1], bool)
    assert flags_to_intervals(t, f) == [(1.0, 2.0), (5.0, 5.0), (8.0, 9.0)]
    assert flags_to_intervals(t, np.zeros(10, bool)) == []


def _car_turning(rng, n=600, pitch_bias_deg=0.0):
    """A nearly level car through every heading: true attitudes, magnetometer (FRD) of a field
    attenuated by the car body (soft iron 0.85·(I + ε)) with a 25 % hard iron, and the attitude
    a filter would report (true plus a body-fixed pitch bias)."""
    heading = np.linspace(0.0, 6 * np.pi, n)
    roll, pitch = np.radians(rng.normal(0, 1.0, n)), np.radians(rng.normal(0, 1.0, n))
    q_true = fr.euler_zyx_to_quat(roll, pitch, heading)
    soft = 0.85 * np.array([[1.05, 0.01, -0.01], [0.01, 0.97, 0.005], [-0.01, 0.005, 1.02]])
    hard = np.array([8e-6, -7e-6, 3e-6])
    b_body = fr.quat_rotate(fr.quat_conjugate(q_true), np.tile(field_ned_T(), (n, 1)))
    mag = b_body @ soft.T + hard + rng.normal(0, 5e-8, (n, 3))
    q_est = fr.euler_zyx_to_quat(roll, pitch + math.radians(pitch_bias_deg), heading)
    return q_true, q_est, mag, hard


def _calibrated_dip_deg(cal, mag, q_true):
    m_ned = fr.quat_rotate(q_true, (mag - cal.hard_iron_frd_T) @ cal.soft_iron_correction.T)
    return float(np.degrees(np.median(np.arctan2(m_ned[:, 2],
                                                 np.hypot(m_ned[:, 0], m_ned[:, 1])))))


def test_attitude_aided_fit_of_an_attenuating_level_car():
    """Scale-free: the car's 15 % attenuation no longer tilts the calibrated field (with the
    reference strength imposed the dip comes out ≈ 4° too steep). Level: the soft iron's third
    column, which a level car barely observes, is held at identity, and a 1° pitch bias of the
    aiding attitude still leaves the horizontal hard iron within 0.5 µT."""
    from estimators.attitude.magcal import fit_hard_iron_with_attitude

    rng = np.random.default_rng(4)
    q_true, q_est, mag, hard = _car_turning(rng)
    plain = fit_hard_iron_with_attitude(mag, q_true, B_TOTAL_T, DIP_DEG, soft_iron=True)
    free = fit_hard_iron_with_attitude(mag, q_true, B_TOTAL_T, DIP_DEG, soft_iron=True,
                                       scale_free=True, level=True)
    assert abs(_calibrated_dip_deg(plain, mag, q_true) - DIP_DEG) > 2.5
    assert abs(_calibrated_dip_deg(free, mag, q_true) - DIP_DEG) < 0.5
    np.testing.assert_allclose(free.hard_iron_frd_T[:2], hard[:2], atol=0.5e-6)
    _, q_est, mag, hard = _car_turning(rng, pitch_bias_deg=1.0)
    held = fit_hard_iron_with_attitude(mag, q_est, B_TOTAL_T, DIP_DEG, soft_iron=True,
                                       scale_free=True, level=True)
    np.testing.assert_array_equal(held.soft_iron_correction[:, 2], [0.0, 0.0, 1.0])
    np.testing.assert_allclose(held.hard_iron_frd_T[:2], hard[:2], atol=0.5e-6)


def _phone_poses(rng, n=3000, level_only=False, disturbed_share=0.0):
    """A phone held in the hand, put in a pocket, held at the ear (tilts 0 / −75 / 70° pitch,
    roll 0 / 60 / −20°) while its holder turns; MTi-like iron (hard 5 % of |B|, soft 3 % / 1.5 %)
    and 0.2 % noise. Returns (mag, true down in body axes, hard iron, soft iron)."""
    pose = np.zeros(n, int) if level_only else rng.integers(0, 3, n)
    roll = np.radians(np.array([0.0, 60.0, -20.0]))[pose] + 0.05 * rng.standard_normal(n)
    pitch = np.radians(np.array([5.0, -75.0, 70.0]))[pose] + 0.05 * rng.standard_normal(n)
    q = fr.euler_zyx_to_quat(roll, pitch, rng.uniform(-np.pi, np.pi, n))
    body = fr.quat_rotate(fr.quat_conjugate(q), np.tile(field_ned_T(), (n, 1)))
    off = 0.015 * rng.standard_normal(3)
    soft = np.eye(3) + np.diag(0.03 * rng.standard_normal(3))
    soft[0, 1] = soft[1, 0] = off[0]
    soft[0, 2] = soft[2, 0] = off[1]
    soft[1, 2] = soft[2, 1] = off[2]
    hard = 0.05 * B_TOTAL_T * rng.standard_normal(3)
    mag = body @ soft.T + hard + 0.002 * B_TOTAL_T * rng.standard_normal((n, 3))
    bad = rng.random(n) < disturbed_share
    mag[bad] += 0.3 * B_TOTAL_T * fr.quat_rotate(q[bad], np.tile([0.0, 1.0, 0.0], (bad.sum(), 1)))
    down = fr.quat_rotate(fr.quat_conjugate(q), np.tile([0.0, 0.0, 1.0], (n, 1)))
    return mag, down, hard, soft, bad


def _tilted(down, rng, sigma_deg):
    """The down vector of a tilt estimate with ``sigma_deg`` of error per axis."""
    err = fr.rotvec_to_quat(np.radians(sigma_deg) * rng.standard_normal(down.shape))
    return fr.quat_rotate(err, down)


@pytest.mark.parametrize("disturbed_share", [0.0, 0.1])
def test_tilt_aided_fit_recovers_the_iron_of_a_phone_moved_between_poses(disturbed_share):
    """Strength and dip with the tilt only (no heading, which is random here): hard and soft
    iron recovered to the noise, with 0.5° tilt errors, and with 10 % of the samples disturbed
    by a 30 % field (the robust loss)."""
    from estimators.attitude.magcal import fit_iron_with_tilt

    rng = np.random.default_rng(21)
    mag, down, hard, soft, bad = _phone_poses(rng, disturbed_share=disturbed_share)
    cal = fit_iron_with_tilt(mag, _tilted(down, rng, 0.5), B_TOTAL_T, DIP_DEG)
    np.testing.assert_allclose(cal.hard_iron_frd_T, hard, atol=0.005 * B_TOTAL_T)
    np.testing.assert_allclose(cal.soft_iron_correction @ soft, np.eye(3), atol=0.01)
    b = apply_ellipsoid(mag[~bad], cal)
    assert np.sqrt(np.mean((np.linalg.norm(b, axis=1) / B_TOTAL_T - 1.0) ** 2)) < 0.004
    raw = np.linalg.norm(mag[~bad], axis=1) / B_TOTAL_T - 1.0
    assert np.sqrt(np.mean(raw**2)) > 0.03  # the iron was real
    dip = np.degrees(np.arcsin(np.einsum("ij,ij->i", b, down[~bad])
                               / np.linalg.norm(b, axis=1)))
    assert abs(np.median(dip) - DIP_DEG) < 0.2


def test_tilt_aided_fit_of_a_level_phone_keeps_the_unobserved_iron_at_its_prior():
    """One pose (the phone level in the hand) observes the horizontal iron, not the vertical
    soft iron: those parameters stay at the prior (here identity) instead of wandering."""
    from estimators.attitude.magcal import fit_iron_with_tilt

    rng = np.random.default_rng(22)
    mag, down, hard, soft, _ = _phone_poses(rng, level_only=True)
    cal = fit_iron_with_tilt(mag, _tilted(down, rng, 0.5), B_TOTAL_T, DIP_DEG)
    np.testing.assert_allclose(cal.hard_iron_frd_T[:2], hard[:2], atol=0.02 * B_TOTAL_T)
    assert abs(cal.soft_iron_correction[2, 2] - 1.0) < 0.05
    with pytest.raises(ValueError, match="fewer than 20"):
        fit_iron_with_tilt(mag[:10], down[:10], B_TOTAL_T, DIP_DEG)
