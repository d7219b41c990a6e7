"""Closed-loop 15-state loose EKF with ZUPT and non-holonomic constraints."""

from __future__ import annotations

import math

import numpy as np

from estimators.frames import quat_to_rotmat
from estimators.ins import loose_ekf as le
from estimators.ins import strapdown_ned as sd
from tests.vehicle_drive import errors, run_nav, shared_drive


def test_loose_on_simulated_drive_beats_the_free_ins():
    sim, att = shared_drive()
    nav = run_nav(sim, att)
    lo = nav.loose
    eh, ev = errors(sim, nav, lo.t_s, lo.lat_rad, lo.lon_rad, lo.height_m)
    assert lo.gnss_used > 50
    assert np.percentile(eh, 95) < 20.0
    ih, _ = errors(sim, nav, nav.ins_t_s, nav.ins_lat_rad, nav.ins_lon_rad, nav.ins_height_m)
    assert eh.max() < 0.2 * ih.max()
    # consistency of the horizontal σ where GNSS is available (≥ 4 satellites)
    nh = eh / np.hypot(lo.sigma_pos_m[:, 0], lo.sigma_pos_m[:, 1])
    assert np.sqrt(np.mean(nh**2)) < 3.0


def test_zupt_and_nhc_pull_velocity_to_zero():
    lat = math.radians(45.0)
    st = sd.NavState(lat, 0.0, 100.0, np.array([0.5, 0.3, 0.2]), np.array([1.0, 0, 0, 0]))
    ekf = le.LooseEkf(st)
    for _ in range(20):
        ekf.update_zupt()
    assert np.abs(ekf.state.vel_ned_mps).max() < 0.05
    st = sd.NavState(lat, 0.0, 100.0, np.array([10.0, 1.0, 0.5]), np.array([1.0, 0, 0, 0]))
    ekf = le.LooseEkf(st)
    for _ in range(20):
        ekf.update_nhc()
    st = ekf.state
    v_body = quat_to_rotmat(st.quat_wxyz_frd2ned).T @ st.vel_ned_mps
    assert abs(v_body[1]) < 0.1 and abs(v_body[2]) < 0.1 and v_body[0] > 9.0


def test_position_update_closes_the_loop():
    lat = math.radians(45.0)
    st = sd.NavState(lat, 0.0, 100.0, np.zeros(3), np.array([1.0, 0, 0, 0]))
    ekf = le.LooseEkf(st)
    r_m = 6.37e6
    ekf.update_position(lat + 10.0 / r_m, 0.0, 103.0, np.array([1.0, 1.0, 1.0]))
    north = (ekf.state.lat_rad - lat) * r_m
    assert 8.0 < north < 10.5
    assert 101.5 < ekf.state.height_m < 103.2
    assert np.all(np.diag(ekf.P)[0:3] < 1.5)
