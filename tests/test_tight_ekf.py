"""The thesis's 9-state tight EKF on the along-track INS (THESIS_NOTES §5.2), on a seeded 150 s
simulated urban drive (tests/vehicle_drive.py: unsynchronised IMU clock, urban visibility)."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.gnss.raw_sim import ClockAllan, clock_process_noise_s2
from estimators.ins import tight_ekf as te
from estimators.ins.along_track import integrate_along_track
from tests.vehicle_drive import errors, run_nav, shared_drive


@pytest.fixture(scope="module")
def drive():
    return shared_drive()


def _tight_errors(sim, nav, tr=None):
    tr = tr or nav.tight
    return errors(sim, nav, tr.t_s, tr.lat_rad, tr.lon_rad, tr.height_m)


def test_all_satellites_accuracy_and_consistency(drive):
    sim, att = drive
    nav = run_nav(sim, att)
    eh, ev = _tight_errors(sim, nav)
    tr = nav.tight
    assert eh.max() < 12.0
    assert np.percentile(np.abs(ev), 95) < 6.0
    # consistency: normalised horizontal error (2 dof) and speed error
    nh = eh / np.hypot(tr.sigma[:, 0], tr.sigma[:, 1])
    assert np.sqrt(np.mean(nh**2)) < 2.5
    sv = tr.speed_mps - np.interp(tr.t_s, sim.truth.time_s, sim.truth.speed_mps)
    assert np.sqrt(np.mean((sv / tr.sigma[:, te.V_AT]) ** 2)) < 2.0
    assert np.sqrt(np.mean(sv**2)) < 0.4
    # the standalone INS drifts far more (accelerometer bias)
    ih, _ = errors(sim, nav, nav.ins_t_s, nav.ins_lat_rad, nav.ins_lon_rad, nav.ins_height_m)
    assert ih.max() > 10 * eh.max()


def test_two_latest_satellites(drive):
    sim, att = drive
    nav = run_nav(sim, att, satellites="two_latest")
    assert max(len(p) for p in nav.selected) == 2
    assert nav.tight.n_selected.max() <= 2
    eh, _ = _tight_errors(sim, nav)
    assert eh.max() < 35.0
    dop = run_nav(sim, att, satellites="two_latest", measurements="doppler")
    assert dop.tight.n_pr.sum() == 0
    eh_d, _ = _tight_errors(sim, dop)
    assert eh_d.max() < 0.06 * sim.distance_m
    assert (~dop.tight.geometry_ok).any() and dop.tight.geometry_ok.any()


def test_baro_aiding_improves_vertical(drive):
    sim, att = drive
    nav = run_nav(sim, att, satellites="two_latest")
    _, ev = _tight_errors(sim, nav)
    _, ev0 = _tight_errors(sim, nav, nav.tight_nobaro)
    assert np.percentile(np.abs(ev), 95) < 0.7 * np.percentile(np.abs(ev0), 95)
    assert np.percentile(np.abs(ev), 95) < 6.0


def _baro_only_ekf(known_state: int) -> te.TightEkf:
    """A filter at rest at the origin with one of p_D / δ known to 5 cm, after 50 barometer
    readings 3 m above the origin."""
    origin = (0.76, 0.02, 150.0)
    ekf = te.TightEkf(te.TightSettings(baro_sigma_m=0.5), origin,
                      te.TightInit(*origin, speed_mps=0.0))
    ekf.P[known_state, known_state] = 0.05 ** 2
    for _ in range(50):
        assert ekf.update_baro(origin[2] + 3.0)
    return ekf


@pytest.mark.parametrize("known, moved, expected_m", [(te.P_D, te.BARO_OFFSET, 3.0),
                                                      (te.BARO_OFFSET, te.P_D, -3.0)])
def test_baro_offset_state_takes_what_the_pseudorange_heights_disown(known, moved, expected_m):
    """h0 − h_baro = p_D − δ + n: with the height known (pseudoranges, here a tight p_D) a
    barometer reading 3 m high becomes δ ≈ +3 m and leaves p_D; with δ known the same reading
    moves p_D 3 m up (p_D ≈ −3 m)."""
    ekf = _baro_only_ekf(known)
    assert ekf.x[moved] == pytest.approx(expected_m, abs=0.1)
    assert abs(ekf.x[known]) < 0.1


def test_baro_offset_is_a_random_walk_between_updates():
    ekf = _baro_only_ekf(te.P_D)
    p0 = ekf.P[te.BARO_OFFSET, te.BARO_OFFSET]
    for _ in range(100):
        ekf.predict_covariance(1.0, np.array([1.0, 0.0, 0.0]))
    assert ekf.P[te.BARO_OFFSET, te.BARO_OFFSET] - p0 == pytest.approx(
        100.0 * ekf.settings.baro_offset_random_walk_m_rths ** 2, rel=1e-9)


def test_zupt_holds_the_speed_at_stops(drive):
    sim, att = drive
    nav = run_nav(sim, att)
    tr = nav.tight
    stopped = np.interp(tr.t_s, sim.truth.time_s, sim.truth.is_stopped.astype(float)) > 0.99
    assert stopped.sum() > 50
    # (the rest detector needs a window: the first/last ~0.3 s of a stop are not flagged)
    assert np.median(np.abs(tr.speed_mps[stopped])) < 0.01
    assert np.percentile(np.abs(tr.speed_mps[stopped]), 95) < 0.3
    # unit: a drifting INS speed at rest is pulled to zero and becomes a speed bias
    ekf = te.TightEkf(te.TightSettings(), (0.76, 0.02, 150.0),
                      te.TightInit(0.76, 0.02, 150.0, speed_mps=0.0))
    ekf.v_ins = 0.8
    for _ in range(30):
        ekf.predict_covariance(0.1, np.array([1.0, 0.0, 0.0]))
        ekf.update_zupt()
        ekf.update_ins_speed()
    assert abs(ekf.x[te.V_AT]) < 0.05
    assert abs(ekf.v_ins) < 0.1 and ekf.speed_correction_mps > 0.7


def test_geometry_criterion_and_selection_units():
    assert te.geometry_ok([0.3, 0.35], 0.2) is False
    assert te.geometry_ok([0.3, -0.2], 0.2) is True
    assert te.geometry_ok([0.5], 0.2) is False
    sel = te.select_satellites([[3, 5], [3, 5, 9], [5, 9, 12], [9, 12]], "two_latest")
    assert [list(s) for s in sel] == [[3, 5], [5, 9], [9, 12], [9, 12]]
    sel = te.select_satellites([[3, 5, 9]], 2, [[40.0, 30.0, 45.0]])
    assert list(sel[0]) == [3, 9]


def test_clock_model_is_the_shared_continuous_one():
    ekf = te.TightEkf(te.TightSettings(oscillator="ocxo"), (0.76, 0.02, 150.0),
                      te.TightInit(0.76, 0.02, 150.0))
    p0 = ekf.P[7:9, 7:9].copy()
    ekf.predict_covariance(0.5, np.array([1.0, 0.0, 0.0]))
    q = clock_process_noise_s2(0.5, ClockAllan(8e-20, 2e-21, 4e-23)) * 299792458.0**2
    phi = np.array([[1.0, 0.5], [0.0, 1.0]])
    np.testing.assert_allclose(ekf.P[7:9, 7:9], phi @ p0 @ phi.T + q, rtol=1e-9)


def test_along_track_integration_exact_for_constant_acceleration():
    t = np.arange(0, 10.0, 0.01)
    v, p = integrate_along_track(t, np.full(t.size, 1.0), np.zeros(t.size),
                                 np.full(t.size, np.pi / 2))
    assert v[-1] == pytest.approx(t[-1])
    assert p[-1, 1] == pytest.approx(0.5 * t[-1] ** 2, rel=1e-9)
    assert abs(p[-1, 0]) < 1e-9


def _yaw_quat(psi):
    return np.column_stack([np.cos(psi / 2), np.zeros_like(psi), np.zeros_like(psi),
                            np.sin(psi / 2)])


def test_mounting_azimuth_is_independent_of_the_heading_error():
    """Synthetic level drive, car axis at 3° in the IMU: the acceleration fit recovers it with a
    30° heading error in the attitude, the velocity-direction estimator absorbs that error."""
    from estimators.ins.along_track import MisalignmentEstimator, mounting_azimuth

    beta = np.radians(3.0)
    t = np.arange(0.0, 300.0, 0.01)
    v = 9.0 + 3.0 * np.sin(2 * np.pi * t / 37.0)  # m/s
    vdot = 3.0 * 2 * np.pi / 37.0 * np.cos(2 * np.pi * t / 37.0)
    w = 0.25 * np.sin(2 * np.pi * t / 23.0)  # yaw rate (rad/s), turns left and right
    psi_car = np.cumsum(w) * 0.01
    psi_imu = psi_car - beta
    # specific force in the IMU (level: horizontal acceleration, minus gravity on z)
    a_n = np.column_stack([vdot * np.cos(psi_car) - v * w * np.sin(psi_car),
                           vdot * np.sin(psi_car) + v * w * np.cos(psi_car)])
    c, s_ = np.cos(psi_imu), np.sin(psi_imu)
    f_b = np.column_stack([c * a_n[:, 0] + s_ * a_n[:, 1], -s_ * a_n[:, 0] + c * a_n[:, 1],
                           np.full(t.size, -9.81)])
    gyro = np.column_stack([np.zeros(t.size), np.zeros(t.size), w])
    q_est = _yaw_quat(psi_imu + np.radians(30.0))  # attitude filter heading 30° off
    g_t = np.arange(1.0, 300.0, 1.0)
    g_v = np.interp(g_t, t, v)
    est = mounting_azimuth(t, q_est, gyro, f_b, g_t, g_v)
    assert est.ready[-1]
    assert abs(np.degrees(est.azimuth_rad[-1]) - 3.0) < 0.3
    old = MisalignmentEstimator(max_yaw_rate_radps=np.radians(90.0))
    for k in range(0, t.size, 100):
        vel = v[k] * np.array([np.cos(psi_car[k]), np.sin(psi_car[k]), 0.0])
        old.update(q_est[k], vel, 0.0)
    assert abs(np.degrees(old.azimuth_rad) - (3.0 - 30.0)) < 0.5


def test_gyro_tilt_ignores_a_transient_levelling_error_and_follows_a_slow_one():
    """A turning, level car whose accelerometer-levelled attitude pitches by 5° for 5 s (a
    braking's a/g): with τ = 10 s the gyro tilt keeps ≤ 2° of it (1 − e^(−½) of 5°), returns
    to the truth after and keeps the reference's heading; a lasting 2° step of the reference is
    followed with the time constant τ (the complementary filter's low-pass side)."""
    from estimators.frames import quat_multiply
    from estimators.ins.along_track import gyro_tilt

    t = np.arange(0.0, 120.0, 0.01)
    w = 0.2 * np.sin(2 * np.pi * t / 30.0)  # yaw rate (rad/s)
    psi = np.cumsum(w) * 0.01
    q_true = _yaw_quat(psi)
    gyro = np.column_stack([np.zeros(t.size), np.zeros(t.size), w])

    def pitched(base, deg):
        h = np.radians(deg) / 2
        return quat_multiply(base, np.column_stack([np.cos(h), 0 * h, np.sin(h), 0 * h]))

    def pitch_deg(q):
        return np.degrees(np.arcsin(np.clip(2 * (q[:, 0] * q[:, 2] - q[:, 3] * q[:, 1]), -1, 1)))

    brake = (t >= 30.0) & (t < 35.0)
    q_ref = pitched(q_true, np.where(brake, 5.0, 0.0))
    out = gyro_tilt(t, q_ref, gyro, np.zeros(3), 10.0)
    # (1 − e^(−½))·5° = 1.97° for a straight car; turning moves part of it into roll: 1.86°
    assert 1.6 < np.abs(pitch_deg(out)).max() < 5.0 * (1 - np.exp(-0.5)) + 0.05
    assert np.abs(pitch_deg(out)[t > 90.0]).max() < 0.05
    heading = 2 * np.arctan2(out[:, 3], out[:, 0])
    assert np.abs(np.angle(np.exp(1j * (heading - psi)))).max() < np.radians(0.01)
    # a straight car whose reference steps by 2° at 60 s (a road grade the gyros did not see)
    out = gyro_tilt(t, pitched(_yaw_quat(np.zeros(t.size)), np.where(t >= 60.0, 2.0, 0.0)),
                    np.zeros((t.size, 3)), np.zeros(3), 10.0)
    p = pitch_deg(out)
    assert p[np.searchsorted(t, 70.0)] == pytest.approx(2.0 * (1 - np.exp(-1.0)), abs=0.02)
    assert abs(p[np.searchsorted(t, 110.0)] - 2.0) < 0.05


def _speed_profile(t):
    """A car speeding up and slowing down between ≈ 3 and 15 m/s (m/s) and its rate (m/s²)."""
    v = 9.0 + 4.0 * np.sin(2 * np.pi * t / 23.0) + 2.0 * np.sin(2 * np.pi * t / 9.0 + 1.0)
    a = (4.0 * 2 * np.pi / 23.0 * np.cos(2 * np.pi * t / 23.0)
         + 2.0 * 2 * np.pi / 9.0 * np.cos(2 * np.pi * t / 9.0 + 1.0))
    return v, a


@pytest.mark.parametrize("average_s, expected_s", [(1.0, 0.5), (0.0, 0.0), (0.4, 0.2)])
def test_gnss_velocity_delay_is_found_from_the_accelerations(average_s, expected_s):
    """A receiver whose speed is the mean over its last ``average_s`` (the simulator's receiver
    averages over its 1 s epoch) reports the speed of half that before its time tag; the delay
    is recovered from the along-track accelerations alone, through a slow acceleration error
    (pitch, bias) and noise."""
    from estimators.ins.along_track import estimate_gnss_velocity_delay

    rng = np.random.default_rng(3)
    t = np.arange(0.0, 300.0, 0.01)
    v, a = _speed_profile(t)
    a_meas = a + 0.1 * np.sin(2 * np.pi * t / 200.0) + 0.05 * rng.standard_normal(t.size)
    gt = np.arange(2.0, 299.0, 1.0)
    if average_s > 0:
        n = int(round(average_s / 0.01))
        vm = np.convolve(v, np.ones(n) / n, mode="full")[:t.size]  # trailing mean
    else:
        vm = v
    gs = np.interp(gt, t, vm) + 0.02 * rng.standard_normal(gt.size)
    est = estimate_gnss_velocity_delay(t, a_meas, gt, gs)
    assert est == pytest.approx(expected_s, abs=0.04)
    assert np.isnan(estimate_gnss_velocity_delay(t, a_meas, gt[:20], gs[:20]))


def _roll_pitch_deg(q):
    """Roll and pitch (deg) of body FRD → NED quaternions (N, 4), from the body down vector."""
    from estimators.frames import quat_to_rotmat

    d = quat_to_rotmat(q)[:, 2, :]  # NED down in body axes
    return (np.degrees(np.arctan2(d[:, 1], d[:, 2])),
            np.degrees(np.arcsin(np.clip(-d[:, 0], -1.0, 1.0))))


def test_gyro_tilt_takes_the_roll_about_the_car_axis_from_the_accelerometers():
    """A level car on a straight road whose attitude filter is 2° off in roll and 1° in pitch
    (turns rotate a filter's roll error into pitch): the roll is pulled to the accelerometers'
    down direction (τ 3 s) through speed changes (which tilt that direction about the lateral
    axis only), the pitch still to the reference (τ 10 s); turning samples give no down."""
    from estimators.frames import quat_multiply
    from estimators.ins.along_track import gyro_tilt, straight_down_frd

    t = np.arange(0.0, 60.0, 0.01)
    g = 9.80665
    _, a = _speed_profile(t)
    accel = np.column_stack([a, np.zeros(t.size), np.full(t.size, -g)])  # level, FRD
    gyro = np.zeros((t.size, 3))
    r, p = np.radians(2.0) / 2, np.radians(1.0) / 2
    q_err = quat_multiply(np.array([[np.cos(r), np.sin(r), 0.0, 0.0]]),
                          np.array([[np.cos(p), 0.0, np.sin(p), 0.0]]))
    q_ref = np.repeat(q_err, t.size, axis=0)
    down = straight_down_frd(t, gyro, accel, g)
    assert np.isfinite(down).all(axis=1).mean() > 0.99
    out = gyro_tilt(t, q_ref, gyro, np.zeros(3), 10.0, 0, down, np.array([1.0, 0.0, 0.0]), 3.0)
    roll, pitch = _roll_pitch_deg(out)
    late = t > 30.0
    assert np.abs(roll[late]).max() < 0.05  # the accelerometers' level roll, not the 2°
    assert np.abs(pitch[late] - 1.0).max() < 0.05  # the reference's pitch kept
    roll_without, _ = _roll_pitch_deg(gyro_tilt(t, q_ref, gyro, np.zeros(3), 10.0))
    assert roll_without[-1] == pytest.approx(2.0, abs=0.05)
    turning = gyro.copy()
    turning[:, 2] = np.radians(5.0)
    assert np.isnan(straight_down_frd(t, turning, accel, g)).all()


def test_heading_state_initialisation_and_zero_rate_update():
    ekf = te.TightEkf(te.TightSettings(), (0.76, 0.02, 150.0),
                      te.TightInit(0.76, 0.02, 150.0, speed_mps=0.0))
    assert not ekf.heading_ready
    ekf.init_heading(np.radians(170.0), np.radians(-160.0))  # wraps: ψ_in − course = −30°
    assert ekf.heading_ready
    assert np.degrees(ekf.x[te.HEAD]) == pytest.approx(-30.0)
    assert np.sqrt(ekf.P[te.HEAD, te.HEAD]) == pytest.approx(np.radians(3.0))
    rate = np.radians(0.04)  # the input heading drifts at rest: gyro bias
    for _ in range(600):
        ekf.predict_covariance(0.1, np.array([1.0, 0.0, 0.0]))
        ekf.update_zaru(rate, 0.1)
    assert ekf.x[te.HEAD_RATE] == pytest.approx(rate, rel=0.1)
    # no GNSS course yet: the attitude filter's heading initialises the state with its own σ
    ekf.init_heading(np.radians(10.0), np.radians(4.0), sigma_deg=5.0)
    assert np.degrees(ekf.x[te.HEAD]) == pytest.approx(6.0)
    assert np.sqrt(ekf.P[te.HEAD, te.HEAD]) == pytest.approx(np.radians(5.0))


def test_heading_aid_is_a_gated_scalar_measurement_of_the_heading_error():
    """ψ_in − ψ_aid = h + n: the Kalman weights of a scalar update, the ±π wrap, nothing before
    the heading state is initialised, the 5σ gate."""
    s = te.TightSettings(heading_aid_sigma_deg=4.0)
    ekf = te.TightEkf(s, (0.76, 0.02, 150.0), te.TightInit(0.76, 0.02, 150.0, speed_mps=10.0))
    assert not ekf.update_heading_aid(np.radians(10.0), np.radians(0.0))
    ekf.init_heading(np.radians(179.0), np.radians(175.0))  # h = 4°, σ 3°
    p0, ra = np.radians(3.0) ** 2, np.radians(4.0) ** 2
    # the aid says h = ψ_in − ψ_aid = 179° − (−178°) = −3° (wrapped), innovation −7°
    assert ekf.update_heading_aid(np.radians(179.0), np.radians(-178.0))
    k = p0 / (p0 + ra)
    assert np.degrees(ekf.x[te.HEAD]) == pytest.approx(4.0 - 7.0 * k, abs=1e-9)
    assert ekf.P[te.HEAD, te.HEAD] == pytest.approx((1 - k) * p0, rel=1e-9)
    h = ekf.x[te.HEAD]
    assert not ekf.update_heading_aid(np.radians(179.0), np.radians(129.0))  # 50° off: gated
    assert ekf.x[te.HEAD] == h


@pytest.mark.parametrize("use_pr", [False, True])
def test_a_doppler_pair_updates_the_heading_only_without_pseudoranges(use_pr):
    """Two Dopplers leave (v, h, cd) to the pseudorange positions when there are pseudoranges
    (h a consider parameter), and update h without them."""
    origin = (0.76, 0.02, 150.0)
    ekf = te.TightEkf(te.TightSettings(), origin, te.TightInit(*origin, speed_mps=12.0))
    ekf.init_heading(0.3, 0.25)
    from estimators.earth import ned_to_geodetic
    from estimators.gnss.geodesy import geodetic_to_ecef, rot_ecef_to_ned

    lat, lon, h = ned_to_geodetic(ekf.x[0:3], *origin)
    user, rot = geodetic_to_ecef(lat, lon, h), rot_ecef_to_ned(lat, lon)
    el, az = np.radians([50.0, 30.0]), np.radians([40.0, 250.0])
    d_ned = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    sp = user + 2.2e7 * (d_ned @ rot)
    n = 2
    z, hh, R = np.empty(2 * n), np.empty(2 * n), np.empty(2 * n)
    H = np.empty((2 * n, te.N_STATES))
    kinds, info = np.empty(2 * n, np.int64), np.empty(3)
    pitch_rad, heading_rad = 0.0, 0.2

    def rows(dv=0.0):
        return te._gnss_rows_nb(ekf.x, ekf.P, ekf._origin_arr, np.linalg.norm(sp - user, axis=1),
                                sp, np.zeros((2, 3)), np.array([100.0, -300.0]),
                                np.array([45.0, 45.0]), np.zeros(2), np.zeros(2), 2e5, pitch_rad,
                                heading_rad, use_pr, False, ekf._iono_alpha, ekf._iono_beta,
                                ekf.u_in, 0.0, True, ekf.heading_sigma_rad, ekf._gnss_prm, z, hh,
                                H, R, kinds, info, dv)

    nr = rows()
    dop_rows = kinds[:nr] == 1
    assert dop_rows.sum() == 2 and bool(info[1])
    assert np.all(H[:nr][dop_rows, te.HEAD] == 0.0) == use_pr
    # the Doppler model noise v·cos E·|sin(Az − ψ)|·σ_h: σ_h the residual alone where h is
    # estimated; where it is a consider parameter, hypot(residual, max(√P_hh, floor)) — the
    # state's σ (here 3°) or the floor, whichever is larger
    s = ekf.settings
    for floor_deg in (s.heading_consider_min_sigma_deg, 6.0):
        ekf._gnss_prm[8] = np.radians(floor_deg)
        assert rows() == nr
        sig_h = (np.hypot(ekf.heading_sigma_rad, max(np.sqrt(ekf.P[te.HEAD, te.HEAD]),
                                                     np.radians(floor_deg)))
                 if use_pr else ekf.heading_sigma_rad)
        model = ekf.x[te.V_AT] * np.cos(el) * np.abs(np.sin(az - heading_rad)) * sig_h
        r_dop = (te.LAMBDA_L1_M * s.doppler_sigma_hz) ** 2 + model ** 2
        # (rtol: the filter's elevation/azimuth are of the Sagnac-rotated line of sight)
        np.testing.assert_allclose(R[:nr][kinds[:nr] == 1], r_dop, rtol=1e-4)
    # a Doppler delay: the rows see the speed v − Δv (Δv the INS speed gained since), same H
    h0, H0, pr0 = hh[:nr].copy(), H[:nr].copy(), z[:nr][~dop_rows].copy()
    assert rows(1.5) == nr
    alpha = H0[dop_rows, te.V_AT]
    np.testing.assert_allclose(hh[:nr][dop_rows], h0[dop_rows] - 1.5 * alpha, atol=1e-9)
    np.testing.assert_array_equal(H[:nr][dop_rows, te.V_AT], alpha)
    np.testing.assert_array_equal(z[:nr][~dop_rows], pr0)


def test_compiled_gnss_rows_match_the_numpy_models():
    """The scalar (numba) GNSS measurement rows of update_gnss against the vectorised numpy
    models: curvilinear position, Sagnac-rotated range, Klobuchar + Saastamoinen/Niell, C/N0
    noise, Doppler projection and the geometry decision."""
    from estimators.earth import ned_to_geodetic
    from estimators.gnss.atmosphere import klobuchar_delay_m, tropo_delay_m
    from estimators.gnss.geodesy import geodetic_to_ecef, rot_ecef_to_ned
    from estimators.gnss.pvt import pseudorange_sigma_m
    from estimators.gnss.time import C_MPS, OMEGA_E_RADPS

    rng = np.random.default_rng(3)
    origin = (0.76, 0.02, 150.0)
    alpha_k, beta_k = (1.1e-8, 1.5e-8, -6e-8, -6e-8), (9e4, 9.8e4, -6.5e4, -5.2e5)
    s = te.TightSettings(iono_alpha=alpha_k, iono_beta=beta_k)
    ekf = te.TightEkf(s, origin, te.TightInit(*origin, speed_mps=12.0, clock_bias_m=3e4))
    ekf.x[0:3] = [1200.0, -800.0, -25.0]
    ekf.u_in = np.array([0.6, 0.8, 0.0])
    ekf.accel_now = 0.7
    lat, lon, h = ned_to_geodetic(ekf.x[0:3], *origin)
    got = te._ned_to_geodetic1(*ekf.x[0:3], *origin)
    np.testing.assert_allclose(got, (lat, lon, h), rtol=0, atol=1e-12)
    user = geodetic_to_ecef(lat, lon, h)
    rot = rot_ecef_to_ned(lat, lon)
    # six satellites at 20 200 km altitude over the user, one below the mask
    el = np.radians([70.0, 40.0, 25.0, 12.0, 8.0, 2.0])
    az = np.radians([10.0, 100.0, 200.0, 300.0, 45.0, 150.0])
    d_ned = np.column_stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), -np.sin(el)])
    sp = user + 2.2e7 * (d_ned @ rot)
    sv = rng.normal(0.0, 2000.0, (6, 3))
    pr = np.linalg.norm(sp - user, axis=1) + 3e4 + rng.normal(0, 5, 6)
    dop = rng.normal(0, 2000.0, 6)
    dop[1] = np.nan
    cn0 = np.array([45.0, 38.0, np.nan, 30.0, 41.0, 44.0])
    clk, drf = rng.normal(0, 1e-4, 6), rng.normal(0, 1e-11, 6)
    pitch, heading = 0.02, 0.9
    n = 6
    z, hh, R = np.empty(2 * n), np.empty(2 * n), np.empty(2 * n)
    H = np.empty((2 * n, te.N_STATES))
    kinds = np.empty(2 * n, np.int64)
    info = np.empty(3)
    nr = te._gnss_rows_nb(ekf.x, ekf.P, ekf._origin_arr, pr, sp, sv, dop, cn0, clk, drf,
                          2e5, pitch, heading, True, True, ekf._iono_alpha, ekf._iono_beta,
                          ekf.u_in, ekf.accel_now, False, ekf.heading_sigma_rad, ekf._gnss_prm,
                          z, hh, H, R, kinds, info, 0.0)
    # numpy reference
    cb, v = ekf.x[te.CLK_BIAS], ekf.x[te.V_AT]
    ang = OMEGA_E_RADPS * (pr - cb) / C_MPS
    ca, sa = np.cos(ang), np.sin(ang)
    pos = np.column_stack([ca * sp[:, 0] + sa * sp[:, 1], -sa * sp[:, 0] + ca * sp[:, 1],
                           sp[:, 2]])
    vel = np.column_stack([ca * sv[:, 0] + sa * sv[:, 1], -sa * sv[:, 0] + ca * sv[:, 1],
                           sv[:, 2]])
    rg = np.linalg.norm(pos - user, axis=1)
    e = (pos - user) / rg[:, None]
    en = e @ rot.T
    el_c = np.arcsin(-en[:, 2])
    az_c = np.arctan2(en[:, 1], en[:, 0])
    vis = el_c >= np.radians(s.elevation_mask_deg)
    assert info[0] == vis.sum() == 5
    zp = (pr + C_MPS * clk - klobuchar_delay_m(lat, lon, el_c, az_c % (2 * np.pi), 2e5, alpha_k,
                                               beta_k) - tropo_delay_m(lat, h, el_c))[vis]
    rp = pseudorange_sigma_m(cn0, s.pseudorange_sigma_m, s.cn0_ref_dbhz)[vis] ** 2 \
        + (s.imu_sync_sigma_s * v) ** 2
    np.testing.assert_allclose(z[:5], zp, rtol=0, atol=1e-7)
    np.testing.assert_allclose(hh[:5], rg[vis] + cb, rtol=0, atol=1e-7)
    np.testing.assert_allclose(H[:5, 0:3], -en[vis], rtol=0, atol=1e-13)
    np.testing.assert_allclose(R[:5], rp, rtol=1e-12)
    u = np.array([np.cos(pitch) * np.cos(heading), np.cos(pitch) * np.sin(heading),
                  -np.sin(pitch)])
    dok = vis & np.isfinite(dop)
    a_ = en @ u
    assert nr == 5 + dok.sum() and np.all(kinds[:5] == 0) and np.all(kinds[5:nr] == 1)
    assert info[2] == pytest.approx(np.ptp(a_[dok]), abs=1e-13)
    assert bool(info[1]) == te.geometry_ok(a_[dok], s.geometry_min_alpha_difference)
    zd = te.LAMBDA_L1_M * dop + np.sum(e * vel, axis=1) - C_MPS * drf
    np.testing.assert_allclose(z[5:nr], zd[dok], rtol=0, atol=1e-8)
    np.testing.assert_allclose(hh[5:nr], a_[dok] * v - ekf.x[te.CLK_DRIFT], rtol=0, atol=1e-12)
    np.testing.assert_allclose(H[5:nr, te.V_AT], a_[dok], rtol=0, atol=1e-13)
