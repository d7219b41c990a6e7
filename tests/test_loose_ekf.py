"""Closed-loop 15-state loose EKF with ZUPT and non-holonomic constraints."""

from __future__ import annotations

import math

import numpy as np
import pytest

from estimators.earth import radii_of_curvature_m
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


def test_imu_to_car_rotation_maps_the_axis_forward():
    axis = np.array([-0.98, 0.1, -0.17])
    axis /= np.linalg.norm(axis)
    r = le.imu_to_car_rotation(axis)
    np.testing.assert_allclose(r @ axis, [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_car_axis_from_accel_synthetic():
    """Car axis 150° from IMU x: the levelled specific force along it follows d|v|/dt."""
    t = np.arange(0.0, 120.0, 0.01)
    speed = 8.0 + 4.0 * np.sin(2 * np.pi * t / 20.0)
    acc = np.gradient(speed, t)
    az = math.radians(150.0)
    rng = np.random.default_rng(1)
    f = np.column_stack([acc * math.cos(az), acc * math.sin(az), np.full(t.size, -9.8)])
    f[:, 1] += 0.5 * np.sin(2 * np.pi * t / 7.0)  # lateral (centripetal-like) term
    f += rng.normal(scale=0.1, size=f.shape)
    gt = np.arange(0.0, 120.0, 1.0)
    dist = np.interp(gt, t, np.cumsum(speed) * 0.01)
    ned = np.column_stack([dist, np.zeros(gt.size), np.zeros(gt.size)])
    ned[:, :2] += rng.normal(scale=0.5, size=(gt.size, 2))
    axis = le.car_axis_from_accel(t, f, np.array([1.0, 0, 0, 0]), gt, ned, 120.0)
    assert math.degrees(math.atan2(axis[1], axis[0])) == pytest.approx(150.0, abs=5.0)


def test_real_drive_outages():
    """drive_0708 (real car, RTK reference): loose EKF on degraded RTK positions, 30 s outages."""
    from pathlib import Path

    from tests.vehicle_drive import REAL_DRIVE, real_drive_outages

    if not Path(REAL_DRIVE).is_dir():
        pytest.skip("real data (/work/shared) not present")
    r = real_drive_outages(seed=0)
    assert len(r.outages_s) == 4
    assert r.aided_p95_m < 8.0  # with GNSS (σ 3 m white noise added): measured 4.7 m
    assert r.max_drift_m[2] < 15.0  # third outage: measured 8 m (6–9 m over noise seeds 0–4)
    assert np.all(r.max_drift_m < 40.0)  # measured 10 m max (27 m worst over seeds 0–4)
    axis_az = math.degrees(math.atan2(r.car_axis_frd[1], r.car_axis_frd[0]))
    assert abs(abs(axis_az) - 180.0) < 15.0  # the IMU is mounted backwards in that car


def test_car_axis_from_accel_removes_the_centripetal_term():
    """Braking into right turns: the lateral ω·v correlates with d|v|/dt and biases the plain
    regression; with the gyro the centripetal term is removed."""
    t = np.arange(0.0, 120.0, 0.01)
    speed = 8.0 + 4.0 * np.sin(2 * np.pi * t / 20.0)
    acc = np.gradient(speed, t)
    wz = -0.08 * acc  # turning right (NED z down: ω_z > 0) while braking
    az = math.radians(-170.0)
    fwd = np.array([math.cos(az), math.sin(az)])
    lat = np.array([-fwd[1], fwd[0]])
    f = np.zeros((t.size, 3))
    f[:, :2] = acc[:, None] * fwd + (wz * speed)[:, None] * lat
    f[:, 2] = -9.8
    gyro = np.column_stack([np.zeros(t.size), np.zeros(t.size), wz])
    gt = np.arange(0.0, 120.0, 1.0)
    ned = np.column_stack([np.interp(gt, t, np.cumsum(speed) * 0.01), np.zeros((gt.size, 2))])
    q = np.array([1.0, 0, 0, 0])
    plain = le.car_axis_from_accel(t, f, q, gt, ned, 120.0)
    fixed = le.car_axis_from_accel(t, f, q, gt, ned, 120.0, gyro_frd_radps=gyro)

    def err_deg(a):
        return abs((math.degrees(math.atan2(a[1], a[0]) - az) + 180.0) % 360.0 - 180.0)

    assert err_deg(fixed) < 2.0
    assert err_deg(plain) > 2.0 * err_deg(fixed)


def _numpy_update(ekf, nu, H, R):
    """Reference (uncompiled) Kalman update + feedback of the loose EKF: Joseph form, then
    ``q ← q(−ψ) ∘ q`` (module docstring); no gating."""
    from estimators.frames import quat_multiply, quat_normalize, rotvec_to_quat

    P = ekf.P
    S = H @ P @ H.T + R
    K = np.linalg.solve(S, H @ P).T
    dx = K @ nu
    ikh = np.eye(sd.N_STATES) - K @ H
    P_new = ikh @ P @ ikh.T + K @ R @ K.T
    st = ekf.state
    r_m, r_n = radii_of_curvature_m(st.lat_rad)
    lat = st.lat_rad - dx[0] / (r_m + st.height_m)
    lon = st.lon_rad - dx[1] / ((r_n + st.height_m) * math.cos(st.lat_rad))
    q = quat_normalize(quat_multiply(rotvec_to_quat(-dx[6:9]), st.quat_wxyz_frd2ned))
    return (np.array([lat, lon, st.height_m + dx[2], *(st.vel_ned_mps - dx[3:6]), *q]), P_new,
            ekf.accel_bias + dx[9:12], ekf.gyro_bias + dx[12:15])


def test_compiled_kernels_match_the_numpy_equations():
    """Covariance step (error_model_matrices + propagate_covariance) and the NHC/position
    updates of the compiled filter against the numpy formulas."""
    rng = np.random.default_rng(3)
    model = sd.ErrorModel()
    for _ in range(5):
        lat, h = rng.uniform(-1.3, 1.3), rng.uniform(-50.0, 2000.0)
        v, f_n = rng.normal(size=3) * 15.0, rng.normal(size=3) * 3.0
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        rot = quat_to_rotmat(q)
        F, G = sd.error_model_matrices(lat, h, v, f_n, rot, model)
        F2, G2 = np.empty((15, 15)), np.empty((15, 12))
        sd.error_model_fill(F2, G2, lat, h, v, f_n, rot, model.accel_bias_tau_s,
                            model.gyro_bias_tau_s)
        np.testing.assert_allclose(F2, F, rtol=1e-12, atol=1e-20)
        np.testing.assert_array_equal(G2, G)
        A = rng.normal(size=(15, 15))
        P = A @ A.T + np.eye(15)
        P2 = P.copy()
        sd.propagate_covariance_nb(P2, F, G, sd.noise_psd(model), 0.1)
        np.testing.assert_allclose(P2, sd.propagate_covariance(P, F, G, sd.noise_psd(model), 0.1),
                                   rtol=1e-12, atol=1e-15)

        car = le.imu_to_car_rotation(rng.normal(size=3))
        v = rot @ car.T @ np.array([10.0, 0.3, -0.2])  # car frame: forward, a little slip
        st = sd.NavState(lat, 0.3, h, v, q)
        ekf = le.LooseEkf(st, imu_to_car=car)
        c = car @ rot.T
        H = np.zeros((2, 15))
        H[:, 3:6] = c[1:3]
        H[:, 6:9] = (c @ le._skew(v))[1:3]
        want = _numpy_update(ekf, (c @ v)[1:3], H, np.eye(2) * 0.1**2)
        assert ekf.update_nhc()
        for got, ref in zip((ekf.ins._x, ekf.P, ekf.accel_bias, ekf.gyro_bias), want, strict=True):
            np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-13)

        H = np.zeros((3, 15))
        H[:, 0:3] = np.eye(3)
        want = _numpy_update(ekf, np.array([-2.0, 1.0, 0.5]), H, np.diag([4.0, 4.0, 9.0]))
        s0 = ekf.state
        r_m, r_n = (float(r) for r in radii_of_curvature_m(s0.lat_rad))
        assert ekf.update_position(s0.lat_rad + 2.0 / (r_m + s0.height_m),
                                   s0.lon_rad - 1.0 / ((r_n + s0.height_m) * math.cos(s0.lat_rad)),
                                   s0.height_m + 0.5, np.array([2.0, 2.0, 3.0]))
        for got, ref in zip((ekf.ins._x, ekf.P, ekf.accel_bias, ekf.gyro_bias), want, strict=True):
            np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-9)


