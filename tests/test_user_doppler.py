"""User-Doppler prediction (eq. 5.5/5.6), two-satellite estimate (eq. 5.7) with the geometry
criterion, motion spans and bins (thesis §5), on synthetic geometry."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.aiding import user_doppler as ud
from estimators.gnss.doppler import predict_doppler
from estimators.gnss.geodesy import geodetic_to_ecef
from estimators.gnss.orbit import select_ephemerides
from estimators.gnss.time import C_MPS, F_L1_HZ
from navscope.datasets import path as dataset_path
from recorders.rinex import read_ephemeris_json


def test_prediction_equals_los_projection():
    rng = np.random.default_rng(3)
    el = rng.uniform(0.05, 1.5, 50)
    az = rng.uniform(-math.pi, math.pi, 50)
    psi, theta, v = 0.7, math.radians(4.0), 1.4
    vel_ned = v * np.array([math.cos(theta) * math.cos(psi), math.cos(theta) * math.sin(psi),
                            -math.sin(theta)])
    # the user moving towards the satellite shortens the range: positive Doppler
    expected = F_L1_HZ / C_MPS * (ud.los_ned(el, az) @ vel_ned)
    got = ud.predict_user_doppler_hz(el, az, v, psi, theta)
    assert np.allclose(got, expected, atol=1e-9)
    # walking straight at a horizon satellite: the whole 1.4 m/s ≈ 7.36 Hz
    assert ud.predict_user_doppler_hz(0.0, 1.0, 1.4, 1.0) == pytest.approx(7.357, abs=1e-3)
    assert ud.predict_user_doppler_hz(0.0, 1.0 + math.pi, 1.4, 1.0) == pytest.approx(-7.357,
                                                                                     abs=1e-3)


def test_two_satellite_solve_and_prediction():
    el = np.radians([20.0, 60.0, 35.0, 10.0])
    az = np.radians([10.0, 200.0, 95.0, 300.0])
    psi = math.radians(30.0)
    v_true, lo_true = 13.0, -104.0
    alpha = ud.alpha_projection(el, az, psi)
    resid = lo_true + ud.HZ_PER_MPS * v_true * alpha  # measured − satellite Doppler
    sol = ud.two_satellite_solve(resid[:2], alpha[:2])
    assert sol.ok and sol.speed_mps == pytest.approx(v_true) and sol.lo_hz == pytest.approx(
        lo_true)
    pred = ud.two_satellite_predict(sol, alpha)
    assert np.allclose(pred, ud.HZ_PER_MPS * v_true * alpha)
    # with more satellites the best-conditioned pair is used
    sol4 = ud.two_satellite_solve(resid, alpha)
    assert sol4.alpha_difference == pytest.approx(alpha.max() - alpha.min())


def test_singular_geometry_rejected():
    # two satellites symmetric about the direction of motion: α1 = α2 (Fig. 5.11/5.12)
    psi = math.radians(45.0)
    el = np.radians([30.0, 30.0])
    az = np.array([psi - 0.8, psi + 0.8])
    alpha = ud.alpha_projection(el, az, psi)
    assert alpha[0] == pytest.approx(alpha[1])
    near = alpha + np.array([0.0, 0.01])
    resid = -100.0 + ud.HZ_PER_MPS * 12.0 * near + np.array([0.5, -0.5])  # 1 Hz of noise
    sol = ud.two_satellite_solve(resid, near, min_alpha_difference=0.2)
    assert not sol.ok and math.isnan(sol.speed_mps)
    # criterion off: solved, but the 1 Hz noise becomes a huge speed error
    off = ud.two_satellite_solve(resid, near, min_alpha_difference=0.2, criterion=False)
    assert off.ok and abs(off.speed_mps - 12.0) > 10.0
    # exactly singular is never solved
    assert not ud.two_satellite_solve(resid, alpha, criterion=False).ok


def test_spans_bins_and_lo():
    spans = ud.user_doppler_span_hz([ud.MOTION_IDLE, ud.MOTION_WALKING,
                                     ud.MOTION_VEHICLE_OR_UNKNOWN])
    assert list(spans) == [14.0, 14.0, 250.0]
    assert ud.doppler_bins_count(250.0, 0.020) == 20  # Table 5.1
    assert ud.doppler_bins_count(6.0, 0.020) == 1
    assert ud.doppler_bins_count(250.0, 0.001) == 1
    assert ud.doppler_bins_count(250.0, 0.100) == 100
    assert ud.lo_uncertainty_hz("cold", 1.0) == pytest.approx(1575.42)
    assert ud.lo_uncertainty_hz("warm", warm_uncertainty_hz=8.0) == 8.0
    with pytest.raises(ValueError):
        ud.lo_uncertainty_hz("hot")


def test_doppler_budget_windows_cover_truth():
    nav = read_ephemeris_json(dataset_path("gps_ephemeris.json"))
    week, tow = 2155, 324000.0  # 2021-04-28 18:00 GPST, inside the embedded ephemeris
    sel = select_ephemerides(nav.ephemerides, week, tow)
    ephs = [sel[p] for p in sorted(sel)]
    true_pos = geodetic_to_ecef(math.radians(43.6), math.radians(1.44), 150.0)
    assist = geodetic_to_ecef(math.radians(43.6 + 0.1), math.radians(1.44 - 0.1), 150.0)
    b = ud.doppler_budget(ephs, week, tow + 1.5, assist, user_hz=0.0, user_halfwidth_hz=14.0,
                          lo_hz=0.0, lo_halfwidth_hz=5.0)
    d_true, el, _ = predict_doppler(ephs, week, tow, true_pos)
    vis = np.degrees(el) > 5
    assert vis.sum() >= 4
    assert np.all(np.abs(d_true[vis] - b.center_hz[vis]) <= b.halfwidth_hz[vis])
    assert np.all(b.sat_halfwidth_hz[vis] < 20.0)
    w = b.windows(20)
    assert set(w) == set(int(p) for p in b.prn) and w[int(b.prn[0])].step_hz == 25.0
    assert np.all(b.bins(20, user_only=True) == 2)


def test_motion_class_tells_a_smooth_car_from_an_idle_pedestrian():
    """A car cruising on a smooth road has the |accel| variance of a standing pedestrian: the
    variance alone says idle (±14 Hz); the speed of the latest fixes (or a vehicle-mode attitude)
    makes it a vehicle (±250 Hz), while a walker at 1.4 m/s keeps its pedestrian classes."""
    fs = 100.0
    rng = np.random.default_rng(4)
    n = 3000
    car = 9.81 + 0.01 * rng.standard_normal(n)  # smooth cruise: variance 1e-4 (m/s²)²
    t = np.arange(n) / fs
    walker = 9.81 + 2.0 * np.sin(2 * np.pi * 1.8 * t) + 0.05 * rng.standard_normal(n)
    idle = ud.MOTION_IDLE
    assert (ud.classify_motion(car, fs)[300:] == idle).all()  # the old mislabel
    speed = np.full(n, 12.0)
    speed[:500] = np.nan  # before the first fix: variance classes only
    got = ud.classify_motion(car, fs, speed)
    assert (got[:500][300:] == idle).all()
    assert (got[500:] == ud.MOTION_VEHICLE_OR_UNKNOWN).all()
    assert (ud.user_doppler_span_hz(got[500:]) == ud.USER_SPAN_VEHICLE_HZ).all()
    assert (ud.classify_motion(car, fs, vehicle=True) == ud.MOTION_VEHICLE_OR_UNKNOWN).all()
    walk = ud.classify_motion(walker, fs, np.full(n, 1.4))
    assert (walk[300:] == ud.MOTION_WALKING).all()
    stopped = ud.classify_motion(car, fs, np.zeros(n))  # a pedestrian at rest stays idle
    assert (stopped[300:] == idle).all()


def test_lo_hold_gives_the_speed_the_rejected_pair_cannot():
    """Two satellites nearly symmetric about the direction of motion (|α1 − α2| = 0.05: the
    criterion rejects the pair) but both well projected (α ≈ −0.7): with the LO known from a
    previous solution the speed is one unknown; an LO error δ becomes α_j·ᾱ/mean(α²)·δ ≈ δ on
    these satellites and the speed error is δ·ᾱ/(k·mean(α²))."""
    alpha = np.array([-0.70, -0.75])
    v_true, lo_true = 12.5, -261.0
    resid = lo_true + ud.HZ_PER_MPS * v_true * alpha
    pair = ud.two_satellite_solve(resid, alpha, 0.2)
    assert not pair.ok and pair.method == "pair"
    sol = ud.two_satellite_solve_lo(resid, alpha, lo_true, 1.0, 0.2, rejected=pair)
    assert sol.ok and sol.held and sol.method == "lo_hold"
    assert sol.speed_mps == pytest.approx(v_true) and sol.pair == pair.pair
    off = ud.two_satellite_solve_lo(resid, alpha, lo_true - 5.0, 3.0, 0.2)
    gain = alpha.mean() / np.mean(alpha**2)
    assert off.speed_mps - v_true == pytest.approx(5.0 * gain / ud.HZ_PER_MPS)
    err = ud.two_satellite_predict(off, alpha) - ud.HZ_PER_MPS * v_true * alpha
    assert np.allclose(err, 5.0 * alpha * gain) and np.all(np.abs(err - 5.0) < 0.2)
    # every projection small (the car perpendicular to both lines of sight): not observable
    small = np.array([0.10, 0.04])
    r2 = lo_true + ud.HZ_PER_MPS * v_true * small
    assert not ud.two_satellite_solve_lo(r2, small, lo_true, 1.0, 0.2).ok
    assert not ud.two_satellite_solve_lo(resid, alpha, math.nan).ok  # no LO yet


def test_lo_tracker_random_walk_and_fusion():
    """LO Doppler as a random walk: 1σ² = σ0² + q·Δt; a fused measurement lowers it; the TCXO
    constant is f_L1·sqrt(2π²·h₋₂) with Brown & Hwang's h₋₂ = 2e-20 (≈ 0.99 Hz/√s)."""
    assert ud.TCXO_LO_RANDOM_WALK_HZ == pytest.approx(0.990, abs=1e-3)
    lo = ud.LoTracker(1.0)
    assert lo.predict(0.0) == (pytest.approx(math.nan, nan_ok=True), math.inf)
    lo.update(10.0, -250.0, 0.5)
    assert lo.predict(10.0) == (-250.0, pytest.approx(0.5))
    assert lo.predict(35.0)[1] == pytest.approx(math.sqrt(0.25 + 25.0))
    lo.update(35.0, -256.0, math.sqrt(25.25))  # equal variances: the mean
    f, sd = lo.predict(35.0)
    assert f == pytest.approx(-253.0) and sd == pytest.approx(math.sqrt(25.25 / 2))
    lo.update(36.0, math.nan, 1.0)  # ignored
    assert lo.predict(36.0)[0] == pytest.approx(-253.0)


