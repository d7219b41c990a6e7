"""Tests of estimators.frames: quaternion algebra, Euler ZYX, FLU→FRD and EASR."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from estimators import frames as fr

angle = st.floats(-math.pi, math.pi, allow_nan=False)
pitch_angle = st.floats(-1.55, 1.55, allow_nan=False)
vec = st.tuples(*[st.floats(-100.0, 100.0, allow_nan=False)] * 3)
quat = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 4).filter(
    lambda q: sum(c * c for c in q) > 1e-3
)


def _unit(q):
    q = np.asarray(q, dtype=float)
    return q / np.linalg.norm(q)


@settings(max_examples=200, deadline=None)
@given(angle, pitch_angle, angle)
def test_euler_quat_round_trip(roll, pitch, heading):
    q = fr.euler_zyx_to_quat(roll, pitch, heading)
    assert np.isclose(np.linalg.norm(q), 1.0)
    r2, p2, h2 = fr.quat_to_euler_zyx(q)
    assert abs(fr.wrap_rad(r2 - roll)) < 1e-9
    assert abs(p2 - pitch) < 1e-9
    assert abs(fr.wrap_rad(h2 - heading)) < 1e-9


@settings(max_examples=200, deadline=None)
@given(quat, vec)
def test_rotmat_and_rotate_agree(q, v):
    q = _unit(q)
    rot = fr.quat_to_rotmat(q)
    assert np.allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(rot), 1.0)
    assert np.allclose(fr.quat_rotate(q, v), rot @ np.asarray(v), atol=1e-9)
    q_back = fr.rotmat_to_quat(rot)
    assert abs(abs(np.dot(q_back, q)) - 1.0) < 1e-9


@settings(max_examples=200, deadline=None)
@given(quat, quat, vec)
def test_multiply_composes_rotations(p, q, v):
    p, q = _unit(p), _unit(q)
    pq = fr.quat_multiply(p, q)
    assert np.allclose(fr.quat_rotate(pq, v), fr.quat_rotate(p, fr.quat_rotate(q, v)), atol=1e-8)
    # conjugate is the inverse
    ident = fr.quat_multiply(q, fr.quat_conjugate(q))
    assert np.allclose(ident, [1.0, 0.0, 0.0, 0.0], atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(st.tuples(*[st.floats(-1.8, 1.8, allow_nan=False)] * 3))
def test_rotvec_round_trip(r):
    r = np.asarray(r)
    q = fr.rotvec_to_quat(r)
    assert np.isclose(np.linalg.norm(q), 1.0)
    assert np.allclose(fr.quat_to_rotvec(q), r, atol=1e-9)


def test_vectorised_shapes_and_conventions():
    rng = np.random.default_rng(1)
    q = fr.quat_normalize(rng.normal(size=(7, 5, 4)))
    assert fr.quat_to_rotmat(q).shape == (7, 5, 3, 3)
    assert fr.quat_rotate(q, np.ones(3)).shape == (7, 5, 3)
    assert fr.easr_euler(q).heading_rad.shape == (7, 5)
    # heading 90°: body x (forward) points east in NED
    q_east = fr.euler_zyx_to_quat(0.0, 0.0, math.pi / 2)
    assert np.allclose(fr.quat_rotate(q_east, [1.0, 0.0, 0.0]), [0.0, 1.0, 0.0], atol=1e-12)
    # positive pitch raises the nose: body x gets a negative down component
    q_up = fr.euler_zyx_to_quat(0.0, 0.3, 0.0)
    assert fr.quat_rotate(q_up, [1.0, 0.0, 0.0])[2] < 0.0
    # Xsens/ROS at rest reads +g on the up axis (FLU) -> FRD f_z = −g
    assert np.allclose(fr.flu_to_frd([0.1, 0.2, 9.81]), [0.1, -0.2, -9.81])
    assert np.allclose(fr.frd_to_flu(fr.flu_to_frd([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0])


def test_wrap_range():
    x = np.array([-540.0, -180.0, 179.999, 180.0, 360.0, 725.0])
    w = fr.wrap_deg(x)
    assert np.all(w >= -180.0) and np.all(w < 180.0)
    assert np.allclose(w, [-180.0, -180.0, 179.999, -180.0, 0.0, 5.0])


@settings(max_examples=200, deadline=None)
@given(angle, st.floats(-1.0, 1.0), angle)
def test_easr_equals_raw_below_threshold(roll, pitch, heading):
    q = fr.euler_zyx_to_quat(roll, pitch, heading)
    e = fr.easr_euler(q)
    assert not bool(e.active)
    assert abs(fr.wrap_rad(e.heading_rad - heading)) < 1e-9
    assert abs(fr.wrap_rad(e.roll_rad - roll)) < 1e-9
    assert abs(e.pitch_rad - pitch) < 1e-9


@settings(max_examples=100, deadline=None)
@given(quat)
def test_easr_virtual_quat_reproduces_angles(q):
    q = _unit(q)
    e = fr.easr_euler(q)
    qv = fr.easr_virtual_quat(q)
    r, p, h = fr.quat_to_euler_zyx(qv)
    assert abs(fr.wrap_rad(h - e.heading_rad)) < 1e-9
    assert abs(p - e.pitch_rad) < 1e-9
    # the virtual rotation is about the body y axis: the body y axis is unchanged
    assert np.allclose(fr.quat_rotate(qv, [0, 1, 0]), fr.quat_rotate(q, [0, 1, 0]), atol=1e-9)


def test_easr_pure_pitch_is_clamped_to_threshold():
    pitch = np.radians(np.linspace(61.0, 89.9, 50))
    q = fr.euler_zyx_to_quat(np.zeros_like(pitch), pitch, np.full_like(pitch, 0.7))
    e = fr.easr_euler(q, threshold_deg=60.0)
    assert e.active.all()
    assert np.allclose(np.degrees(e.pitch_rad), 60.0)
    assert np.allclose(e.heading_rad, 0.7)


@pytest.mark.parametrize("roll_deg", [0.0, 20.0, -35.0])
@pytest.mark.parametrize("heading_deg", [10.0, 170.0, -120.0])
def test_easr_continuity_through_pitch_90(roll_deg, heading_deg):
    """Pitch the device through ±90° (nose up past vertical and back): the raw heading jumps
    by ~180°, the EASR heading stays continuous and keeps the initial heading."""
    n = 4001
    swing = np.radians(np.concatenate([np.linspace(0, 100, n), np.linspace(100, -100, n)]))
    # rotate about the body y axis by the swing angle (a physical pitch through the vertical)
    q_pitch = np.stack(
        [np.cos(swing / 2), np.zeros_like(swing), np.sin(swing / 2), np.zeros_like(swing)], -1
    )
    q_roll = fr.euler_zyx_to_quat(np.radians(roll_deg), 0.0, 0.0)
    q_head = fr.euler_zyx_to_quat(0.0, 0.0, np.radians(heading_deg))
    q = fr.quat_multiply(fr.quat_multiply(q_head, q_pitch), q_roll * np.ones((swing.size, 1)))
    raw_heading = fr.quat_to_euler_zyx(q)[2]
    easr_heading = fr.easr_euler(q).heading_rad
    step_raw = np.abs(fr.wrap_rad(np.diff(raw_heading)))
    step_easr = np.abs(fr.wrap_rad(np.diff(easr_heading)))
    assert step_raw.max() > math.radians(90.0)  # the singularity is real
    assert step_easr.max() < math.radians(1.0)  # ... and fixed
    dev = fr.device_heading_deg(q)
    assert np.all(dev >= -180.0) and np.all(dev < 180.0)
    # with no roll the EASR heading is exactly the initial heading; a roll couples into the
    # azimuth of the virtual axis (at pitch 90° the heading is that of body y minus 90°)
    err = fr.wrap_deg(dev - heading_deg)
    if roll_deg == 0.0:
        assert np.abs(err).max() < 1e-6
    else:
        assert np.abs(err).max() < 2.0 * abs(roll_deg)
        at_vertical = np.argmin(np.abs(swing - math.pi / 2))
        assert abs(err[at_vertical] + roll_deg) < 1e-6


def test_easr_scalar_kernel_matches_vectorised():
    rng = np.random.default_rng(3)
    q = fr.quat_normalize(rng.normal(size=(200, 4)))
    e = fr.easr_euler(q)
    th = math.radians(fr.EASR_THRESHOLD_DEG)
    for k in range(0, 200, 17):
        roll, pitch, heading, active, _ = fr.easr_euler_scalar(*q[k], th)
        assert active == e.active[k]
        assert np.allclose([roll, pitch, heading], [e.roll_rad[k], e.pitch_rad[k],
                                                    e.heading_rad[k]], rtol=0, atol=1e-14)
