"""The causal navigator's own rules (estimators/hybrid/live_navigator.py): late fixes moved
along their velocity, the EKF aligned at the first accepted fix, the offset re-opened at the
accepted fix after a device move, settings checked. Accuracy on whole walks, windows vs one
block: tests/test_stage_live_hybrid.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.hybrid.gps_quality import GpsEpoch
from estimators.hybrid.live_navigator import (
    I_OFFSET,
    MAX_SHIFT_S,
    LiveNavigator,
    LiveNavigatorSettings,
)
from tests.attitude_synth import make_motion

T0_NS = 1_000_000_000_000


def _fix(t_s, north=0.0, east=0.0, vel=(0.0, 0.0)):
    return GpsEpoch(T0_NS + int(round(t_s * 1e9)), np.array([north, east]), np.eye(2) * 4.0,
                    np.asarray(vel, float), 1.0)


@pytest.fixture
def nav():
    """A navigator that has run 5 s of a device at rest (the attitude filter initialised)."""
    m = make_motion(seed=3, duration_s=5.0, rest_s=5.0, kind="walk")
    n = LiveNavigator(LiveNavigatorSettings(coefficients=(-0.25, 1.88, 0.27)), 100.0, T0_NS)
    for k in range(m.t_s.size):
        n.imu(m.t_s[k], m.gyro_frd_radps[k], m.accel_frd_mps2[k], m.mag_frd_T[k])
    return n, float(m.t_s[-1])


def test_late_fix_moved_along_its_velocity(nav):
    n, t_now = nav
    late = n._shifted(_fix(t_now - 0.5, 10.0, 20.0, (1.0, -2.0)), t_now)
    np.testing.assert_allclose(late.pos_ne_m, [10.5, 19.0])
    for ep in (_fix(t_now - MAX_SHIFT_S - 0.1, 10.0, 20.0, (1.0, -2.0)),  # too old to trust
               _fix(t_now - 0.5, 10.0, 20.0, (np.nan, np.nan)),  # no velocity
               _fix(t_now + 0.1, 10.0, 20.0, (1.0, -2.0))):  # not late
        np.testing.assert_array_equal(n._shifted(ep, t_now).pos_ne_m, [10.0, 20.0])


def test_aligned_at_the_first_accepted_fix_then_offset_reopened_after_a_move(nav):
    n, t_now = nav
    assert n.ekf is None and n.gps(_fix(t_now, 3.0, 4.0)) is not None
    np.testing.assert_allclose(n.ekf.pos, [3.0, 4.0])
    assert n.fixes and n.fixes[-1].mode == 0  # GPS mode: accepted while standing
    assert n.ekf.P[I_OFFSET, I_OFFSET] == pytest.approx(math.pi ** 2)  # offset unknown
    n.ekf.P[I_OFFSET, I_OFFSET] = 0.01
    n._device_moved()  # the PNS saw the device move: re-opened only at the next accepted fix
    assert n.ekf.P[I_OFFSET, I_OFFSET] == 0.01
    rec = n.gps(_fix(t_now, 3.0, 4.0))
    assert rec.decision.accepted
    assert n.ekf.P[I_OFFSET, I_OFFSET] == pytest.approx(n.s.sigma_offset_move_rad ** 2)
    assert not n.ekf.P[I_OFFSET, :I_OFFSET].any()


def test_rejected_first_fix_does_not_align(nav):
    n, t_now = nav
    rec = n.gps(_fix(t_now, vel=(2.0, 0.0)))  # GPS moving, accelerometer standing
    assert not rec.decision.accepted and n.ekf is None and not n.fixes


def test_walking_mode_is_checked():
    with pytest.raises(ValueError, match="walking_mode"):
        LiveNavigator(LiveNavigatorSettings(walking_mode="sideways"), 100.0)
