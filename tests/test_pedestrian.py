"""Pedestrian truth and device placements: gait ranges, start manoeuvre, stairs, and the
self-consistency of the truth (integrating it gives it back)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid

from estimators.frames import (
    quat_conjugate,
    quat_multiply,
    quat_rotate,
    quat_to_euler_zyx,
    quat_to_rotvec,
)
from estimators.sim.gait import SmoothProfile, walker_profile
from estimators.sim.pedestrian import Leg, WalkSettings, simulate_walk
from estimators.sim.placement import PlacementSettings, gravity_at, simulate_placement

LAT0, H0 = np.deg2rad(43.56), 150.0


@pytest.fixture(scope="module")
def walk_a():
    return simulate_walk(WalkSettings(duration_s=600.0, stairs_floors=2),
                         np.random.default_rng(1))


def test_smooth_profile_derivatives_and_integral_are_exact():
    p = SmoothProfile(1.0)
    p.add(2.0, 3.0, 0.5)
    p.add(6.0, 1.0, -2.0)
    p.add_sine(0.3, 0.7, 0.2)
    t = np.linspace(0.0, 10.0, 100_001)
    np.testing.assert_allclose(np.gradient(p(t), t)[1:-1], p(t, 1)[1:-1], atol=2e-6)
    np.testing.assert_allclose(np.gradient(p(t, 1), t)[1:-1], p(t, 2)[1:-1], atol=1e-2)
    np.testing.assert_allclose(cumulative_trapezoid(p(t), t, initial=0.0), p.integral(t),
                               atol=1e-8)


@pytest.mark.parametrize("walker", ["A", "B"])
def test_step_frequency_speed_and_accelerations_in_range(walker):
    w = simulate_walk(WalkSettings(duration_s=600.0, walker=walker), np.random.default_rng(2))
    walking = w.speed_mps >= 0.6
    assert walking.mean() > 0.6
    assert np.all((w.step_freq_hz[walking] >= 1.4) & (w.step_freq_hz[walking] <= 2.3))
    assert w.speed_mps.max() <= 2.0 + 1e-9
    cruise = np.abs(np.gradient(w.speed_mps, w.time_s)) < 1e-3
    assert np.all(w.speed_mps[cruise & (w.speed_mps > 0.1)] >= 0.6 - 1e-9)
    # gait accelerations (hip minus smooth path), in the walking frame
    osc = w.acc_ned_mps2 - w.path_acc_ned_mps2
    c, s = np.cos(w.walking_heading_rad), np.sin(w.walking_heading_rad)
    fwd = c * osc[:, 0] + s * osc[:, 1]
    lat = -s * osc[:, 0] + c * osc[:, 1]
    steady = walking & (w.speed_mps > 1.0)
    amp = {k: np.percentile(np.abs(v[steady]), 99) for k, v in
           (("vert", osc[:, 2]), ("fwd", fwd), ("lat", lat))}
    assert 2.0 <= amp["vert"] <= 5.5, amp
    assert 1.0 <= amp["fwd"] <= 3.0, amp
    assert 0.4 <= amp["lat"] <= 1.5, amp
    # heel strikes: one per step cycle while walking
    in_walk = (w.step_times_s > 30.0) & (w.step_times_s < 590.0)
    gaps = np.diff(w.step_times_s[in_walk])
    assert np.median(1.0 / gaps) == pytest.approx(np.median(w.step_freq_hz[walking]), rel=0.1)


def test_walkers_have_different_step_length_laws():
    a, b = walker_profile("A"), walker_profile("B")
    for v in (1.3, 1.8):
        assert b.step_length_m(v) > a.step_length_m(v) + 0.04
        assert a.step_frequency_hz(v) > b.step_frequency_hz(v) + 0.1
    with pytest.raises(ValueError):
        walker_profile("C")


def test_walk_starts_at_rest_then_full_turn(walk_a):
    w = walk_a
    rest = w.time_s < 10.0
    assert np.all(w.speed_mps[rest] == 0.0)
    np.testing.assert_allclose(w.vel_ned_mps[rest], 0.0, atol=1e-12)
    kind = [seg for seg in w.segments if seg[2] == "calibration_turn"][0]
    i0, i1 = np.searchsorted(w.time_s, [kind[0], kind[1]])
    turned = w.walking_heading_rad[i1] - w.walking_heading_rad[i0]
    assert abs(turned) == pytest.approx(2.0 * np.pi, abs=1e-9)


def test_stairs_one_floor_four_metres_in_about_ten_seconds(walk_a):
    w = walk_a
    ups = [seg for seg in w.segments if seg[2] == "stairs_up"]
    assert ups
    a, b = np.searchsorted(w.time_s, ups[0][:2])
    climb = w.path_pos_ned_m[a, 2] - w.path_pos_ned_m[b, 2]
    assert climb == pytest.approx(4.0, abs=1e-6)
    climbing = -np.gradient(w.path_pos_ned_m[a:b, 2], w.time_s[a:b]) > 0.05
    assert 8.0 <= climbing.sum() / w.rate_hz <= 12.0
    assert w.floor.max() == 1 and w.floor[-1] in (0, 1)


def _integrate_rk4(q0, omega, dt2):
    """RK4 with the truth sampled at twice the integration rate (midpoints available)."""
    def f(q, o):
        return 0.5 * quat_multiply(q, np.concatenate([[0.0], o]))
    q = q0.copy()
    for k in range(0, len(omega) - 2, 2):
        k1 = f(q, omega[k])
        k2 = f(q + 0.5 * dt2 * k1, omega[k + 1])
        k3 = f(q + 0.5 * dt2 * k2, omega[k + 1])
        k4 = f(q + dt2 * k3, omega[k + 2])
        q = q + dt2 / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        q /= np.linalg.norm(q)
    return q, k + 2


@pytest.mark.parametrize("kind", ["pocket", "belt", "handheld"])
def test_truth_is_self_consistent(kind):
    rng = np.random.default_rng(3)
    w = simulate_walk(WalkSettings(duration_s=120.0, rate_hz=200.0), rng)
    dev = simulate_placement(w, PlacementSettings(kind=kind, handheld_moves=6), rng, LAT0, H0)
    q_end, k_end = _integrate_rk4(dev.quat_nb_wxyz[0], dev.angrate_frd_radps, 0.01)
    err_deg = np.rad2deg(np.linalg.norm(
        quat_to_rotvec(quat_multiply(quat_conjugate(dev.quat_nb_wxyz[k_end]), q_end))))
    assert err_deg / (dev.time_s[k_end] / 60.0) <= 0.01
    acc = quat_rotate(dev.quat_nb_wxyz, dev.specific_force_frd_mps2) + gravity_at(
        dev.pos_ned_m, LAT0, H0)
    vel = cumulative_trapezoid(acc, dev.time_s, axis=0, initial=0.0) + dev.vel_ned_mps[0]
    assert np.abs(vel - dev.vel_ned_mps).max() < 2e-3
    pos = cumulative_trapezoid(dev.vel_ned_mps, dev.time_s, axis=0, initial=0.0)
    assert np.abs(pos + dev.pos_ned_m[0] - dev.pos_ned_m).max() < 2e-3
    # at rest: specific force is −g on the vertical
    rest = dev.time_s < 9.5
    f_ned = quat_rotate(dev.quat_nb_wxyz[rest], dev.specific_force_frd_mps2[rest])
    g = gravity_at(dev.pos_ned_m[rest], LAT0, H0)[:, 2]
    np.testing.assert_allclose(f_ned[:, :2], 0.0, atol=1e-9)
    np.testing.assert_allclose(f_ned[:, 2], -g, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(dev.specific_force_frd_mps2[rest], axis=1), g,
                               atol=1e-9)


def test_pocket_x_along_thigh_gives_long_stretches_near_pitch_90(walk_a):
    dev = simulate_placement(walk_a, PlacementSettings(pocket_vertical_x_probability=1.0),
                             np.random.default_rng(4), LAT0, H0)
    _, pitch, _ = quat_to_euler_zyx(dev.quat_nb_wxyz)
    assert np.mean(np.abs(np.rad2deg(pitch)) > 70.0) > 0.4
    # thigh swing: pitch rate about the walker's lateral axis of ±20–30° at the stride rate
    swing = np.rad2deg(walk_a.kinematics.thigh_swing_rad(walk_a.time_s))
    steady = (walk_a.speed_mps > 1.0) & (walk_a.speed_mps < 1.6)
    assert 18.0 <= np.percentile(np.abs(swing[steady]), 99) <= 34.0


def test_belt_has_one_vertical_axis(walk_a):
    dev = simulate_placement(walk_a, PlacementSettings(kind="belt"), np.random.default_rng(5),
                             LAT0, H0)
    rest = walk_a.time_s < 9.0
    down_b = quat_rotate(quat_conjugate(dev.quat_nb_wxyz[rest]), np.array([0.0, 0.0, 1.0]))
    assert np.max(np.abs(down_b), axis=1).min() == pytest.approx(1.0, abs=1e-9)


def test_handheld_moves_between_poses(walk_a):
    dev = simulate_placement(walk_a, PlacementSettings(kind="handheld", handheld_moves=13),
                             np.random.default_rng(6), LAT0, H0)
    assert len(dev.moves) == 13
    names = {dev.pose_names[c] for c in np.unique(dev.pose)}
    assert names == {"hand", "pocket", "ear"}
    for start, end, a, b in dev.moves:
        assert 1.0 <= end - start <= 2.0 and a != b


def test_same_seed_identical_truth():
    s = WalkSettings(duration_s=60.0)
    a = simulate_walk(s, np.random.default_rng(8))
    b = simulate_walk(s, np.random.default_rng(8))
    np.testing.assert_array_equal(a.pos_ned_m, b.pos_ned_m)
    da = simulate_placement(a, PlacementSettings(), np.random.default_rng(9), LAT0, H0)
    db = simulate_placement(b, PlacementSettings(), np.random.default_rng(9), LAT0, H0)
    np.testing.assert_array_equal(da.quat_nb_wxyz, db.quat_nb_wxyz)
    np.testing.assert_array_equal(da.specific_force_frd_mps2, db.specific_force_frd_mps2)
    route = [Leg("walk", distance_m=30.0, speed_mps=1.2), Leg("stop", duration_s=5.0),
             Leg("walk", distance_m=20.0, speed_mps=1.6, turn_deg=90.0)]
    r = simulate_walk(WalkSettings(duration_s=80.0), np.random.default_rng(1), route=route)
    assert [seg[2] for seg in r.segments][3:6] == ["walk", "stop", "walk"]
