"""Vehicle stage: land-vehicle navigation (THESIS_NOTES §5.2): the thesis's 9-state tight EKF on the
along-track INS plus a tilt state, with ZUPT (source ``tight``), a standard 15-state loose EKF
(source ``loose``), the standalone along-track INS (source ``ins``), satellites used,
geometry-criterion decisions, vertical profiles with and without barometric aiding, and
``/metrics/vehicle/...`` against ``/truth/state``.

When it runs (``wants``): ``/imu``, ``/gnss/raw`` and ``/gnss/ephemeris`` are present and the
data look like a vehicle — the attitude stage chose its ``vehicle`` mode
(``products["attitude"]["mode"]``), or, without an attitude product, the receiver speed
(``/gps/velocity``, else Doppler velocities of a few SPP epochs) exceeds ``vehicle_speed_mps``
for ``vehicle_min_s`` seconds; ``force = true`` skips the motion test.

Pipeline (:func:`run_vehicle_navigation`, nothing reads ``/truth/*``):

1. attitude: ``products["attitude"]`` (quaternion FRD→NED on the IMU times), else the drift-free
   filter with :func:`estimators.attitude.filter.vehicle_settings` run here;
2. SPP on every epoch with all satellites (:func:`estimators.gnss.pvt.solve_pvt`): the loose EKF's
   GNSS fixes, the initialisation (first fix with ≥ 4 satellites after the attitude init), the
   IMU-to-car misalignment (GNSS velocity direction in IMU axes while moving straight, first
   ``misalignment_epochs`` usable epochs, then fixed — a mounting constant) and the barometer
   calibration (median of SPP − baro height over the first ``baro_calibration_s`` of fixes).
   The misalignment's azimuth comes from the accelerations
   (:func:`estimators.ins.along_track.mounting_azimuth`: levelled specific force vs the GNSS
   speed change and speed × yaw rate, cumulative from the first GNSS epochs, causal), because
   the velocity-direction estimate absorbs the attitude filter's heading error into the body
   axis; the SPP course while moving straight initialises the tight EKF's heading-error state.
   The receiver's velocity delay behind its time tag
   (:func:`estimators.ins.along_track.estimate_gnss_velocity_delay`: GNSS speed changes against
   the along-track accelerations; a receiver averaging over its epoch reports the velocity of
   half an epoch before) times the speed-change intervals of the mounting fit, and
   ``doppler_delay_fraction`` of it enters the tight EKF's Doppler rows;
3. along-track INS inputs (eq. 6.7–6.10) with the car axis and a tilt that the gyros carry
   through the car's accelerations (:func:`estimators.ins.along_track.gyro_tilt`, pulled to the
   filter's tilt with ``tilt_gyro_tau_s``; the roll about the car axis pulled instead to the
   accelerometers' down direction while the car does not turn, ``roll_from_accel_tau_s``: the
   attitude filter's roll error, on straight roads of urban-drive seed 0 1.6° RMS against 0.15°
   for the accelerometers, becomes pitch error in the next turn), the satellite selection, the
   tight EKF (:func:`estimators.ins.tight_ekf.run_tight_ekf`, ZUPT at the attitude filter's rest
   flags, else :func:`estimators.attitude.strapdown.detect_rest`; the car heading is the gyros',
   with the attitude filter's own car heading as a periodic measurement of its error,
   ``heading_aid``) with and without baro, the loose EKF (C-INS attitude initialised from the
   filter, ZUPT at rest, NHC), the standalone INS.

The ionosphere: the broadcast Klobuchar α/β of ``/gnss/iono`` (LNAV page 18, CNAV type 30, a
RINEX header, the simulator) unless the settings ``iono_alpha``/``iono_beta`` give them
(:func:`navscope.stages.spp.klobuchar_coefficients`); with neither, no ionospheric correction
(the common part goes into the clock bias).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from estimators.attitude import filter as af
from estimators.attitude.strapdown import detect_rest
from estimators.earth import geodetic_to_ned, ned_to_geodetic, normal_gravity_mps2
from estimators.frames import flu_to_frd, quat_to_rotmat
from estimators.gnss.pvt import (
    PvtConfig,
    observations_for_epochs,
    observations_from_ephemerides,
    solve_pvt,
)
from estimators.gnss.time import gps_to_utc_ns
from estimators.ins import loose_ekf as le
from estimators.ins import strapdown_ned as sd
from estimators.ins import tight_ekf as te
from estimators.ins.along_track import (
    MisalignmentEstimator,
    along_track_inputs,
    estimate_gnss_velocity_delay,
    gyro_tilt,
    integrate_along_track,
    mounting_azimuth,
    straight_down_frd,
)
from estimators.sim.baro_model import standard_height_m
from navscope.pipeline import Block
from navscope.stages.basic import log_track, origin_of
from navscope.stages.spp import klobuchar_coefficients


@dataclass
class VehicleSettings:
    enabled: bool = field(default=True, metadata={"doc": "run the land-vehicle filters"})
    force: bool = field(default=False, metadata={
        "doc": "run without the vehicle-motion test (see the stage docstring)"})
    satellites: str = field(default="all", metadata={
        "doc": "satellites given to the tight EKF: `all`, `two_latest` (the two most recently "
               "acquired, as the thesis) or N (the N strongest by C/N0)"})
    measurements: str = field(default="doppler+pseudorange", metadata={
        "doc": "tight EKF GNSS measurements: `doppler` or `doppler+pseudorange`"})
    baro: bool = field(default=True, metadata={
        "doc": "barometric height aiding of the tight EKF (calibrated on the first GPS heights)"})
    geometry_criterion: bool = field(default=True, metadata={
        "doc": "geometry protection criterion on the Doppler set (thesis §5.3.3)"})
    geometry_min_alpha_difference: float = field(default=0.2, metadata={
        "doc": "criterion threshold on max α − min α of the Doppler projections"})
    oscillator: str = field(default="tcxo", metadata={
        "doc": "receiver oscillator grade for the clock model: `tcxo`, `ocxo`, `rubidium`"})
    tilt_gyro_tau_s: float = field(default=10.0, metadata={
        "doc": "pitch of the along-track INS: gyro-propagated, pulled to the attitude filter's "
               "tilt with this time constant (s; 0 = the filter's tilt as it is). A car's "
               "sustained accelerations tilt the filter by a/g for seconds, which the along-track "
               "INS reads back as the acceleration itself"})
    roll_from_accel_tau_s: float = field(default=3.0, metadata={
        "doc": "roll of the along-track INS about the car axis: pulled to the accelerometers' "
               "down direction while the car does not turn, with this time constant (s; 0 = "
               "the attitude filter's roll through `tilt_gyro_tau_s`). A turn rotates a roll "
               "error into a pitch error, which the INS integrates as an acceleration"})
    gnss_velocity_delay_s: float = field(default=-1.0, metadata={
        "doc": "the receiver's Dopplers and velocity are those of this long before the time "
               "tag (s; half the epoch for a receiver that averages over its epoch); −1: "
               "estimated from the GNSS speed changes against the along-track accelerations"})
    doppler_delay_fraction: float = field(default=0.5, metadata={
        "doc": "share of that delay the tight EKF's Doppler rows model (0: none). The whole "
               "delay gives the best speed, half of it the best positions (urban-drive, 30 "
               "seeds; docs/acceptance-report.md)"})
    heading_sigma_deg: float = field(default=3.3, metadata={
        "doc": "heading σ used as Doppler model noise and cross-track process noise when the "
               "tight filter's heading state is off (deg; 3.3° = the thesis's vehicle filter "
               "heading std, §4.3.5)"})
    baro_calibration_s: float = field(default=60.0, metadata={
        "doc": "window of GPS heights used to calibrate the barometer (s)"})
    misalignment_epochs: int = field(default=30, metadata={
        "doc": "moving GNSS epochs used to estimate the IMU-to-car misalignment"})
    vehicle_speed_mps: float = field(default=5.0, metadata={
        "doc": "motion test: receiver speed above which the carrier is a vehicle"})
    vehicle_min_s: float = field(default=10.0, metadata={
        "doc": "motion test: seconds above vehicle_speed_mps"})
    loose: bool = field(default=True, metadata={"doc": "also run the 15-state loose EKF"})
    heading_aid: bool = field(default=True, metadata={
        "doc": "the attitude filter's car heading as a measurement of the tight EKF's heading "
               "error (σ heading_aid_sigma_deg every heading_aid_interval_s)"})
    heading_aid_sigma_deg: float = field(default=5.0, metadata={
        "doc": "σ of that heading (deg; the thesis's vehicle filter heading std is 3.3°, and "
               "its error is correlated: 5° every 20 s were best of 2–8° / 5–60 s)"})
    heading_aid_interval_s: float = field(default=20.0, metadata={
        "doc": "one heading aid per interval (s): the filter heading's error is correlated"})
    iono_alpha: list = field(default_factory=list, metadata={
        "doc": "Klobuchar α0..α3 (empty: the recording's /gnss/iono when broadcast_iono, else "
               "no ionospheric correction)"})
    iono_beta: list = field(default_factory=list, metadata={"doc": "Klobuchar β0..β3"})
    broadcast_iono: bool = field(default=True, metadata={
        "doc": "use the recording's /gnss/iono α/β when iono_alpha/iono_beta are empty"})
    output_rate_hz: float = field(default=10.0, metadata={"doc": "rate of the logged tracks"})


# ------------------------------------------------------------------------------------------
# orchestration (arrays in, arrays out; shared by the stage, tests and benchmarks)
# ------------------------------------------------------------------------------------------
@dataclass
class SppFixes:
    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    vel_ned_mps: np.ndarray
    clock_bias_m: np.ndarray
    clock_drift_mps: np.ndarray
    num_used: np.ndarray
    sigma_pos_m: np.ndarray


def spp_fixes(raw: dict, ephemerides, iono_alpha=None, iono_beta=None) -> SppFixes:
    """SPP (position, Doppler velocity, clock) of every epoch with all satellites; NaN where
    fewer than 4 satellites. Satellite states of all epochs in one
    :func:`estimators.gnss.pvt.observations_for_epochs` call; :func:`solve_pvt` per epoch,
    warm-started from the previous fix."""
    n = len(raw["prn"])
    out = {k: np.full(n, np.nan) for k in ("lat", "lon", "h", "cb", "cd", "sig")}
    vel = np.full((n, 3), np.nan)
    used = np.zeros(n, int)
    cfg = PvtConfig(elevation_mask_deg=5.0)
    last = None
    # satellite states of all epochs with ≥ 4 satellites in one vectorised call; the WLS stays
    # per epoch (warm start from the previous fix)
    ks = [k for k in range(n) if len(raw["prn"][k]) >= 4]
    all_obs = observations_for_epochs(ephemerides, [dict(
        rx_week=int(raw["week"][k]), rx_tow_s=float(raw["tow_s"][k]), prn=raw["prn"][k],
        pseudorange_m=raw["pseudorange_m"][k], doppler_hz=raw["doppler_hz"][k],
        cn0_dbhz=raw["cn0_dbhz"][k], iono_alpha=iono_alpha, iono_beta=iono_beta) for k in ks])
    for k, obs in zip(ks, all_obs, strict=True):
        if len(obs.prn) < 4:
            continue
        sol = solve_pvt(obs, cfg, None if last is None else last.pos_ecef_m,
                        None if last is None else last.clock_bias_m)
        if not sol.valid or sol.num_used < 4:
            continue
        last = sol
        out["lat"][k], out["lon"][k], out["h"][k] = sol.lat_rad, sol.lon_rad, sol.height_m
        out["cb"][k] = sol.clock_bias_m.get("G", np.nan)
        out["cd"][k] = sol.clock_drift_mps
        v = sol.vel_enu_mps
        vel[k] = (v[1], v[0], -v[2]) if v is not None else np.nan
        used[k] = sol.num_used
        out["sig"][k] = 3.0 * max(1.0, float(sol.dop.hdop)) if np.isfinite(sol.dop.hdop) else 6
    return SppFixes(np.asarray(raw["t_tag_s"], float), out["lat"], out["lon"], out["h"], vel,
                    out["cb"], out["cd"], used, out["sig"])


@dataclass
class VehicleNav:
    """Results of :func:`run_vehicle_navigation` (times on the IMU axis, s)."""

    tight: te.TightResult
    tight_nobaro: te.TightResult | None
    loose: le.LooseResult | None
    ins_t_s: np.ndarray
    ins_lat_rad: np.ndarray
    ins_lon_rad: np.ndarray
    ins_height_m: np.ndarray
    ins_speed_mps: np.ndarray
    spp: SppFixes
    selected: list
    origin: tuple
    misalignment_deg: tuple
    baro_offset_m: float
    t_init_s: float
    events: list


def run_vehicle_navigation(imu_t_s, gyro_frd_radps, accel_frd_mps2, raw: dict, ephemerides,
                           settings: VehicleSettings | None = None, attitude_quat=None,
                           mag_frd_T=None, attitude_settings=None, baro_t_s=None,
                           baro_pressure_pa=None, at_rest=None) -> VehicleNav:
    """The whole vehicle pipeline (module docstring) on arrays. ``raw``: receiver epochs
    (``t_tag_s`` on the IMU time axis, ``week``, ``tow_s``, per-epoch ``prn``, ``pseudorange_m``,
    ``doppler_hz``, ``cn0_dbhz``). ``attitude_quat`` (N, 4) FRD→NED on ``imu_t_s`` or None (then
    the filter runs on ``mag_frd_T`` with ``attitude_settings``)."""
    s = settings or VehicleSettings()
    t = np.asarray(imu_t_s, float)
    gyro = np.asarray(gyro_frd_radps, float)
    accel = np.asarray(accel_frd_mps2, float)
    events: list[tuple[float, str, str]] = []
    k_att = 0
    if attitude_quat is None:
        res = af.run_attitude_filter(t, gyro, accel, mag_frd_T,
                                     attitude_settings or af.vehicle_settings())
        attitude_quat = res.quat_wxyz
        k_att = res.init_index
        if at_rest is None:
            at_rest = res.at_rest
    q = np.asarray(attitude_quat, float)
    valid_q = np.isfinite(q).all(axis=1)
    k_att = max(k_att, int(np.argmax(valid_q)))
    alpha = tuple(s.iono_alpha) if s.iono_alpha else None
    beta = tuple(s.iono_beta) if s.iono_beta else None
    spp = spp_fixes(raw, ephemerides, alpha, beta)
    good = np.flatnonzero(np.isfinite(spp.lat_rad) & (spp.t_s >= t[k_att]))
    if good.size == 0:
        raise ValueError("no GNSS fix with 4 satellites after the attitude initialisation")
    i0 = good[0]
    origin = (float(spp.lat_rad[i0]), float(spp.lon_rad[i0]), float(spp.height_m[i0]))
    t_init = float(spp.t_s[i0])
    # misalignment from the first moving straight epochs
    mis = MisalignmentEstimator(min_epochs=min(10, s.misalignment_epochs))
    axis_t, axis_v = [-np.inf], [np.array([1.0, 0.0, 0.0])]
    yaw_rate = np.convolve(gyro[:, 2], np.ones(50) / 50, mode="same")
    for k in good:
        if mis.epochs_used >= s.misalignment_epochs:
            break
        j = min(int(np.searchsorted(t, spp.t_s[k])), t.size - 1)
        if mis.update(q[j], spp.vel_ned_mps[k], float(yaw_rate[j]), float(spp.t_s[k])) \
                and mis.ready:
            axis_t.append(float(spp.t_s[k]))
            axis_v.append(mis.car_axis.copy())
    # the azimuth from the velocity direction absorbs the attitude filter's heading error (tens
    # of degrees with an uncalibrated car magnetometer), which then leaks the centripetal
    # acceleration into axis·f: take the azimuth from the accelerations instead (heading-free)
    spd = np.linalg.norm(spp.vel_ned_mps, axis=1)
    after = spp.t_s >= t[k_att]
    qv = np.where(valid_q[:, None], q, np.array([1.0, 0, 0, 0]))
    g = float(normal_gravity_mps2(origin[0], origin[2]))
    delay = s.gnss_velocity_delay_s
    if delay < 0:  # estimated: GNSS speed changes against the along-track accelerations
        delay = estimate_gnss_velocity_delay(t, along_track_inputs(qv, accel, g).accel_along_mps2,
                                             spp.t_s, spd)
        if np.isfinite(delay):
            events.append((t_init, f"vehicle: GNSS velocity delay {delay:.2f} s behind the "
                                   f"time tag (estimated from the accelerations)", "INFO"))
        else:
            delay = 0.0
            events.append((t_init, "vehicle: GNSS velocity delay not estimated (too few "
                                   "consecutive GNSS speeds while moving): 0 s", "INFO"))
    t_vel = spp.t_s - delay  # the instants the GNSS velocities belong to
    mount = mounting_azimuth(t, qv, gyro, accel, t_vel[after], spd[after])
    axis_t = np.asarray(axis_t)
    elev = np.array([math.asin(-float(np.clip(a[2], -1, 1))) for a in axis_v])
    az_t = np.concatenate([[-np.inf], mount.t_s[mount.ready]])
    az_v = np.concatenate([[0.0], mount.azimuth_rad[mount.ready]])
    az_i = np.searchsorted(az_t, t, side="right") - 1
    el_i = np.searchsorted(axis_t, t, side="right") - 1
    ce = np.cos(elev[el_i])
    axes = np.column_stack([ce * np.cos(az_v[az_i]), ce * np.sin(az_v[az_i]),
                            -np.sin(elev[el_i])])
    mis_deg = (math.degrees(az_v[-1]), math.degrees(elev[-1]))
    events.append((axis_t[-1] if len(axis_t) > 1 else t_init,
                   f"vehicle: IMU-to-car misalignment azimuth {mis_deg[0]:.2f}° (acceleration "
                   f"fit over {int(mount.ready.sum())} GNSS epochs), elevation {mis_deg[1]:.2f}° "
                   f"from {mis.epochs_used} GNSS epochs", "INFO"))
    qq = np.where(valid_q[:, None], q, np.array([1.0, 0, 0, 0]))
    if at_rest is None:
        at_rest = detect_rest(t, gyro, accel, gravity_mps2=g)
    if s.tilt_gyro_tau_s > 0.0:
        rest0 = np.asarray(at_rest, bool)[:k_att + 1]  # the rest before the filter's start
        bias = gyro[:k_att + 1][rest0].mean(axis=0) if rest0.sum() > 50 else np.zeros(3)
        down = straight_down_frd(t, gyro, accel, g) if s.roll_from_accel_tau_s > 0 else None
        qq = gyro_tilt(t, qq, gyro, bias, s.tilt_gyro_tau_s, k_att, down, axes,
                       s.roll_from_accel_tau_s)
    # the attitude filter's own car heading (before gyro_tilt, which carries the heading with
    # the gyros)
    heading_aid = _inputs_with_axes(
        np.where(valid_q[:, None], q, np.nan), accel, g, axes).heading_rad if s.heading_aid \
        else None
    inputs = _inputs_with_axes(qq, accel, g, axes)
    inputs = _gyro_heading(inputs, t, qq, gyro, np.asarray(at_rest, bool),
                           int(np.searchsorted(t, t_init)), origin[0])
    # satellites
    epochs = te.prepare_epochs(ephemerides, raw["t_tag_s"], raw["week"], raw["tow_s"], raw["prn"],
                               raw["pseudorange_m"], raw["doppler_hz"], raw["cn0_dbhz"])
    mode = s.satellites if s.satellites in ("all", "two_latest") else int(s.satellites)
    selected = te.select_satellites([e.prn for e in epochs], mode, [e.cn0_dbhz for e in epochs])
    speed0 = float(np.linalg.norm(spp.vel_ned_mps[i0])) if np.all(
        np.isfinite(spp.vel_ned_mps[i0])) else 0.0
    init = te.TightInit(*origin, speed_mps=speed0, clock_bias_m=float(spp.clock_bias_m[i0]),
                        clock_drift_mps=float(spp.clock_drift_mps[i0]))
    tset = te.TightSettings(oscillator=s.oscillator, measurements=s.measurements,
                            geometry_criterion=s.geometry_criterion,
                            geometry_min_alpha_difference=s.geometry_min_alpha_difference,
                            heading_sigma_deg=s.heading_sigma_deg, iono_alpha=alpha,
                            iono_beta=beta, ins_speed_rate_hz=s.output_rate_hz,
                            heading_aid_sigma_deg=s.heading_aid_sigma_deg,
                            heading_aid_interval_s=s.heading_aid_interval_s,
                            doppler_delay_s=s.doppler_delay_fraction * delay)
    baro_h = None
    baro_offset = float("nan")
    if baro_t_s is not None and len(baro_t_s):
        bt, bh = _baro_1hz(np.asarray(baro_t_s, float), standard_height_m(
            np.asarray(baro_pressure_pa, float)))
        ok = np.isfinite(spp.height_m)
        cal = te.BaroCalibration.fit(spp.t_s[ok], spp.height_m[ok], bt, bh, s.baro_calibration_s)
        baro_offset = cal.offset_m
        if np.isfinite(cal.offset_m):
            baro_h = (bt, cal.apply(bh))
            events.append((t_init, f"vehicle: barometer calibrated on {cal.samples} GPS heights "
                                   f"(offset {cal.offset_m:.1f} m)", "INFO"))
    if at_rest is None:
        at_rest = detect_rest(t, gyro, accel, gravity_mps2=g)
    # GNSS course over ground (≥ 4 satellites, moving, not turning): initialises the tight
    # EKF's heading-error state
    j_ep = np.minimum(np.searchsorted(t, spp.t_s), t.size - 1)
    straight = np.abs(yaw_rate[j_ep]) <= math.radians(3.0)
    course = np.where((spd >= tset.heading_init_speed_mps) & straight & (spp.num_used >= 4),
                      np.arctan2(spp.vel_ned_mps[:, 1], spp.vel_ned_mps[:, 0]), np.nan)
    tight_nobaro = te.run_tight_ekf(t, inputs, epochs, selected, tset, origin, init, t_init,
                                    at_rest=at_rest, course_rad=course,
                                    heading_aid_rad=heading_aid)
    tight = tight_nobaro
    if s.baro and baro_h is not None:
        tight = te.run_tight_ekf(t, inputs, epochs, selected, tset, origin, init, t_init,
                                 baro_h[0], baro_h[1], at_rest=at_rest, course_rad=course,
                                 heading_aid_rad=heading_aid)
    # standalone along-track INS
    k0 = int(np.searchsorted(t, t_init))
    v_ins, p_ins = integrate_along_track(t[k0:], inputs.accel_along_mps2[k0:],
                                         inputs.pitch_rad[k0:], inputs.heading_rad[k0:], speed0)
    ilat, ilon, ih = ned_to_geodetic(p_ins, *origin)
    loose = None
    if s.loose:
        loose = _run_loose(t, gyro, accel, qq, k0, origin, spp, at_rest, axes[-1], at_rest)
    return VehicleNav(tight, tight_nobaro, loose, t[k0:], ilat, ilon, ih, v_ins, spp, selected,
                      origin, mis_deg, baro_offset, t_init, events)


def _inputs_with_axes(q, accel, g, axes):
    rot = quat_to_rotmat(q)
    u = np.einsum("nij,nj->ni", rot, axes)
    f_n = np.einsum("nij,nj->ni", rot, accel)
    a = np.einsum("ni,ni->n", u, f_n) + g * u[:, 2]
    from estimators.ins.along_track import AlongTrackInputs

    return AlongTrackInputs(np.arcsin(np.clip(-u[:, 2], -1, 1)), np.arctan2(u[:, 1], u[:, 0]), a,
                            u)


def _gyro_heading(inp, t, q, gyro, rest, k0, lat_rad):
    """Car heading from the gyro instead of the attitude filter's (magnetometer-aided) heading,
    whose corrections jump by tens of degrees in a car: ``ψ(t) = ψ_att(t_k0) + ∫ ω_ψ dt`` with
    ``ω_ψ = (R_b2n·ω)_D − b`` (vertical rate through the filter's tilt), ``b`` the mean vertical
    rate over the rest before ``k0`` (initial alignment: turn-on bias and Earth rate), else
    ``−Ω_ie·sin φ``. The residual in-run bias is the tight EKF's heading-error rate state
    (zero-rate updates at rest); pitch and the along-track acceleration are unchanged."""
    from estimators.ins.along_track import AlongTrackInputs

    rot = quat_to_rotmat(q)
    w_d = np.einsum("nj,nj->n", rot[:, 2, :], gyro)
    r0 = rest[:k0 + 1]
    b = (float(np.mean(w_d[:k0 + 1][r0])) if r0.sum() > 50
         else -7.2921151467e-5 * math.sin(lat_rad))
    dt = np.diff(t, prepend=t[0])
    psi = np.unwrap(inp.heading_rad.copy())
    k0 = min(max(k0, 0), t.size - 1)
    psi[k0:] = psi[k0] + np.cumsum(np.where(np.arange(k0, t.size) > k0,
                                            (w_d[k0:] - b) * dt[k0:], 0.0))
    u = inp.dir_ned
    uh = np.hypot(u[:, 0], u[:, 1])
    u_new = np.column_stack([uh * np.cos(psi), uh * np.sin(psi), u[:, 2]])
    return AlongTrackInputs(inp.pitch_rad, np.arctan2(u_new[:, 1], u_new[:, 0]),
                            inp.accel_along_mps2, u_new)


def _baro_1hz(t, h):
    edges = np.floor(t - t[0]).astype(int)
    n = edges.max() + 1
    cnt = np.bincount(edges, minlength=n)
    tm = np.bincount(edges, t, n)
    hm = np.bincount(edges, h, n)
    ok = cnt > 0
    return tm[ok] / cnt[ok], hm[ok] / cnt[ok]


def _run_loose(t, gyro, accel, q, k0, origin, spp: SppFixes, at_rest, car_axis, rest):
    """C-INS from the filter attitude and the static gyro bias at the initial rest."""
    rest = np.asarray(rest, bool)
    k_rest = np.flatnonzero(rest[:k0 + 1])
    bg = np.zeros(3)
    if k_rest.size > 50:
        w = rest[:k0 + 1]
        al = sd.align_static(gyro[:k0 + 1][w], accel[:k0 + 1][w], origin[0], 0.0, origin[2])
        bg = al.gyro_bias_frd_radps
    state0 = sd.NavState(*origin, np.zeros(3), q[k0])
    v0 = spp.vel_ned_mps[np.searchsorted(spp.t_s, t[k0])] if spp.t_s.size else None
    if v0 is not None and np.all(np.isfinite(v0)):
        state0.vel_ned_mps = v0.copy()
    ok = np.isfinite(spp.lat_rad)
    gnss = le.LooseGnss(spp.t_s[ok], spp.lat_rad[ok], spp.lon_rad[ok], spp.height_m[ok],
                        spp.vel_ned_mps[ok], np.column_stack([spp.sigma_pos_m[ok]] * 2
                                                             + [2.0 * spp.sigma_pos_m[ok]]),
                        np.full(ok.sum(), 0.2), spp.num_used[ok])
    return le.run_loose_ekf(t, gyro, accel, k0, state0, gnss, le.LooseSettings(), bg, np.zeros(3),
                            at_rest, le.imu_to_car_rotation(car_axis))


def horizontal_errors_m(t_s, lat_rad, lon_rad, height_m, truth_t_s, truth_lat_rad,
                        truth_lon_rad, truth_h_m, origin) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal and vertical errors (m) against truth interpolated onto ``t_s``."""
    tl = np.interp(t_s, truth_t_s, truth_lat_rad)
    tn = np.interp(t_s, truth_t_s, truth_lon_rad)
    th = np.interp(t_s, truth_t_s, truth_h_m)
    est = geodetic_to_ned(lat_rad, lon_rad, height_m, *origin)
    ref = geodetic_to_ned(tl, tn, th, *origin)
    d = est - ref
    return np.hypot(d[:, 0], d[:, 1]), d[:, 2]


# ------------------------------------------------------------------------------------------
# stage
# ------------------------------------------------------------------------------------------
class VehicleStage:
    """Land vehicle: tight EKF from two satellites (thesis §6.2), loose EKF, along-track INS."""

    name = "vehicle"
    after = ("attitude", "spp")  # stages whose products it reads
    Settings = VehicleSettings

    def __init__(self, settings: VehicleSettings):
        self.settings = settings
        self.nav: VehicleNav | None = None

    def wants(self, block: Block) -> bool:
        if not (block.has("/imu") and block.has("/gnss/raw") and block.has("/gnss/ephemeris")):
            return False
        if self.settings.force:
            return True
        att = block.products.get("attitude")
        if att is not None and att.get("mode") is not None:
            return att.get("mode") == "vehicle"
        return self._looks_like_vehicle(block)

    def _looks_like_vehicle(self, block: Block) -> bool:
        s = self.settings
        vel = block.columns.get("/gps/velocity")
        if vel is not None and len(vel["stamp_ns"]) > 1:
            v = vel["vel_enu_mps"]
            fast = np.hypot(v[:, 0], v[:, 1]) > s.vehicle_speed_mps
            dt = float(np.median(np.diff(vel["stamp_ns"]))) * 1e-9
            return fast.sum() * dt >= s.vehicle_min_s
        raw = block.messages["/gnss/raw"]
        ephs = [m.ephemeris for m in block.messages["/gnss/ephemeris"]]
        step = max(1, len(raw) // 40)
        fast = 0
        for msg in raw[::step]:
            obs = observations_from_ephemerides(ephs, int(msg.week), float(msg.rcv_tow_s),
                                                msg.prn, msg.pseudorange_m, msg.doppler_hz,
                                                msg.cn0_dbhz)
            if len(obs.prn) < 4:
                continue
            sol = solve_pvt(obs)
            if sol.valid and np.hypot(*sol.vel_enu_mps[:2]) > s.vehicle_speed_mps:
                fast += step
        return fast >= s.vehicle_min_s

    def process(self, block: Block, sink) -> None:
        s = self.settings
        events = block.products["events"]
        imu = block.columns["/imu"]
        t0 = int(imu["stamp_ns"][0])
        t = (imu["stamp_ns"] - t0) * 1e-9
        gyro = flu_to_frd(imu["gyro_radps"])
        accel = flu_to_frd(imu["accel_mps2"])
        raw_msgs = [m for m in block.messages["/gnss/raw"] if len(m.prn)]
        raw = {"t_tag_s": np.array([(gps_to_utc_ns(m.week, m.rcv_tow_s) - t0) * 1e-9
                                    for m in raw_msgs]),
               "week": np.array([m.week for m in raw_msgs]),
               "tow_s": np.array([m.rcv_tow_s for m in raw_msgs])}
        keep = [np.asarray(m.system) == ord("G") for m in raw_msgs]
        raw["prn"] = [np.asarray(m.prn, int)[k] for m, k in zip(raw_msgs, keep, strict=True)]
        for key in ("pseudorange_m", "doppler_hz", "cn0_dbhz"):
            raw[key] = [np.asarray(getattr(m, key), float)[k]
                        for m, k in zip(raw_msgs, keep, strict=True)]
        ephs = [m.ephemeris for m in block.messages["/gnss/ephemeris"]]
        att = block.products.get("attitude")
        quat = mag = None
        if att is not None and "quat_wxyz_frd2ned" in att:
            quat = _attitude_on(att, imu["stamp_ns"])
        else:
            mag_cols = block.columns.get("/imu/mag")
            if mag_cols is None or not len(mag_cols["stamp_ns"]):
                events.add(t0, "vehicle: no attitude product and no magnetometer", "WARN")
                return
            mag = np.column_stack([np.interp(imu["stamp_ns"], mag_cols["stamp_ns"],
                                             flu_to_frd(mag_cols["field_T"])[:, i])
                                   for i in range(3)])
        baro = block.columns.get("/baro")
        bt = bp = None
        if baro is not None and len(baro["stamp_ns"]):
            bt, bp = (baro["stamp_ns"] - t0) * 1e-9, baro["pressure_Pa"]
        alpha, beta, origin = klobuchar_coefficients(block, s.iono_alpha, s.iono_beta,
                                                     s.broadcast_iono)
        if origin not in ("settings", "none"):
            s = dataclasses.replace(s, iono_alpha=list(alpha), iono_beta=list(beta))
            events.add(t0, f"vehicle: Klobuchar α/β from /gnss/iono ({origin})")
        try:
            nav = run_vehicle_navigation(t, gyro, accel, raw, ephs, s, quat, mag, None, bt, bp)
        except ValueError as exc:
            events.add(t0, f"vehicle: not run ({exc})", "WARN")
            return
        self.nav = nav
        for ts, text, level in nav.events:
            events.add(t0 + int(ts * 1e9), text, level)
        self._log(block, sink, nav, t0)

    def _log(self, block: Block, sink, nav: VehicleNav, t0: int) -> None:
        def ns(ts):
            return t0 + np.round(np.asarray(ts) * 1e9).astype(np.int64)

        if origin_of(block) is None:
            block.products["origin_lla"] = tuple(np.degrees(nav.origin[:2])) + (nav.origin[2],)
        tr = nav.tight
        ok = np.isfinite(tr.lat_rad)
        log_track(sink, block, "tight", ns(tr.t_s[ok]), np.degrees(tr.lat_rad[ok]),
                  np.degrees(tr.lon_rad[ok]), tr.height_m[ok])
        step = max(1, int(round(100 / self.settings.output_rate_hz)))
        log_track(sink, block, "ins", ns(nav.ins_t_s[::step]), np.degrees(nav.ins_lat_rad[::step]),
                  np.degrees(nav.ins_lon_rad[::step]), nav.ins_height_m[::step])
        if nav.loose is not None:
            lo = nav.loose
            log_track(sink, block, "loose", ns(lo.t_s), np.degrees(lo.lat_rad),
                      np.degrees(lo.lon_rad), lo.height_m)
        sink.scalars("/vehicle/along_track_speed_mps", ns(tr.t_s[ok]),
                     np.column_stack([np.interp(tr.t_s[ok], nav.ins_t_s, nav.ins_speed_mps),
                                      tr.speed_mps[ok]]), ["ins_biased", "tight_corrected"])
        sink.scalars("/vehicle/speed_scale_factor", ns(tr.t_s[ok]), tr.state[ok, te.SF])
        sink.scalars("/vehicle/clock_drift_mps", ns(tr.t_s[ok]), tr.state[ok, te.CLK_DRIFT])
        sink.scalars("/vehicle/tilt_correction_deg", ns(tr.t_s[ok]),
                     np.degrees(tr.tilt_along_rad[ok]))
        sink.scalars("/vehicle/accel_correction_mps2", ns(tr.t_s[ok]),
                     tr.accel_correction_mps2[ok])
        sink.scalars("/vehicle/sigma_horizontal_m", ns(tr.t_s[ok]),
                     np.hypot(tr.sigma[ok, 0], tr.sigma[ok, 1]))
        sink.scalars("/vehicle/satellites_used", ns(tr.epoch_t_s),
                     np.column_stack([tr.n_selected, tr.n_pr, tr.n_dop]),
                     ["selected", "pseudoranges", "dopplers"])
        sink.scalars("/vehicle/geometry_ok", ns(tr.epoch_t_s), tr.geometry_ok.astype(float))
        sink.scalars("/vehicle/alpha_spread", ns(tr.epoch_t_s), tr.alpha_spread)
        nb = nav.tight_nobaro
        sink.scalars("/vehicle/height_m", ns(tr.t_s[ok]),
                     np.column_stack([tr.height_m[ok], np.interp(tr.t_s[ok], nb.t_s, nb.height_m)]),
                     ["baro_aided", "unaided"])
        events = block.products["events"]
        bad = np.flatnonzero(np.diff(tr.geometry_ok.astype(int)) != 0) + 1
        for i in bad[:200]:
            state = "ok" if tr.geometry_ok[i] else "rejected (α1 ≈ α2)"
            events.add(int(ns(tr.epoch_t_s[i])), f"vehicle: Doppler geometry {state}", "INFO")
        self._metrics(block, sink, nav, t0)

    def _metrics(self, block: Block, sink, nav: VehicleNav, t0: int) -> None:
        tr = nav.tight
        sink.metric("/metrics/vehicle/geometry_ok_fraction", float(np.mean(tr.geometry_ok)))
        sink.metric("/metrics/vehicle/misalignment_azimuth_deg", nav.misalignment_deg[0])
        truth = block.columns.get("/truth/state")
        if truth is None or not len(truth["stamp_ns"]):
            return
        tt = (truth["stamp_ns"] - t0) * 1e-9
        tl, tn, th = (np.radians(truth["lat_deg"]), np.radians(truth["lon_deg"]),
                      truth["height_m"])
        ok = np.isfinite(tr.lat_rad)
        tracks = {"tight": (tr.t_s[ok], tr.lat_rad[ok], tr.lon_rad[ok], tr.height_m[ok]),
                  "tight_nobaro": (nav.tight_nobaro.t_s, nav.tight_nobaro.lat_rad,
                                   nav.tight_nobaro.lon_rad, nav.tight_nobaro.height_m),
                  "ins": (nav.ins_t_s, nav.ins_lat_rad, nav.ins_lon_rad, nav.ins_height_m)}
        if nav.loose is not None:
            lo = nav.loose
            tracks["loose"] = (lo.t_s, lo.lat_rad, lo.lon_rad, lo.height_m)
        for name, (ts, la, lo_, hh) in tracks.items():
            inside = (ts >= tt[0]) & (ts <= tt[-1])
            if not inside.any():
                continue
            eh, ev = horizontal_errors_m(ts[inside], la[inside], lo_[inside], hh[inside], tt, tl,
                                         tn, th, nav.origin)
            sink.metric(f"/metrics/vehicle/{name}_max_horizontal_m", float(np.max(eh)))
            sink.metric(f"/metrics/vehicle/{name}_p95_horizontal_m",
                        float(np.percentile(eh, 95)))
            sink.metric(f"/metrics/vehicle/{name}_p95_vertical_m",
                        float(np.percentile(np.abs(ev), 95)))
        dist = np.sum(np.hypot(*np.diff(geodetic_to_ned(tl, tn, th, *nav.origin)[:, :2],
                                        axis=0).T))
        sink.metric("/metrics/vehicle/distance_m", float(dist))

    def finish(self, sink) -> None:
        pass


def _attitude_on(att: dict, stamp_ns) -> np.ndarray:
    q = np.asarray(att["quat_wxyz_frd2ned"], float)
    ta = np.asarray(att["t_ns"], np.int64)
    if ta.shape == np.shape(stamp_ns) and np.array_equal(ta, stamp_ns):
        return q
    x = np.asarray(stamp_ns, float)
    out = np.column_stack([np.interp(x, ta.astype(float), q[:, i]) for i in range(4)])
    return out / np.linalg.norm(out, axis=1, keepdims=True)


__all__ = ["VehicleSettings", "VehicleStage", "run_vehicle_navigation", "spp_fixes",
           "horizontal_errors_m"]