def test_streaming_api_matches_the_batch_filter():
    """``LooseEkf`` sample by sample (predict, GNSS, ZUPT/NHC, flush) = ``run_loose_ekf``."""
    rng = np.random.default_rng(5)
    lat0 = math.radians(47.0)
    t = np.arange(0.0, 40.0, 0.01)
    speed = np.clip(t - 10.0, 0.0, 8.0)  # at rest 10 s, then accelerating north
    accel = np.column_stack([np.where((t > 10.0) & (t < 18.0), 1.0, 0.0),
                             np.zeros(t.size), np.full(t.size, -9.806)])
    accel += rng.normal(scale=0.02, size=accel.shape)
    gyro = rng.normal(scale=1e-3, size=(t.size, 3))
    g_t = np.arange(0.5, 40.0, 1.0)
    north = np.interp(g_t, t, np.cumsum(speed) * 0.01)
    n = g_t.size
    gnss = le.LooseGnss(g_t, lat0 + (north + rng.normal(scale=2.0, size=n)) / 6.37e6,
                        np.full(n, 0.2) + rng.normal(scale=2e-7, size=n),
                        100.0 + rng.normal(scale=3.0, size=n),
                        np.column_stack([np.interp(g_t, t, speed), np.zeros((n, 2))]),
                        np.full((n, 3), 3.0), np.full(n, 0.2), np.where(g_t % 7 < 1, 3, 8))
    gnss.vel_ned_mps[5] = np.nan
    rest = t < 10.0
    st0 = sd.NavState(lat0, 0.2, 100.0, np.zeros(3), np.array([1.0, 0, 0, 0]))
    bg = np.array([1e-4, -2e-4, 5e-5])
    batch = le.run_loose_ekf(t, gyro, accel, 0, st0, gnss, None, bg, np.zeros(3), rest)

    s = le.LooseSettings()
    ekf = le.LooseEkf(st0, s, bg, np.zeros(3))
    gi, rows, used = int(np.searchsorted(g_t, t[0], side="right")), [], 0
    for k in range(1, t.size):
        ekf.predict(t[k] - t[k - 1], gyro[k], accel[k])
        while gi < n and g_t[gi] <= t[k]:
            if gnss.num_sats[gi] >= s.min_satellites:
                ok = ekf.update_position(gnss.lat_rad[gi], gnss.lon_rad[gi], gnss.height_m[gi],
                                         gnss.sigma_pos_m[gi], t[k] - g_t[gi])
                if np.all(np.isfinite(gnss.vel_ned_mps[gi])):
                    ok |= ekf.update_velocity(gnss.vel_ned_mps[gi], gnss.sigma_vel_mps[gi])
                used += int(ok)
            gi += 1
        if k % 10 == 0:
            if rest[k] and np.linalg.norm(ekf.state.vel_ned_mps) < s.zupt_max_speed_mps:
                ekf.update_zupt()
            else:
                ekf.update_nhc()
            ekf.flush()
            rows.append((ekf.state.lat_rad, ekf.state.height_m, *ekf.state.vel_ned_mps,
                         *np.sqrt(np.diag(ekf.P)[:3]), *ekf.gyro_bias))
    rows = np.array(rows)
    assert used == batch.gnss_used and 20 < used < n
    assert ekf.nis_count > 20 and ekf.nis_sum / ekf.nis_count == pytest.approx(batch.mean_nis)
    np.testing.assert_array_equal(rows[:, 0], batch.lat_rad)
    np.testing.assert_array_equal(rows[:, 1], batch.height_m)
    np.testing.assert_array_equal(rows[:, 2:5], batch.vel_ned_mps)
    np.testing.assert_array_equal(rows[:, 5:8], batch.sigma_pos_m)
    np.testing.assert_array_equal(rows[:, 8:11], batch.gyro_bias_frd_radps)
    assert np.abs(batch.vel_ned_mps[-1, 0] - 8.0) < 1.0  # and it tracks the car