def test_two_satellite_lo_sigma_matches_monte_carlo():
    alpha = np.array([0.6, -0.1])
    sol = ud.two_satellite_solve(np.zeros(2), alpha)
    rng = np.random.default_rng(2)
    e = rng.standard_normal((20000, 2))
    lo = np.array([ud.two_satellite_solve(x, alpha).lo_hz for x in e[:2000]])
    assert np.std(lo) == pytest.approx(ud.two_satellite_lo_sigma_hz(sol, alpha, 1.0), rel=0.05)


def test_imu_speed_carry_rest_restart_and_turn_gate():
    """The vehicle IMU hold (navscope.stages.aiding._ImuSpeed): the along-track acceleration
    less its offset at the latest rest carries the last Doppler speed; a rest restarts it at
    zero (only when the carried speed is small); nothing is carried through a turn or before the
    car direction is calibrated, or past the maximum age."""
    from navscope.stages.aiding import _ImuSpeed

    fs, bias = 100.0, 0.3  # m/s² offset of the along-track acceleration (bias + pitch error)
    t = np.arange(0, 120 * fs) / fs
    t_ns = (t * 1e9).astype(np.int64)
    true_acc = np.where((t >= 20) & (t < 30), 1.0, 0.0) - np.where((t >= 60) & (t < 70), 1.0, 0)
    speed_true = np.concatenate([[0.0], np.cumsum(true_acc[1:] / fs)])  # 0 → 10 → 0 m/s
    rest = speed_true < 1e-9
    heading = np.where(t < 100, 30.0, 30.0 + 5.0 * (t - 100))  # a turn from t = 100 s
    calibrated = t >= 5
    imu = _ImuSpeed(t_ns, true_acc + bias, rest, calibrated, heading)
    s = 1_000_000_000
    assert math.isnan(imu.speed(40 * s, 30.0))  # no Doppler speed yet
    imu.set(40 * s, 10.0)
    assert imu.speed(55 * s, 30.0) == pytest.approx(10.0, abs=0.05)  # the rest offset removed
    assert imu.speed(65 * s, 30.0) == pytest.approx(5.0, abs=0.05)
    assert math.isnan(imu.speed(75 * s, 30.0))  # older than 30 s
    assert imu.speed(80 * s, 60.0) == pytest.approx(0.0, abs=1e-6)  # restarted at rest
    assert imu.at_rest(80 * s) and not imu.at_rest(65 * s)
    imu.set(99 * s, 0.0)
    assert math.isnan(imu.speed(104 * s, 30.0))  # heading span 20° > 10°: a turn
    imu.set(2 * s, 0.0)
    assert math.isnan(imu.speed(3 * s, 30.0))  # car direction not calibrated yet
    # a "rest" while the carried speed is high (smooth cruising passing the rest test) is ignored
    fake = _ImuSpeed(t_ns, np.zeros(t.size), np.ones(t.size, bool), calibrated, heading)
    fake.set(40 * s, 8.0)
    assert fake.speed(45 * s, 30.0) == pytest.approx(8.0) and not fake.at_rest(45 * s)
