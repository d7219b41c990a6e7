"""Seeded simulated urban drive for the land-vehicle tests and benchmarks: truth, IMU (with an
unsynchronised clock), magnetometer, barometer and raw GNSS from the embedded ephemeris with an
urban visibility mask (DESIGN.md `urban-drive`: 0–1 sats 7 %, 2 sats 12 %, 3 sats 14 %, ≥ 4 sats
66.5 % of the time). Built from `estimators.sim` directly (the `navscope simulate` scenario may
replace it)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimators.earth import ned_to_geodetic
from estimators.gnss.geodesy import geodetic_to_ecef, rot_ecef_to_ned
from estimators.gnss.raw_sim import RawSimConfig, simulate_raw
from estimators.gnss.time import gps_calendar_to_week_tow, gps_to_utc_ns
from estimators.sim.baro_model import BaroSettings, simulate_baro
from estimators.sim.clock_model import ClockSettings, simulate_clock
from estimators.sim.imu_model import ImuSettings, simulate_imu
from estimators.sim.mag_model import MagSettings, simulate_mag
from estimators.sim.vehicle import DriveSettings, simulate_drive

LAT0, LON0, H0 = math.radians(43.5605), math.radians(1.4685), 150.0
B_TOTAL_T, DIP_DEG, DECL_DEG = 42921e-9, 58.73, -1.30
FIELD_NED_T = B_TOTAL_T * np.array([
    math.cos(math.radians(DIP_DEG)) * math.cos(math.radians(DECL_DEG)),
    math.cos(math.radians(DIP_DEG)) * math.sin(math.radians(DECL_DEG)),
    math.sin(math.radians(DIP_DEG))])
VISIBILITY_CLASSES = (1, 2, 3, 99)  # max satellites allowed (99 = all visible)
VISIBILITY_PROBS = (0.07, 0.12, 0.14, 0.67)


def _ephemeris():
    import navscope.datasets
    from recorders.rinex import read_ephemeris_json

    return read_ephemeris_json(navscope.datasets.path("gps_ephemeris.json"))


def visible_prns(ephemerides, week: int, tow_s: np.ndarray, mask_deg: float = 5.0) -> np.ndarray:
    """(T, 32) bool: PRN above the elevation mask at the scenario origin."""
    from estimators.gnss.geodesy import elevation_azimuth
    from estimators.gnss.orbit import as_table, satellite_state, select_index_table

    prns = np.arange(1, 33)
    tow = np.asarray(tow_s, float)
    sel = select_index_table(list(ephemerides), prns, np.full(tow.size, week), tow)
    out = np.zeros((tow.size, 32), bool)
    ti, pj = np.nonzero(sel >= 0)
    st = satellite_state(as_table(list(ephemerides)).take(sel[ti, pj]), week, tow[ti])
    user = geodetic_to_ecef(LAT0, LON0, H0)
    el, _ = elevation_azimuth(st.pos_ecef_m, np.broadcast_to(user, st.pos_ecef_m.shape))
    out[ti, pj] = np.asarray(el) >= np.radians(mask_deg)
    return out


def urban_visibility(visible: np.ndarray, rng, open_sky_s: float = 0.0) -> np.ndarray:
    """(T, 32) mask: segments of 5–40 s with a maximum satellite count drawn from the urban
    distribution, chosen among the visible satellites; kept satellites persist, one new satellite
    is acquired per segment."""
    n_epochs = visible.shape[0]
    mask = np.ones((n_epochs, 32), bool)
    k = int(open_sky_s)
    order: list[int] = []
    while k < n_epochs:
        dur = int(rng.integers(5, 41))
        cap = VISIBILITY_CLASSES[rng.choice(4, p=VISIBILITY_PROBS)]
        vis = [int(p) for p in np.flatnonzero(visible[k]) + 1]
        order = [p for p in order if p in vis]
        fresh = [p for p in rng.permutation(vis) if p not in order]
        if fresh:
            order = [int(fresh[0])] + order  # newly acquired first
        order += [int(p) for p in fresh[1:]]
        if cap < 99:
            n_keep = cap if cap > 1 else int(rng.integers(0, 2))
            mask[k:k + dur] = False
            for p in order[:n_keep]:
                mask[k:k + dur, p - 1] = True
        k += dur
    return mask


@dataclass
class SimDrive:
    t0_utc_ns: int
    truth: object  # DriveTruth
    imu: object  # ImuSamples
    imu_t_s: np.ndarray  # IMU device stamps (s from t0), unsynchronised clock
    mag_frd_T: np.ndarray
    mag_hard_iron_frd_T: np.ndarray
    mag_soft_iron: np.ndarray
    baro_t_s: np.ndarray
    baro_pressure_pa: np.ndarray
    raw: list  # RawEpoch
    raw_t_s: np.ndarray  # receiver tags (s from t0)
    nav: object  # NavData (ephemerides, iono)
    truth_lat: np.ndarray
    truth_lon: np.ndarray
    truth_h: np.ndarray
    distance_m: float


def simulate_urban_drive(seed: int = 7, duration_s: float = 150.0, terrain: str = "flat",
                         urban: bool = True, open_sky_s: float = 40.0) -> SimDrive:
    rng = np.random.default_rng(seed)
    truth = simulate_drive(DriveSettings(duration_s=duration_s, terrain=terrain), rng, LAT0, H0)
    dev = truth.device
    imu = simulate_imu(dev, ImuSettings(), rng)
    mag = simulate_mag(dev, FIELD_NED_T, MagSettings(vehicle=True), rng)
    clock = simulate_clock(dev.time_s, ClockSettings(), rng)
    week, tow = gps_calendar_to_week_tow(2021, 4, 28, 18, 0, 0)
    t0_ns = int(gps_to_utc_ns(week, tow))
    lat, lon, h = ned_to_geodetic(dev.pos_ned_m, LAT0, LON0, H0)
    baro = simulate_baro(dev.time_s, h, BaroSettings(), rng)
    nav = _ephemeris()
    n_ep = int(duration_s)
    ep_t = np.arange(n_ep, dtype=float)
    idx = np.minimum(np.round(ep_t * 100).astype(int), dev.time_s.size - 1)
    pos_ecef = geodetic_to_ecef(lat[idx], lon[idx], h[idx])
    vel_ecef = np.einsum("nji,nj->ni", rot_ecef_to_ned(lat[idx], lon[idx]), dev.vel_ned_mps[idx])
    mask = (urban_visibility(visible_prns(nav.ephemerides, week, tow + ep_t), rng, open_sky_s)
            if urban else None)
    raw = simulate_raw(nav.ephemerides, t0_ns + np.round(ep_t * 1e9).astype(np.int64), pos_ecef,
                       vel_ecef, rng, RawSimConfig(), nav.iono_alpha, nav.iono_beta, mask)
    dist = float(np.sum(np.linalg.norm(np.diff(dev.pos_ned_m[:, :2], axis=0), axis=1)))
    return SimDrive(t0_ns, truth, imu, clock.stamp_s, mag.mag_frd_T, mag.hard_iron_frd_T,
                    mag.soft_iron, baro.time_s, baro.pressure_pa, raw, ep_t, nav, lat, lon, h,
                    dist)


def attitude_settings(sim: SimDrive):
    """Vehicle preset with the simulator's own iron calibration (as tests/test_attitude_filter:
    isolates the vehicle filters from the magnetometer calibration)."""
    from estimators.attitude.filter import vehicle_settings

    return vehicle_settings(mag_hard_iron_frd_T=tuple(sim.mag_hard_iron_frd_T),
                            mag_soft_iron_correction=tuple(np.linalg.inv(sim.mag_soft_iron).ravel()),
                            reference_field_T=B_TOTAL_T, reference_dip_deg=DIP_DEG,
                            declination_deg=DECL_DEG, gravity_mps2=9.8046)


def raw_inputs(sim: SimDrive) -> dict:
    """The receiver epochs as the stage sees them (no truth fields)."""
    return {
        "t_tag_s": sim.raw_t_s.copy(),
        "week": np.array([e.week for e in sim.raw]),
        "tow_s": np.array([e.tow_s for e in sim.raw]),
        "prn": [e.prn for e in sim.raw],
        "pseudorange_m": [e.pseudorange_m for e in sim.raw],
        "doppler_hz": [e.doppler_hz for e in sim.raw],
        "cn0_dbhz": [e.cn0_dbhz for e in sim.raw],
    }


_CACHE: dict = {}


def shared_drive(seed: int = 7, duration_s: float = 150.0):
    """(sim, attitude result) cached per session (the tight and loose tests share it)."""
    key = (seed, duration_s)
    if key not in _CACHE:
        from estimators.attitude.filter import run_attitude_filter

        sim = simulate_urban_drive(seed=seed, duration_s=duration_s)
        att = run_attitude_filter(sim.imu_t_s, sim.imu.gyro_frd_radps, sim.imu.accel_frd_mps2,
                                  sim.mag_frd_T, attitude_settings(sim))
        _CACHE[key] = (sim, att)
    return _CACHE[key]


def run_nav(sim, att, **settings):
    """:func:`navscope.stages.vehicle.run_vehicle_navigation` on the drive (cached per
    settings; the loose EKF only runs with the default settings)."""
    from navscope.stages.vehicle import VehicleSettings, run_vehicle_navigation

    settings.setdefault("loose", not settings)
    # the entry keeps ``sim`` alive, so its id cannot be reused by another drive while cached
    # (it was: a report over several seeds scored one drive's track against another's truth)
    key = (id(sim), tuple(sorted(settings.items())))
    if key in _CACHE and _CACHE[key][0] is sim:
        return _CACHE[key][1]

    s = VehicleSettings(iono_alpha=list(sim.nav.iono_alpha), iono_beta=list(sim.nav.iono_beta),
                        **settings)
    nav = run_vehicle_navigation(
        sim.imu_t_s, sim.imu.gyro_frd_radps, sim.imu.accel_frd_mps2, raw_inputs(sim),
        sim.nav.ephemerides, s, att.quat_wxyz, baro_t_s=sim.baro_t_s,
        baro_pressure_pa=sim.baro_pressure_pa, at_rest=att.at_rest)
    _CACHE[key] = (sim, nav)
    return nav


def errors(sim, nav, t_s, lat, lon, h):
    from navscope.stages.vehicle import horizontal_errors_m

    return horizontal_errors_m(t_s, lat, lon, h, sim.truth.time_s, sim.truth_lat, sim.truth_lon,
                               sim.truth_h, nav.origin)


# ------------------------------------------------------------------------------------------
# real drive: rtklibexplorer/GNSS_IMU drive_0708 (KF-GINS-style outage protocol)
# ------------------------------------------------------------------------------------------
REAL_DRIVE = "/work/shared/data/rtklibexplorer-gnss-imu/drive_0708"


@dataclass
class RealOutages:
    """Loose EKF on degraded RTK positions with periodic outages, against the RTK reference.
    Times are seconds from the first IMU sample; errors horizontal metres."""

    outages_s: list  # (start, end) of each outage
    max_drift_m: np.ndarray  # per outage: max horizontal error vs RTK inside the outage
    end_drift_m: np.ndarray  # per outage: horizontal error at the outage's end
    aided_p95_m: float  # p95 horizontal error outside the outages (after the heading init)
    heading_init_deg: float
    car_axis_frd: np.ndarray
    t_s: np.ndarray
    err_h_m: np.ndarray
    notes: list


def real_drive_outages(root: str = REAL_DRIVE, seed: int = 0, sigma_h_m: float = 3.0,
                       sigma_v_m: float = 5.0, gnss_rate_hz: float = 1.0, outage_s: float = 30.0,
                       period_s: float = 120.0, init_window_s: float = 60.0) -> RealOutages:
    """The issue-11 real-data protocol on drive_0708 (549 s, 100 Hz ICM-45686 + RTK at 4 Hz):

    - GNSS: the RTK positions sampled at ``gnss_rate_hz``, degraded to SPP-like noise by adding
      seeded white Gaussian noise (σ ``sigma_h_m`` on N and E, ``sigma_v_m`` on D; real SPP errors
      are time-correlated, so this is kinder in the mean and harsher epoch to epoch); the filter
      is told those σ. No GNSS velocity is used.
    - filter: :func:`estimators.ins.loose_ekf.run_loose_ekf` with ZUPT (IMU rest detector) and
      NHC; roll/pitch and gyro bias from the initial rest, the IMU-to-car axis from the levelled
      specific force regressed on the GNSS along-track acceleration
      (:func:`~estimators.ins.loose_ekf.car_axis_from_accel`, data before the first outage),
      then the heading by hypotheses (with NHC) over the first ``init_window_s`` of motion.
    - outages: ``outage_s`` every ``period_s`` (starting at ``period_s`` after the first RTK
      epoch), no GNSS update inside; the drift of each outage is the maximum horizontal error
      against the RTK reference inside it (KF-GINS protocol)."""
    import math as _m

    from estimators.attitude.strapdown import detect_rest
    from estimators.earth import geodetic_to_ned, normal_gravity_mps2
    from estimators.frames import flu_to_frd
    from estimators.ins import loose_ekf as le
    from estimators.ins import strapdown_ned as sd
    from recorders.importers import import_sources

    col = import_sources([root])
    imu, ref = col.columns("/imu"), col.columns("/truth/state")
    t_ns0 = int(imu["stamp_ns"][0])
    t = (imu["stamp_ns"] - t_ns0) * 1e-9
    gyro, accel = flu_to_frd(imu["gyro_radps"]), flu_to_frd(imu["accel_mps2"])
    rt = (ref["stamp_ns"] - t_ns0) * 1e-9
    rlat, rlon, rh = np.radians(ref["lat_deg"]), np.radians(ref["lon_deg"]), ref["height_m"]
    lat0, lon0, h0 = float(rlat[0]), float(rlon[0]), float(rh[0])
    g = float(normal_gravity_mps2(lat0, h0))
    # a running engine shakes the car: rest thresholds above the vibration at standstill
    rest = detect_rest(t, gyro, accel, window_s=1.0, gyro_std_max_radps=0.06,
                       accel_std_max_mps2=0.2, gravity_mps2=g, accel_norm_tol_mps2=0.5)
    # degraded GNSS fixes at gnss_rate_hz
    pick = np.flatnonzero(np.diff(np.floor(rt * gnss_rate_hz), prepend=-1) > 0)
    rng = np.random.default_rng(seed)
    ned = geodetic_to_ned(rlat[pick], rlon[pick], rh[pick], lat0, lon0, h0)
    ned = ned + rng.normal(size=ned.shape) * np.array([sigma_h_m, sigma_h_m, sigma_v_m])
    from estimators.earth import ned_to_geodetic

    glat, glon, gh = ned_to_geodetic(ned, lat0, lon0, h0)
    gt = rt[pick]
    outages = []
    start = rt[0] + period_s
    while start + outage_s <= rt[-1]:
        outages.append((float(start), float(start + outage_s)))
        start += period_s
    keep = np.ones(gt.size, bool)
    for a, b in outages:
        keep &= ~((gt >= a) & (gt < b))
    n = int(keep.sum())
    sig = np.tile([sigma_h_m, sigma_h_m, sigma_v_m], (n, 1))
    gnss = le.LooseGnss(gt[keep], glat[keep], glon[keep], gh[keep], np.full((n, 3), np.nan), sig,
                        np.full(n, np.nan), np.full(n, 99))
    # initial rest: levelling and gyro bias; start at the last rest sample before motion
    moving = np.flatnonzero(~rest & (t > 1.0))
    k0 = max(int(moving[0]) - 1, 50) if moving.size else 50
    w = rest[:k0 + 1]
    al = sd.align_static(gyro[:k0 + 1][w], accel[:k0 + 1][w], lat0, 0.0, h0)
    st0 = sd.NavState(lat0, lon0, h0, np.zeros(3), al.quat_wxyz_frd2ned)
    i0 = int(np.searchsorted(gt, t[k0]))
    if i0 < gt.size:  # the degraded fix nearest the start (not the reference)
        st0 = sd.NavState(float(glat[i0]), float(glon[i0]), float(gh[i0]), np.zeros(3),
                          al.quat_wxyz_frd2ned)
    # the IMU spec from the data: white-noise densities from the std at the initial standstill
    # (engine vibration included; per-sample std = density·√rate), GM biases of a consumer MEMS
    rate = 1.0 / float(np.median(np.diff(t)))
    model = sd.ErrorModel(
        accel_noise_density_mps2_rthz=float(np.max(np.std(accel[:k0 + 1][w], axis=0)))
        / _m.sqrt(rate),
        gyro_noise_density_radps_rthz=float(np.max(np.std(gyro[:k0 + 1][w], axis=0)))
        / _m.sqrt(rate),
        accel_bias_sigma_mps2=0.05, gyro_bias_sigma_radps=_m.radians(0.05))
    settings = le.LooseSettings(error_model=model, init_sigma_pos_m=sigma_h_m,
                                init_sigma_vel_mps=0.1, init_sigma_accel_bias_mps2=0.2,
                                init_sigma_gyro_bias_radps=_m.radians(0.1))
    t_fit = min(t[k0] + 2.0 * init_window_s, outages[0][0] if outages else np.inf)
    axis = le.car_axis_from_accel(t, accel, al.quat_wxyz_frd2ned, gt[keep], ned[keep], t_fit,
                                  gyro_frd_radps=gyro)
    yaw, init_run = le.heading_by_hypotheses(t, gyro, accel, k0, st0, gnss,
                                             t[k0] + init_window_s, settings,
                                             gyro_bias_frd_radps=al.gyro_bias_frd_radps,
                                             at_rest=rest,
                                             imu_to_car=le.imu_to_car_rotation(axis))
    from estimators.frames import euler_zyx_to_quat, quat_to_euler_zyx

    roll, pitch, _ = quat_to_euler_zyx(al.quat_wxyz_frd2ned)
    st0.quat_wxyz_frd2ned = euler_zyx_to_quat(float(roll), float(pitch), yaw)
    res = le.run_loose_ekf(t, gyro, accel, k0, st0, gnss, settings, al.gyro_bias_frd_radps,
                           np.zeros(3), rest, le.imu_to_car_rotation(axis))
    tl, tn, th = (np.interp(res.t_s, rt, x) for x in (rlat, rlon, rh))
    e = (geodetic_to_ned(res.lat_rad, res.lon_rad, res.height_m, lat0, lon0, h0)
         - geodetic_to_ned(tl, tn, th, lat0, lon0, h0))
    eh = np.hypot(e[:, 0], e[:, 1])
    inside = (res.t_s >= rt[0]) & (res.t_s <= rt[-1])
    mx, end = [], []
    aided = inside & (res.t_s > t[k0] + init_window_s)
    for a, b in outages:
        m = inside & (res.t_s >= a) & (res.t_s < b)
        aided &= ~m
        mx.append(float(eh[m].max()) if m.any() else float("nan"))
        end.append(float(eh[m][-1]) if m.any() else float("nan"))
    notes = [f"heading init {_m.degrees(yaw):.0f}° (mean NIS {init_run.mean_nis:.2f}), "
             f"car axis in IMU FRD {np.round(axis, 3).tolist()}, {len(gt)} fixes at "
             f"{gnss_rate_hz:g} Hz, {len(outages)} outages"]
    return RealOutages(outages, np.array(mx), np.array(end),
                       float(np.percentile(eh[aided], 95)) if aided.any() else float("nan"),
                       _m.degrees(yaw), axis, res.t_s, eh, notes)
