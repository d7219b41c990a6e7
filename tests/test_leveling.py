"""Tests of estimators.attitude.leveling: levelling, tilt-compensated heading, six-position."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import frames as fr
from estimators.attitude.leveling import (
    initial_attitude_quat,
    level_from_accel,
    magnetic_heading_rad,
    six_position_calibration,
    tilt_compensated_heading_rad,
)
from tests.attitude_synth import DECL_DEG, G, field_ned_T

angle = st.floats(-math.pi, math.pi, allow_nan=False)
tilt = st.floats(-1.4, 1.4, allow_nan=False)


def _body(q, v_ned):
    return fr.quat_rotate(fr.quat_conjugate(q), v_ned)


@settings(max_examples=150, deadline=None)
@given(tilt, tilt, angle)
def test_levelling_recovers_roll_pitch(roll, pitch, heading):
    q = fr.euler_zyx_to_quat(roll, pitch, heading)
    f = _body(q, np.array([0.0, 0.0, -G]))
    assert np.isclose(np.linalg.norm(f), G)
    r2, p2 = level_from_accel(f)
    assert abs(fr.wrap_rad(r2 - roll)) < 1e-9
    assert abs(p2 - pitch) < 1e-9


@settings(max_examples=150, deadline=None)
@given(tilt, tilt, angle)
def test_tilt_compensated_heading_with_declination(roll, pitch, heading):
    q = fr.euler_zyx_to_quat(roll, pitch, heading)
    m = _body(q, field_ned_T())
    psi = tilt_compensated_heading_rad(m, roll, pitch, math.radians(DECL_DEG))
    assert abs(fr.wrap_rad(psi - heading)) < 1e-9
    # the attitude-based form gives the same below the EASR threshold
    if abs(pitch) < math.radians(59.0):
        psi_q = magnetic_heading_rad(m, q, math.radians(DECL_DEG))
        assert abs(fr.wrap_rad(psi_q - heading)) < 1e-9


def test_magnetic_heading_in_easr_frame_matches_device_heading():
    rng = np.random.default_rng(0)
    q = fr.quat_normalize(rng.normal(size=(500, 4)))
    m = _body(q, np.tile(field_ned_T(), (500, 1)))
    psi = magnetic_heading_rad(m, q, math.radians(DECL_DEG))
    dev = np.radians(fr.device_heading_deg(q))
    assert np.abs(fr.wrap_rad(psi - dev)).max() < 1e-9
    # and a heading error of the attitude appears one-to-one in the magnetic heading
    q_off = fr.quat_multiply(fr.euler_zyx_to_quat(0.0, 0.0, 0.2), q)
    psi_off = magnetic_heading_rad(m, q_off, math.radians(DECL_DEG))
    assert np.abs(fr.wrap_rad(psi_off - dev)).max() < 1e-9


def test_tilt_error_sensitivity_matches_eq_4_6():
    """A 1° roll error (tilt about the north axis) at heading 0 and dip 58.73° gives the heading
    error atan(tan δ · sin τ) ≈ 1.6° (eq. 4.6)."""
    dip = math.radians(58.73)
    q = fr.euler_zyx_to_quat(0.0, 0.0, 0.0)
    m = _body(q, field_ned_T())
    tau = math.radians(1.0)
    psi = tilt_compensated_heading_rad(m, tau, 0.0, math.radians(DECL_DEG))
    expected = math.atan(math.tan(dip) * math.sin(tau))
    assert abs(abs(psi) - expected) < 0.02 * expected
    assert 1.5 < math.degrees(abs(psi)) < 1.8


def test_initial_attitude_from_accel_and_mag():
    q_true = fr.euler_zyx_to_quat(0.2, -0.4, 2.5)
    f = _body(q_true, np.array([0.0, 0.0, -G]))
    m = _body(q_true, field_ned_T())
    q = initial_attitude_quat(f, m, math.radians(DECL_DEG))
    assert abs(abs(np.dot(q, q_true)) - 1.0) < 1e-12
    assert np.isclose(fr.quat_to_euler_zyx(initial_attitude_quat(f))[2], 0.0)


def test_six_position_calibration_recovers_bias_and_scale():
    bias = np.array([-0.061, 0.005, -0.182])
    sf = np.array([-0.00096, -0.00076, -0.00058])
    up = (1 + sf) * G + bias
    down = -(1 + sf) * G + bias
    rng = np.random.default_rng(2)
    noise = 0.001 / np.sqrt(1000)  # mean of 1000 samples
    cal = six_position_calibration(up + rng.normal(0, noise, 3), down + rng.normal(0, noise, 3), G)
    assert np.allclose(cal.bias_frd_mps2, bias, atol=1e-4)
    assert np.allclose(cal.scale_factor_frd, sf, atol=2e-5)
