"""Land-vehicle truth: urban dynamics ranges, misalignment, slopes, and self-consistency."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from estimators.frames import quat_conjugate, quat_multiply, quat_rotate, quat_to_rotvec
from estimators.sim.placement import gravity_at
from estimators.sim.vehicle import DriveSettings, simulate_drive

LAT0, H0 = np.deg2rad(43.56), 150.0


@pytest.fixture(scope="module")
def drive():
    return simulate_drive(DriveSettings(), np.random.default_rng(1), LAT0, H0)


def test_urban_dynamics_ranges(drive):
    d = drive
    kmh = d.speed_mps * 3.6
    assert kmh.max() <= 60.0 + 1e-9
    assert np.mean(kmh > 40.0) > 0.2
    accel = np.gradient(d.speed_mps, d.time_s)
    assert np.abs(accel).max() <= 3.0 + 1e-3
    assert np.abs(accel).max() >= 2.0
    assert sum(1 for s in d.segments if s[2] == "stop") >= 3
    turns = np.abs(np.diff(d.heading_rad[:: 100]))
    assert np.count_nonzero(turns > np.deg2rad(5.0)) >= 3
    dist = np.sum(np.linalg.norm(np.diff(d.pos_ned_m[:, :2], axis=0), axis=1))
    assert 3000.0 <= dist <= 7000.0
    assert np.all(d.is_stopped[d.time_s < 10.0])


def test_hilly_variant_has_slopes():
    flat = simulate_drive(DriveSettings(duration_s=300.0), np.random.default_rng(2), LAT0, H0)
    hilly = simulate_drive(DriveSettings(duration_s=300.0, terrain="hilly"),
                           np.random.default_rng(2), LAT0, H0)
    assert np.abs(flat.road_grade).max() < 0.03
    assert np.abs(hilly.road_grade).max() > 0.04
    assert np.ptp(hilly.pos_ned_m[:, 2]) > 3.0 * np.ptp(flat.pos_ned_m[:, 2])


def test_imu_misaligned_by_a_few_degrees(drive):
    d = drive
    mis = np.rad2deg(np.linalg.norm(quat_to_rotvec(d.misalignment_quat_wxyz)))
    assert 0.1 < mis < 10.0
    from estimators.frames import euler_zyx_to_quat

    q_car = euler_zyx_to_quat(d.roll_rad, d.pitch_rad, d.heading_rad)
    rel = quat_multiply(quat_conjugate(q_car), d.device.quat_nb_wxyz)
    angle = np.rad2deg(np.linalg.norm(quat_to_rotvec(rel), axis=1))
    assert np.median(angle) == pytest.approx(mis, abs=0.1)  # vibration is a few 0.01°


def test_truth_is_self_consistent():
    d = simulate_drive(DriveSettings(duration_s=240.0, rate_hz=200.0, terrain="hilly"),
                       np.random.default_rng(3), LAT0, H0)
    dev = d.device
    acc = quat_rotate(dev.quat_nb_wxyz, dev.specific_force_frd_mps2) + gravity_at(
        dev.pos_ned_m, LAT0, H0)
    vel = cumulative_trapezoid(acc, dev.time_s, axis=0, initial=0.0) + dev.vel_ned_mps[0]
    assert np.abs(vel - dev.vel_ned_mps).max() < 0.01
    # attitude from the angular rate (trapezoidal rate + exact exponential, 200 Hz)
    q = dev.quat_nb_wxyz[0].copy()
    w = dev.angrate_frd_radps
    dt = 1.0 / 200.0
    from estimators.frames import rotvec_to_quat

    for k in range(len(w) - 1):
        q = quat_multiply(q, rotvec_to_quat(0.5 * (w[k] + w[k + 1]) * dt))
    err = np.rad2deg(np.linalg.norm(quat_to_rotvec(quat_multiply(
        quat_conjugate(dev.quat_nb_wxyz[-1]), q))))
    assert err / 4.0 <= 0.01  # degrees per minute


def test_same_seed_identical():
    a = simulate_drive(DriveSettings(duration_s=60.0), np.random.default_rng(4), LAT0, H0)
    b = simulate_drive(DriveSettings(duration_s=60.0), np.random.default_rng(4), LAT0, H0)
    np.testing.assert_array_equal(a.device.specific_force_frd_mps2,
                                  b.device.specific_force_frd_mps2)
