"""Attitude stage: the drift-free attitude filter (IKF → EASR → HKF + MIM) on ``/imu`` (and
``/imu/mag``), the heading sources side by side, Euler angles raw/EASR, filter internals, the
device frame in 3-D, and ``block.products["attitude"]`` for later stages.

Pipeline (nothing here reads ``/truth/*`` or simulator settings):

1. ``/imu`` and ``/imu/mag`` device FLU → FRD (:func:`estimators.frames.flu_to_frd`); the field is
   interpolated onto the IMU times when the two streams are not sampled together.
2. Mode (``mode = "auto"``): ``vehicle`` when the GPS speed (``/gps/velocity``, else differenced
   fixes) stays above ``vehicle_speed_mps`` for at least ``vehicle_min_s``; without GPS,
   ``vehicle`` when the device turns (vertical rate) but the accelerometer shows no step-like
   variance — otherwise ``pedestrian``. The vehicle preset is
   :func:`estimators.attitude.filter.vehicle_settings`.
3. Reference field: WMM (:func:`navscope.geomag.wmm_field`) at the first GPS fix (else
   ``latitude_deg``/``longitude_deg``) and the recording's date: declination, dip and total
   intensity. Without a position the declination is 0 and the magnitude/dip are learnt.
4. Magnetometer calibration from the data (the calibration turn at the start): the gyro bias at the
   initial rest, levelling, strapdown over a window that covers ``calibration_turn_deg`` of heading
   change (searched up to ``calibration_max_s``), then the attitude-aided hard-iron (+ regularised
   soft-iron) fit :func:`estimators.attitude.magcal.fit_hard_iron_with_attitude`. In a vehicle the
   car iron makes the vertical scale and offset inseparable in level driving, so the magnitude and
   dip references are the medians of the calibrated field over the calibration window; for a
   pedestrian they are the WMM values unless the calibrated field disagrees with the WMM by more
   than ``reference_mismatch_fraction`` (then learnt, with an event).
   A vehicle then re-fits (``vehicle_gps_calibration``): a first filter pass gives the tilt,
   the GPS course over ground the heading of every GPS epoch above
   ``vehicle_calibration_speed_mps`` over the whole drive (:func:`gps_course_calibration`; the
   street corner's gyro-strapdown heading drifts and covers one corner only), the references
   are re-learnt over the drive, and the filter runs again. The filter itself never reads GPS.
   A pedestrian re-fits (``pedestrian_tilt_calibration``, replay): a first pass gives the tilt,
   and hard + soft iron are fitted over the whole walk to the field's strength and dip alone
   (:func:`tilt_calibration`; heading-free), kept when it removes most of the walk's
   inconsistency with the reference field: a phone moved between hand, pocket and ear shows the
   soft iron that the level turn in the hand at the start did not.
5. The filter (batch, compiled), the ``single_gyro`` design on the same data, and the optional
   peers (``imufusion`` with magnetic rejection, ``vqf``) when importable, on the same calibrated
   field.

Every ``/heading/<source>`` goes through :func:`estimators.frames.device_heading_deg` with the same
``easr_threshold_deg`` (same name and default as ``truth.easr_threshold_deg``), NaN at ±180° wraps.
Headings are logged at the IMU rate up to ``heading_max_rate_hz`` (decimated by an integer factor
above it); internals and the 3-D frame at ``internals_rate_hz`` (flags: any-set over each interval).
"""

from __future__ import annotations

import dataclasses
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from estimators import frames as fr
from estimators.attitude import filter as af
from estimators.attitude.leveling import initial_attitude_quat
from estimators.attitude.magcal import (
    field_dip_rad,
    fit_hard_iron_with_attitude,
    fit_iron_with_tilt,
    flags_to_intervals,
)
from estimators.attitude.strapdown import estimate_static_gyro_bias, integrate_gyro
from estimators.earth import normal_gravity_mps2
from navscope.pipeline import Block, require
from navscope.series import break_wraps

NED_TO_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
Q_NED_FROM_ENU = fr.rotmat_to_quat(NED_TO_ENU)  # rotates ENU-frame vectors into NED
Q_FRD_FROM_FLU = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x: FLU vectors into FRD
HEADING_SOURCES = ("gyro", "mag", "ikf", "filter", "single_gyro", "fusion", "vqf")


@dataclass
class AttitudeSettings:
    enabled: bool = field(default=True, metadata={"doc": "run the attitude filter"})
    mode: str = field(default="auto", metadata={
        "doc": "`auto`, `pedestrian` or `vehicle` (auto: from the GPS speed, else the IMU)"})
    easr_threshold_deg: float = field(default=60.0, metadata={
        "doc": "EASR pitch threshold for every heading source (same as truth.easr_threshold_deg)"})
    latitude_deg: float = field(default=float("nan"), metadata={
        "doc": "site latitude for the WMM when the recording has no GPS fix (NaN: none)"})
    longitude_deg: float = field(default=float("nan"), metadata={
        "doc": "site longitude for the WMM when the recording has no GPS fix (NaN: none)"})
    height_m: float = field(default=float("nan"), metadata={
        "doc": "site ellipsoidal height for the WMM without a GPS fix (NaN: 0 m)"})
    vehicle_speed_mps: float = field(default=4.0, metadata={
        "doc": "auto mode: GPS speed above which the carrier is a vehicle"})
    vehicle_min_s: float = field(default=20.0, metadata={
        "doc": "auto mode: seconds above vehicle_speed_mps needed for the vehicle preset"})
    calibrate_mag: bool = field(default=True, metadata={
        "doc": "hard/soft-iron calibration from the calibration turn at the start"})
    calibration_turn_deg: float = field(default=340.0, metadata={
        "doc": "heading change the calibration window must cover"})
    vehicle_calibration_turn_deg: float = field(default=85.0, metadata={
        "doc": "vehicle: heading change the calibration window must cover (a street corner; hard "
               "iron only below calibration_turn_deg, where the soft iron is unobservable)"})
    vehicle_calibration_settle_s: float = field(default=10.0, metadata={
        "doc": "vehicle: the calibration window goes on this long after the corner (s), so that "
               "the new heading is sampled too"})
    calibration_max_s: float = field(default=300.0, metadata={
        "doc": "longest calibration window searched from the start (s)"})
    calibration_min_s: float = field(default=20.0, metadata={
        "doc": "shortest calibration window (s from the start)"})
    soft_iron: bool = field(default=True, metadata={
        "doc": "also fit the soft iron (regularised towards identity)"})
    vehicle_gps_calibration: bool = field(default=True, metadata={
        "doc": "vehicle: re-fit hard and soft iron on the whole drive with the GPS course as "
               "heading and a first filter pass's tilt, then run the filter again"})
    vehicle_calibration_speed_mps: float = field(default=5.0, metadata={
        "doc": "vehicle GPS calibration: GPS epochs faster than this (m/s) give the course"})
    vehicle_calibration_min_epochs: int = field(default=60, metadata={
        "doc": "vehicle GPS calibration: fewest usable GPS epochs (else the turn fit stands)"})
    pedestrian_tilt_calibration: bool = field(default=True, metadata={
        "doc": "pedestrian: re-fit hard and soft iron on the whole walk from the field's strength "
               "and dip with a first filter pass's tilt (heading-free), kept when the walk then "
               "agrees with the reference field (tilt_calibration_min_gain), and run the "
               "filter again"})
    tilt_calibration_min_gain: float = field(default=0.7, metadata={
        "doc": "pedestrian tilt-aided calibration: kept when it removes at least this fraction "
               "of the walk's share inconsistent with the reference field (real disturbances "
               "stay inconsistent under any calibration)"})
    tilt_calibration_rate_hz: float = field(default=5.0, metadata={
        "doc": "pedestrian tilt-aided calibration: samples per second of the walk fitted"})
    soft_iron_max_deviation: float = field(default=0.3, metadata={
        "doc": "a soft-iron fit whose correction has a singular value outside [1/(1+d), 1+d] "
               "is implausible (a turn that leaves it unobservable): hard iron only"})
    reference_mismatch_fraction: float = field(default=0.1, metadata={
        "doc": "pedestrian: learn magnitude/dip from the data when the calibrated field differs "
               "from the WMM by more than this fraction"})
    single_gyro: bool = field(default=True, metadata={
        "doc": "also run the single-gyro design (/heading/single_gyro)"})
    peers: bool = field(default=True, metadata={
        "doc": "run imufusion and VQF on the same data when installed (/heading/fusion, vqf)"})
    heading_max_rate_hz: float = field(default=200.0, metadata={
        "doc": "headings and Euler angles logged at the IMU rate up to this, decimated above"})
    internals_rate_hz: float = field(default=10.0, metadata={
        "doc": "rate of the filter internals and the 3-D device frame"})
    easr_event_min_s: float = field(default=1.0, metadata={
        "doc": "an EASR threshold crossing is an event when the new state lasts this long (s)"})


# ---------------------------------------------------------------------------------------------
# inputs
# ---------------------------------------------------------------------------------------------
def _interp_rows(t_new, t_old, values):
    out = np.empty((len(t_new), values.shape[1]))
    for k in range(values.shape[1]):
        out[:, k] = np.interp(t_new, t_old, values[:, k], left=np.nan, right=np.nan)
    return out


def imu_frd(block: Block):
    """IMU times (ns and s from the first sample), gyro/accel FRD, field FRD tesla (NaN if none)."""
    imu = block.columns["/imu"]
    t_ns = np.asarray(imu["stamp_ns"], np.int64)
    order = np.argsort(t_ns, kind="stable")
    t_ns = t_ns[order]
    keep = np.concatenate([[True], np.diff(t_ns) > 0])  # one sample per time
    sel = order[keep]
    t_ns = t_ns[keep]
    gyro = fr.flu_to_frd(imu["gyro_radps"][sel])
    accel = fr.flu_to_frd(imu["accel_mps2"][sel])
    t_s = (t_ns - t_ns[0]) / 1e9
    mag = np.full((len(t_ns), 3), np.nan)
    cols = block.columns.get("/imu/mag")
    if cols is not None and len(cols["stamp_ns"]):
        m_ns = np.asarray(cols["stamp_ns"], np.int64)
        m_order = np.argsort(m_ns, kind="stable")
        m_ns = m_ns[m_order]
        field_frd = fr.flu_to_frd(cols["field_T"][m_order])
        if len(m_ns) == len(t_ns) and np.array_equal(m_ns, t_ns):
            mag = field_frd
        else:
            mag = _interp_rows((t_ns - t_ns[0]) / 1e9, (m_ns - t_ns[0]) / 1e9, field_frd)
    return t_ns, t_s, gyro, accel, mag


def first_fix(block: Block):
    fix = block.columns.get("/gps/fix")
    if fix is None or not len(fix["stamp_ns"]):
        return None
    ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"]) & np.isfinite(fix["lon_deg"])
    if not ok.any():
        return None
    i = np.flatnonzero(ok)[0]
    h = fix["height_m"][i]
    return float(fix["lat_deg"][i]), float(fix["lon_deg"][i]), float(h if np.isfinite(h) else 0)


def gps_speed(block: Block):
    """GPS horizontal speed (t_ns, m/s): ``/gps/velocity`` else differenced fixes."""
    vel = block.columns.get("/gps/velocity")
    if vel is not None and len(vel["stamp_ns"]):
        v = vel["vel_enu_mps"]
        return np.asarray(vel["stamp_ns"], np.int64), np.hypot(v[:, 0], v[:, 1])
    fix = block.columns.get("/gps/fix")
    if fix is None or len(fix["stamp_ns"]) < 2:
        return None
    ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"])
    if ok.sum() < 2:
        return None
    t = np.asarray(fix["stamp_ns"][ok], np.int64)
    lat, lon = np.radians(fix["lat_deg"][ok]), np.radians(fix["lon_deg"][ok])
    dn = np.diff(lat) * 6.371e6
    de = np.diff(lon) * 6.371e6 * np.cos(lat[1:])
    dt = np.diff(t) / 1e9
    good = dt > 0
    return t[1:][good], np.hypot(dn, de)[good] / dt[good]


def detect_mode(block: Block, s: AttitudeSettings, t_s, gyro, accel) -> tuple[str, str]:
    """(mode, reason) — never from truth."""
    if s.mode in ("pedestrian", "vehicle"):
        return s.mode, "setting"
    require(s.mode == "auto", f"attitude.mode must be auto, pedestrian or vehicle, got {s.mode!r}")
    sp = gps_speed(block)
    if sp is not None and len(sp[0]) > 2:
        t, speed = sp
        dt = np.diff(t, append=t[-1]) / 1e9
        dt = np.minimum(dt, 2.0 * np.median(dt[:-1]) if len(dt) > 1 else 1.0)
        fast_s = float(np.sum(dt[speed > s.vehicle_speed_mps]))
        mode = "vehicle" if fast_s >= s.vehicle_min_s else "pedestrian"
        return mode, f"GPS speed > {s.vehicle_speed_mps:g} m/s for {fast_s:.0f} s"
    # no GPS: 2 s windows; steps make the specific-force norm vary, a car turns smoothly
    n_win = int(round(2.0 / max(float(np.median(np.diff(t_s))), 1e-3)))
    n = (len(t_s) // n_win) * n_win
    if n < n_win:
        return "pedestrian", "too short to tell"
    fnorm = np.linalg.norm(accel[:n], axis=1).reshape(-1, n_win)
    yaw = np.abs(gyro[:n, 2]).reshape(-1, n_win).mean(axis=1)
    stepping = (fnorm.std(axis=1) > 1.0).mean()
    turning = (yaw > math.radians(5.0)).mean()
    if stepping < 0.05 and turning > 0.02:
        return "vehicle", f"turns without steps ({100 * stepping:.0f} % stepping windows)"
    return "pedestrian", f"{100 * stepping:.0f} % stepping windows"


@dataclass
class Reference:
    declination_deg: float = 0.0
    dip_deg: float = float("nan")
    total_T: float = float("nan")
    source: str = "learnt at start"
    lat_deg: float = float("nan")
    height_m: float = 0.0


def wmm_reference(lat_deg: float, lon_deg: float, height_m: float, t_ns: int) -> Reference:
    """WMM declination, dip (positive down) and total intensity at a site and date
    (:func:`navscope.geomag.wmm_field`, the simulator's model too)."""
    import datetime as dt

    from navscope.geomag import wmm_field

    utc = dt.datetime.fromtimestamp(t_ns / 1e9, dt.UTC)
    r = wmm_field(lat_deg, lon_deg, height_m, utc)
    return Reference(r["declination_deg"], r["dip_deg"], r["total_T"],
                     f"WMM at {lat_deg:.4f}, {lon_deg:.4f} on {utc:%Y-%m-%d}", lat_deg, height_m)


def site_reference(block: Block, s: AttitudeSettings, t0_ns: int) -> Reference:
    """The geomagnetic reference (WMM) at the first receiver fix, else at the first position
    navscope solved from raw measurements (``spp``), else at the configured site."""
    pos = first_fix(block)
    spp = block.products.get("spp")
    if pos is None and spp is not None and np.any(spp.valid):
        i = int(np.flatnonzero(spp.valid)[0])
        pos = (float(spp.lat_deg[i]), float(spp.lon_deg[i]), float(spp.height_m[i]))
    if pos is None and np.isfinite(s.latitude_deg) and np.isfinite(s.longitude_deg):
        pos = (s.latitude_deg, s.longitude_deg, s.height_m if np.isfinite(s.height_m) else 0.0)
    if pos is None:
        return Reference()
    return wmm_reference(*pos, t0_ns)


# ---------------------------------------------------------------------------------------------
# magnetometer calibration
# ---------------------------------------------------------------------------------------------
@dataclass
class MagCalibration:
    hard_iron_frd_T: np.ndarray = field(default_factory=lambda: np.zeros(3))
    soft_iron_correction: np.ndarray = field(default_factory=lambda: np.eye(3))
    window_s: tuple[float, float] = (0.0, 0.0)
    residual_rms_T: float = float("nan")
    calibrated: bool = False
    note: str = ""

    def apply(self, mag_frd_T):
        return (mag_frd_T - self.hard_iron_frd_T) @ self.soft_iron_correction.T


def _rough_attitude(t_s, gyro, accel, end):
    """Levelled start (heading 0) + strapdown with the rest bias; (quats, bias or None)."""
    sb = estimate_static_gyro_bias(t_s[:end], gyro[:end], accel[:end])
    if sb is not None:
        rest = t_s <= sb.rest_end_s
        q0 = initial_attitude_quat(accel[rest].mean(axis=0))
        bias = sb.gyro_bias_frd_radps
    else:
        q0 = initial_attitude_quat(accel[: max(2, int(np.searchsorted(t_s, 1.0)))].mean(axis=0))
        bias = np.zeros(3)
    return integrate_gyro(t_s[:end], gyro[:end], q0, bias), sb


def implausible_soft_iron(correction, s: AttitudeSettings) -> str:
    """Why a soft-iron correction is implausible (a singular value outside
    [1/(1+d), 1+d], d = ``soft_iron_max_deviation``: a fit the data left unobserved), else ""."""
    sv = np.linalg.svd(correction, compute_uv=False)
    lim = 1.0 + s.soft_iron_max_deviation
    if sv.max() > lim or sv.min() < 1.0 / lim:
        return f"singular values {sv.min():.2f}–{sv.max():.2f}"
    return ""


def calibrate_mag(t_s, gyro, accel, mag, ref: Reference, s: AttitudeSettings,
                  mode: str = "pedestrian") -> MagCalibration:
    """Attitude-aided hard/soft-iron fit on the calibration turn at the start (module doc); a
    vehicle needs only ``vehicle_calibration_turn_deg`` (two headings observe the hard iron when
    the field's dip and magnitude are known, eq. 4.7 generalised) and then fits hard iron only."""
    if not s.calibrate_mag:
        return MagCalibration(note="calibration off")
    if not np.isfinite(mag).all(axis=1).any():
        return MagCalibration(note="no magnetometer")
    end = int(np.searchsorted(t_s, t_s[0] + s.calibration_max_s))
    end = max(end, 2)
    q, _ = _rough_attitude(t_s, gyro, accel, end)
    yaw = np.unwrap(np.radians(fr.device_heading_deg(q, s.easr_threshold_deg)))
    span = np.maximum.accumulate(yaw) - np.minimum.accumulate(yaw)
    turn_deg = s.vehicle_calibration_turn_deg if mode == "vehicle" else s.calibration_turn_deg
    covered = np.flatnonzero(np.degrees(span) >= turn_deg)
    if not covered.size:
        return MagCalibration(note=f"no {turn_deg:.0f}° turn within "
                                   f"{s.calibration_max_s:.0f} s: magnetometer not calibrated")
    k_first = int(covered[0]) + 1
    if mode == "vehicle":  # keep driving after the corner: both headings well sampled
        k_first = int(np.searchsorted(t_s, t_s[k_first - 1] + s.vehicle_calibration_settle_s))
    k_end = max(k_first, int(np.searchsorted(t_s, t_s[0] + s.calibration_min_s)))
    k_end = min(k_end, end)
    soft = s.soft_iron and np.degrees(span[k_end - 1]) >= s.calibration_turn_deg
    ok = np.isfinite(mag[:k_end]).all(axis=1)
    total = ref.total_T if np.isfinite(ref.total_T) else float(np.median(
        np.linalg.norm(mag[:k_end][ok] - mag[:k_end][ok].mean(axis=0), axis=1)))
    dip = ref.dip_deg if np.isfinite(ref.dip_deg) else 60.0
    fallback = ""
    try:
        cal = fit_hard_iron_with_attitude(mag[:k_end][ok], q[:k_end][ok], total, dip,
                                          soft_iron=soft)
        why = implausible_soft_iron(cal.soft_iron_correction, s) if soft else ""
        if why:
            fallback = f"; soft-iron fit implausible ({why}): hard iron only"
            cal = fit_hard_iron_with_attitude(mag[:k_end][ok], q[:k_end][ok], total, dip)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return MagCalibration(note=f"calibration failed: {exc}")
    out = MagCalibration(np.asarray(cal.hard_iron_frd_T), np.asarray(cal.soft_iron_correction),
                         (float(t_s[0]), float(t_s[k_end - 1])))
    norm = np.linalg.norm(out.apply(mag[:k_end][ok]), axis=1)
    out.residual_rms_T = float(np.std(norm))
    out.calibrated = True
    out.note = (f"magnetometer calibrated on the first {t_s[k_end - 1] - t_s[0]:.0f} s "
                f"(calibrated field norm spread {100 * np.std(norm) / np.median(norm):.1f} %)"
                + ("" if soft or not s.soft_iron else "; hard iron only (turn < "
                   f"{s.calibration_turn_deg:.0f}°)") + fallback)
    return out


FIRST_PASS_RATE_HZ = 25.0
"""Rate of the vehicle's first filter pass (a car's attitude changes slowly; 4× cheaper)."""


def _first_pass_tilt(t_s, gyro, accel, mag, settings: af.Settings) -> np.ndarray:
    """The filter's IKF attitude (N, 4) on the sensors averaged down to ``FIRST_PASS_RATE_HZ``,
    held over each averaging block (only its tilt is used)."""
    step = _decimation(t_s, FIRST_PASS_RATE_HZ)
    n = (len(t_s) // step) * step
    if step == 1 or n < 4 * step:
        return af.run_attitude_filter(t_s, gyro, accel, mag, settings).ikf_quat_wxyz

    def down(x):
        return x[:n].reshape(-1, step, *x.shape[1:]).mean(axis=1)

    q = af.run_attitude_filter(down(t_s), down(gyro), down(accel), down(mag),
                               settings).ikf_quat_wxyz
    return np.concatenate([np.repeat(q, step, axis=0), np.repeat(q[-1:], len(t_s) - n, axis=0)])


TILT_FIT_MAX_SAMPLES = 6000
"""Most samples the tilt-aided fit uses (spread evenly; 20 min at 5 Hz): its cost stays bounded
on long walks."""


def _consistent_share(mag_cal, quat_wxyz, total_T, dip_deg, settings: af.Settings) -> float:
    """Share of samples whose calibrated field agrees with the reference within the interference
    detector's tolerances (magnitude ratio, dip with the attitude ``quat_wxyz``)."""
    ok = np.isfinite(mag_cal).all(axis=1) & np.isfinite(quat_wxyz).all(axis=1)
    norm = np.linalg.norm(mag_cal[ok], axis=1)
    dip = np.degrees(field_dip_rad(mag_cal[ok], quat_wxyz[ok]))
    good = ((np.abs(norm / total_T - 1.0) <= settings.interference_ratio_tol)
            & (np.abs(dip - dip_deg) <= settings.interference_dip_tol_deg))
    return float(good.mean()) if good.size else 0.0


def tilt_calibration(t_s, mag, tilt_quat_wxyz, cal: MagCalibration, total_T: float,
                     dip_deg: float, s: AttitudeSettings, settings: af.Settings
                     ) -> MagCalibration:
    """Pedestrian: hard + soft iron over the whole walk from the field's strength and dip with a
    first pass's tilt (:func:`estimators.attitude.magcal.fit_iron_with_tilt`, prior: ``cal``).
    The calibration turn at the start sees one pose (a phone held level in the hand): its fit
    leaves the soft iron unobserved, and every later pose (pocket, ear) then showed the field
    3–6 % off and was flagged as interference. Kept (``calibrated``) only when it is plausible
    and it removes at least ``tilt_calibration_min_gain`` of the share of the walk inconsistent
    with the reference field (the interference detector's tolerances; hand-held walks: 16–93 %
    consistent → 98–100 %). A thigh pocket's swing and turns leave the fit ill-posed and a walk
    with real disturbances stays inconsistent: there the fit gained less (80–93 % → 87–93 % on
    pocket and indoor walks, heading slightly worse) and the turn fit stands; the note says why."""
    step = max(_decimation(t_s, s.tilt_calibration_rate_hz),
               -(-len(t_s) // TILT_FIT_MAX_SAMPLES))
    q = tilt_quat_wxyz[::step]
    m = mag[::step]
    down = fr.quat_rotate(fr.quat_conjugate(q), np.tile([0.0, 0.0, 1.0], (len(q), 1)))
    try:
        fit = fit_iron_with_tilt(m, down, total_T, dip_deg, cal.hard_iron_frd_T,
                                 cal.soft_iron_correction)
    except ValueError as exc:
        return MagCalibration(note=f"tilt-aided calibration failed ({exc}): the turn fit stands")
    why = implausible_soft_iron(fit.soft_iron_correction, s)
    if why:
        return MagCalibration(note=f"tilt-aided calibration implausible (soft-iron {why}): "
                                   "the turn fit stands")
    new = MagCalibration(np.asarray(fit.hard_iron_frd_T), np.asarray(fit.soft_iron_correction),
                         (float(t_s[0]), float(t_s[-1])), fit.residual_rms_T)
    before = _consistent_share(cal.apply(m), q, total_T, dip_deg, settings)
    after = _consistent_share(new.apply(m), q, total_T, dip_deg, settings)
    if (1.0 - after) > (1.0 - s.tilt_calibration_min_gain) * (1.0 - before):
        return MagCalibration(note=f"tilt-aided calibration not better enough (field consistent "
                                   f"with the reference on {100 * after:.0f} % of the walk, "
                                   f"{100 * before:.0f} % before): the turn fit stands")
    new.calibrated = True
    new.note = (f"magnetometer re-calibrated on the whole walk from the field's strength and dip "
                f"(tilt-aided): field consistent with the reference on {100 * before:.0f} → "
                f"{100 * after:.0f} % of the walk")
    return new


# fits of the course calibration before the last, outliers dropped after each. Also rejecting
# on the calibrated field's strength and dip (dashboard fields) was tried: better on seeds 6
# and 12 (1.57, 2.12° against 2.98, 3.08°), but it dropped whole heading sectors on seed 3
# (10.1° against 1.98°)
COURSE_FIT_PASSES = 4


def gps_course_calibration(block: Block, t_ns, mag, tilt_quat_wxyz, ref: Reference,
                           s: AttitudeSettings) -> MagCalibration:
    """Vehicle: hard/soft iron from every GPS epoch faster than ``vehicle_calibration_speed_mps``
    over the whole drive, the attitude of each epoch being ``tilt_quat_wxyz`` (a first filter
    pass; only its tilt matters) turned to the GPS course over ground
    (:func:`estimators.attitude.magcal.fit_hard_iron_with_attitude`). A constant IMU-to-car
    azimuth only rotates the fitted field (absorbed). Unlike the turn at the start, the course
    neither drifts nor needs a full circle, and the whole drive covers every heading; epochs whose
    residual exceeds 3× the median (dashboard fields, GPS course errors) are dropped and the fit
    repeated. Not ``calibrated`` (its note says why) when it cannot be done: the turn fit stands."""
    vel = block.columns.get("/gps/velocity")
    if vel is None or not len(vel["stamp_ns"]):
        return MagCalibration(note="no GPS velocity for the course calibration: the turn fit "
                                   "stands")
    tv = np.asarray(vel["stamp_ns"], np.int64)
    v = np.asarray(vel["vel_enu_mps"], float)
    fast = np.isfinite(v[:, :2]).all(axis=1) & (np.hypot(v[:, 0], v[:, 1])
                                                 > s.vehicle_calibration_speed_mps)
    fast &= (tv >= t_ns[0]) & (tv <= t_ns[-1])
    k = np.clip(np.searchsorted(t_ns, tv[fast]), 0, len(t_ns) - 1)
    course = np.arctan2(v[fast, 0], v[fast, 1])  # from north, east positive (ENU → NED)
    q = tilt_quat_wxyz[k]
    m = mag[k]
    ok = np.isfinite(q).all(axis=1) & np.isfinite(m).all(axis=1)
    q, m, course = q[ok], m[ok], course[ok]
    if len(m) < s.vehicle_calibration_min_epochs:
        return MagCalibration(note=f"{len(m)} GPS epochs above "
                                   f"{s.vehicle_calibration_speed_mps:g} m/s, fewer than "
                                   f"{s.vehicle_calibration_min_epochs}: the turn fit stands")
    yaw = np.radians(fr.device_heading_deg(q, s.easr_threshold_deg))
    q = _yaw_rotate(q, course - yaw)
    total = ref.total_T if np.isfinite(ref.total_T) else float(np.median(np.linalg.norm(m, axis=1)))
    dip = ref.dip_deg if np.isfinite(ref.dip_deg) else 60.0
    keep = np.ones(len(m), bool)
    try:
        for last in [False] * COURSE_FIT_PASSES + [True]:
            cal = fit_hard_iron_with_attitude(m[keep], q[keep], total, dip, soft_iron=s.soft_iron,
                                              scale_free=True, level=True)
            c = MagCalibration(np.asarray(cal.hard_iron_frd_T),
                               np.asarray(cal.soft_iron_correction))
            m_ned = fr.quat_rotate(q, c.apply(m))
            az = np.arctan2(m_ned[:, 1], m_ned[:, 0])
            err = np.abs(np.angle(np.exp(1j * (az - np.median(az[keep])))))
            if not last:  # the fit and the figures below use the same epochs
                keep = err <= max(3.0 * np.median(err[keep]), math.radians(1.0))
    except (np.linalg.LinAlgError, ValueError) as exc:
        return MagCalibration(note=f"GPS course calibration failed ({exc}): the turn fit stands")
    why = implausible_soft_iron(c.soft_iron_correction, s)
    if why:
        return MagCalibration(note=f"GPS course calibration implausible (soft-iron {why}): the "
                                   "turn fit stands")
    t_used = (t_ns[k[ok]] - t_ns[0]) / 1e9
    c.window_s = (float(t_used[0]), float(t_used[-1]))
    norm = np.linalg.norm(c.apply(m[keep]), axis=1)
    c.residual_rms_T = float(np.std(norm))
    c.calibrated = True
    c.note = (f"magnetometer calibrated on the GPS course of {int(keep.sum())} of "
              f"{len(m)} GPS epochs above {s.vehicle_calibration_speed_mps:g} m/s "
              f"(course residual RMS {np.degrees(np.sqrt(np.mean(err[keep] ** 2))):.1f}°)")
    return c


def reference_mismatch(ref: Reference, learnt_total_T: float, learnt_dip_deg: float,
                       s: AttitudeSettings) -> bool:
    """The calibrated field disagrees with the reference (none, magnitude off by more than
    ``reference_mismatch_fraction``, or dip by more than 10°): the learnt one is used instead."""
    return (not np.isfinite(ref.total_T)
            or abs(learnt_total_T / ref.total_T - 1.0) > s.reference_mismatch_fraction
            or abs(learnt_dip_deg - ref.dip_deg) > 10.0)


def learnt_field(mag_cal, quat_wxyz):
    """Median total intensity (T) and dip (deg) of the calibrated field with an attitude."""
    ok = np.isfinite(mag_cal).all(axis=1) & np.isfinite(quat_wxyz).all(axis=1)
    m_ned = fr.quat_rotate(quat_wxyz[ok], mag_cal[ok])
    dip = np.degrees(np.arctan2(m_ned[:, 2], np.hypot(m_ned[:, 0], m_ned[:, 1])))
    return float(np.median(np.linalg.norm(mag_cal[ok], axis=1))), float(np.median(dip))


def learnt_reference(t_s, gyro, accel, mag_cal, window_s, s: AttitudeSettings):
    """Median total intensity (T) and dip (deg) of the calibrated field over a window, with the
    levelled strapdown attitude (tilt only matters)."""
    end = max(2, int(np.searchsorted(t_s, window_s[1], side="right")))
    q, _ = _rough_attitude(t_s, gyro, accel, end)
    return learnt_field(mag_cal[:end], q)


# ---------------------------------------------------------------------------------------------
# peers (optional extra: pip install navscope[compare])
# ---------------------------------------------------------------------------------------------
def run_fusion(t_s, gyro, accel, mag_cal, gravity) -> np.ndarray | None:
    """x-io imufusion, NED convention, magnetic rejection on; FRD inputs (accelerometer as
    gravity in g: −f/g, what the NED convention expects: a level device at rest gives +1 g on z),
    gyro °/s, field µT. Returns body FRD → NED quaternions (magnetic north).

    ``rejection_timeout`` is in *seconds* in imufusion ≥ 1.3 (the settings carry the sample rate;
    older releases counted samples): ``5 * rate`` let it ignore the accelerometer and the
    magnetometer for up to 500 s, i.e. run on the gyro alone (80–90° heading errors)."""
    try:
        import imufusion
    except ImportError:
        return None
    rate = 1.0 / max(float(np.median(np.diff(t_s))), 1e-4)
    ahrs = imufusion.Ahrs()
    ahrs.set_settings(imufusion.AhrsSettings(
        sample_rate=rate, convention=imufusion.CONVENTION_NED, gain=0.5, gyroscope_range=2000.0,
        acceleration_rejection=10.0, magnetic_rejection=10.0, rejection_timeout=5.0))
    gyro_dps = np.degrees(gyro)
    acc_g = -accel / gravity
    mag_ut = np.nan_to_num(mag_cal * 1e6)
    n = len(t_s)
    q = np.empty((n, 4))
    update, get = ahrs.update, ahrs.get_quaternion
    for k in range(n):
        update(gyro_dps[k], acc_g[k], mag_ut[k])
        q[k] = get()
    return q


def run_vqf(t_s, gyro, accel, mag_cal) -> np.ndarray | None:
    """VQF (C++ batch), ENU earth frame, specific force as is; returns FRD → NED quaternions."""
    try:
        from vqf import VQF
    except ImportError:
        return None
    ts = max(float(np.median(np.diff(t_s))), 1e-4)
    out = VQF(ts).updateBatch(np.ascontiguousarray(gyro), np.ascontiguousarray(accel),
                              np.ascontiguousarray(np.nan_to_num(mag_cal * 1e6)))
    return fr.quat_multiply(Q_NED_FROM_ENU, out["quat9D"])


def _yaw_rotate(q_wxyz, angle_rad):
    """``qz(angle) ∘ q``: the same attitude rotated about NED down (heading + angle)."""
    half = 0.5 * np.asarray(angle_rad)
    qz = np.stack([np.cos(half), 0 * half, 0 * half, np.sin(half)], axis=-1)
    return fr.quat_multiply(qz, q_wxyz)


# ---------------------------------------------------------------------------------------------
# the estimate
# ---------------------------------------------------------------------------------------------
@dataclass
class SingleGyroSummary:
    """What is kept of the single-gyro run (its full result would double the stage's memory)."""

    quat_wxyz: np.ndarray  # (N, 4) body FRD -> NED
    heading_deg: np.ndarray  # (N,) device heading (EASR), deg
    init_index: int
    static_gyro_bias_frd_radps: np.ndarray  # (3,)


def vertical_axis_frame(accel_frd_mps2) -> np.ndarray:
    """Proper rotation ``P`` (device FRD → single-gyro frame, ``v' = P v``): the cyclic axis
    permutation that brings the device axis closest to the vertical (largest median |specific
    force|) onto z (up or down). The single-gyro design (§4.3.3) keeps the z gyro only, and a
    device on a belt may hold any of its axes vertical."""
    f = np.nanmedian(np.asarray(accel_frd_mps2, float), axis=0)
    k = int(np.argmax(np.abs(f)))
    return np.eye(3)[[(k + 1) % 3, (k + 2) % 3, k]]


def run_single_gyro(t_s, gyro, accel, mag, settings: af.Settings) -> SingleGyroSummary:
    """The single-gyro filter on the near-vertical gyro axis (:func:`vertical_axis_frame`):
    inputs and magnetometer calibration rotated into that frame, the other two gyros dropped,
    the attitude rotated back to the device frame."""
    P = vertical_axis_frame(accel)
    g1 = gyro @ P.T
    g1[:, :2] = 0.0
    soft = np.asarray(settings.mag_soft_iron_correction, float).reshape(3, 3)
    rotated = dataclasses.replace(
        settings, single_gyro=True,
        mag_hard_iron_frd_T=tuple(P @ np.asarray(settings.mag_hard_iron_frd_T, float)),
        mag_soft_iron_correction=tuple((P @ soft @ P.T).ravel()))
    r = af.run_attitude_filter(t_s, g1, accel @ P.T, mag @ P.T, rotated)
    q = fr.quat_multiply(r.quat_wxyz, fr.rotmat_to_quat(P))
    heading = np.full(len(q), np.nan)
    ok = np.isfinite(q).all(axis=1)
    heading[ok] = fr.device_heading_deg(q[ok], settings.easr_threshold_deg)
    return SingleGyroSummary(q, heading, r.init_index, P.T @ r.static_gyro_bias_frd_radps)


@dataclass
class AttitudeEstimate:
    """Everything the stage computed (also what the benchmarks score)."""

    t_ns: np.ndarray
    t_s: np.ndarray
    mode: str
    mode_reason: str
    reference: Reference
    calibration: MagCalibration
    result: af.AttitudeResult
    settings: af.Settings
    heading_deg: dict  # source -> (N,) device heading deg [-180, 180), NaN before init
    quat_wxyz: dict  # source -> (N, 4) body FRD -> NED (where the source has an attitude)
    single_gyro_result: SingleGyroSummary | None = None
    notes: list = field(default_factory=list)


SYNTHETIC_FIELD_T, SYNTHETIC_DIP_DEG = 50e-6, 60.0
SYNTHETIC_FIELD_NED_T = SYNTHETIC_FIELD_T * np.array(
    [math.cos(math.radians(SYNTHETIC_DIP_DEG)), 0.0, math.sin(math.radians(SYNTHETIC_DIP_DEG))])
"""The field (T, NED, heading 0) a filter without a magnetometer initialises on."""


def _synthetic_init_field(t_s, gyro, accel, settings: af.Settings):
    """No magnetometer: a field consistent with heading 0 during the init window only (the filter
    needs one to initialise), NaN afterwards — the heading is then relative to the start."""
    end = int(np.searchsorted(t_s, t_s[0] + settings.init_window_s, side="left")) + 1
    q, _ = _rough_attitude(t_s, gyro, accel, min(end, len(t_s)))
    mag = np.full((len(t_s), 3), np.nan)
    mag[: len(q)] = fr.quat_rotate(fr.quat_conjugate(q),
                                   np.tile(SYNTHETIC_FIELD_NED_T, (len(q), 1)))
    return mag, SYNTHETIC_FIELD_T, SYNTHETIC_DIP_DEG


def estimate(block: Block, s: AttitudeSettings) -> AttitudeEstimate:
    t_ns, t_s, gyro, accel, mag = imu_frd(block)
    mode, reason = detect_mode(block, s, t_s, gyro, accel)
    ref = site_reference(block, s, int(t_ns[0]))
    notes = []
    has_mag = bool(np.isfinite(mag).all(axis=1).any())
    cal = calibrate_mag(t_s, gyro, accel, mag, ref, s, mode) if has_mag else MagCalibration(
        note="no magnetometer")
    notes.append(cal.note)
    mag_cal = cal.apply(mag)
    total, dip = ref.total_T, ref.dip_deg
    if has_mag and cal.calibrated:
        learnt_total, learnt_dip = learnt_reference(t_s, gyro, accel, mag_cal, cal.window_s, s)
        if mode == "vehicle" or reference_mismatch(ref, learnt_total, learnt_dip, s):
            notes.append(f"reference field learnt from the calibration window: "
                         f"{learnt_total * 1e9:.0f} nT, dip {learnt_dip:.1f}° "
                         f"(WMM: {total * 1e9:.0f} nT, dip {dip:.1f}°)")
            total, dip = learnt_total, learnt_dip
    lat = math.radians(ref.lat_deg) if np.isfinite(ref.lat_deg) else math.radians(45.0)
    gravity = float(normal_gravity_mps2(lat, ref.height_m))
    make = af.vehicle_settings if mode == "vehicle" else af.Settings
    kwargs = dict(easr_threshold_deg=s.easr_threshold_deg, gravity_mps2=gravity,
                  declination_deg=ref.declination_deg,
                  reference_field_T=float(total), reference_dip_deg=float(dip),
                  mag_hard_iron_frd_T=tuple(cal.hard_iron_frd_T),
                  mag_soft_iron_correction=tuple(cal.soft_iron_correction.ravel()))
    mag_in = mag
    if not has_mag:
        mag_in, total_syn, dip_syn = _synthetic_init_field(t_s, gyro, accel, af.Settings())
        kwargs.update(reference_field_T=total_syn, reference_dip_deg=dip_syn,
                      declination_deg=0.0)
    settings = make(**kwargs)
    if mode == "vehicle" and has_mag and s.vehicle_gps_calibration:
        tilt_q = _first_pass_tilt(t_s, gyro, accel, mag_in, settings)
        gcal = gps_course_calibration(block, t_ns, mag, tilt_q, ref, s)
        notes.append(gcal.note)
        if gcal.calibrated:
            cal = gcal
            mag_cal = cal.apply(mag)
            learnt = learnt_field(mag_cal, tilt_q)
            notes.append(f"reference field learnt from the drive: {learnt[0] * 1e9:.0f} nT, "
                         f"dip {learnt[1]:.1f}°")
            kwargs.update(reference_field_T=learnt[0], reference_dip_deg=learnt[1],
                          mag_hard_iron_frd_T=tuple(cal.hard_iron_frd_T),
                          mag_soft_iron_correction=tuple(cal.soft_iron_correction.ravel()))
            settings = make(**kwargs)
    if (mode == "pedestrian" and has_mag and s.pedestrian_tilt_calibration
            and np.isfinite(total) and np.isfinite(dip)):
        tilt_q = _first_pass_tilt(t_s, gyro, accel, mag_in, settings)
        tcal = tilt_calibration(t_s, mag, tilt_q, cal, float(total), float(dip), s, settings)
        notes.append(tcal.note)
        if tcal.calibrated:
            cal = tcal
            mag_cal = cal.apply(mag)
            kwargs.update(mag_hard_iron_frd_T=tuple(cal.hard_iron_frd_T),
                          mag_soft_iron_correction=tuple(cal.soft_iron_correction.ravel()))
            settings = make(**kwargs)
    # the compiled filters release the GIL: the single-gyro filter and the peers run beside
    # the main filter (2 cores)
    with ThreadPoolExecutor(2) as pool:
        sg_future = peers_future = None
        if s.single_gyro and has_mag:
            sg_future = pool.submit(run_single_gyro, t_s, gyro, accel, mag_in, settings)
        if s.peers and has_mag:
            peers_future = pool.submit(lambda: {
                "fusion": run_fusion(t_s, gyro, accel, mag_cal, gravity),
                "vqf": run_vqf(t_s, gyro, accel, mag_cal)})
        res = af.run_attitude_filter(t_s, gyro, accel, mag_in, settings)
        sg = sg_future.result() if sg_future is not None else None
        peers = peers_future.result() if peers_future is not None else {}
        sg_future = peers_future = None  # a finished future holds its result
    th = s.easr_threshold_deg
    heading, quats = {}, {}
    quats["filter"] = res.quat_wxyz
    quats["ikf"] = res.ikf_quat_wxyz
    quats["gyro"] = af.gyro_only_quat(t_s, gyro, res, accel)
    if has_mag:
        # the magnetic heading as an attitude: the IKF attitude turned about the vertical so
        # that the field lies in magnetic north (+ declination) — same EASR heading function
        m_ned = fr.quat_rotate(res.ikf_quat_wxyz, mag_cal)
        azimuth = np.arctan2(m_ned[:, 1], m_ned[:, 0])
        quats["mag"] = _yaw_rotate(res.ikf_quat_wxyz, math.radians(ref.declination_deg) - azimuth)
    if sg is not None:
        quats["single_gyro"] = sg.quat_wxyz
    decl = math.radians(ref.declination_deg)
    for name, q_peer in peers.items():
        if q_peer is not None:
            quats[name] = _yaw_rotate(q_peer, decl)  # magnetic → true north
    for name, q in quats.items():
        h = np.full(len(t_s), np.nan)
        ok = np.isfinite(q).all(axis=1)
        if ok.any():
            h[ok] = fr.device_heading_deg(q[ok], th)
        heading[name] = h
    return AttitudeEstimate(t_ns, t_s, mode, reason, ref, cal, res, settings, heading, quats, sg,
                            [n for n in notes if n])


# ---------------------------------------------------------------------------------------------
# the stage
# ---------------------------------------------------------------------------------------------
def _decimation(t_s, max_rate_hz: float) -> int:
    rate = 1.0 / max(float(np.median(np.diff(t_s))), 1e-6) if len(t_s) > 1 else 1.0
    return max(1, int(math.ceil(rate / max_rate_hz - 1e-9)))


def _any_per(flags: np.ndarray, step: int) -> np.ndarray:
    n = (len(flags) // step) * step
    head = flags[:n].reshape(-1, step).any(axis=1)
    return np.concatenate([head, [flags[n:].any()]]) if n < len(flags) else head


def _debounced_changes(t_s, flags, min_s):
    """Indices where ``flags`` changes to a state that then lasts ≥ ``min_s``."""
    f = flags.astype(np.int8)
    edges = np.flatnonzero(np.diff(f)) + 1
    if not edges.size:
        return []
    bounds = np.concatenate([edges, [len(f)]])
    out, state = [], bool(f[0])
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        t_end = t_s[b] if b < len(t_s) else t_s[-1]
        if t_end - t_s[a] >= min_s and bool(f[a]) != state:
            out.append(int(a))
            state = bool(f[a])
    return out


class AttitudeStage:
    """Drift-free attitude filter: ``/heading/<source>``, ``/attitude/*``, ``/world/device``."""

    name = "attitude"
    after = ("spp",)  # stages whose products it reads
    Settings = AttitudeSettings

    @staticmethod
    def after_for(block: Block) -> tuple[str, ...]:
        """The SPP position is only read for the WMM site when the receiver has no fix."""
        return () if first_fix(block) is not None else ("spp",)

    def __init__(self, settings: AttitudeSettings):
        self.settings = settings

    def wants(self, block: Block) -> bool:
        imu = block.columns.get("/imu")
        return imu is not None and len(imu["stamp_ns"]) > 2

    def process(self, block: Block, sink) -> None:
        s = self.settings
        imu_t = block.columns["/imu"]["stamp_ns"]
        if (imu_t.max() - imu_t.min()) / 1e9 < af.Settings().init_window_s + 0.1:
            block.products["events"].add(int(imu_t.min()), "attitude: recording too short "
                                         "to initialise the filter", "INFO")
            return
        est = estimate(block, s)
        events = block.products["events"]
        res, t_ns, t_s = est.result, est.t_ns, est.t_s
        t_init = int(t_ns[res.init_index])
        # one line per time: the .rrd keeps one TextLog row per timestamp and entity
        events.add(t_ns[0], "; ".join([f"attitude: {est.mode} mode ({est.mode_reason}), "
                                       f"reference {est.reference.source}"] + est.notes), "INFO")
        events.add(t_init, "attitude: initialised "
                   f"({'at rest' if res.static_init else 'in motion'})", "INFO")
        # headings
        step = _decimation(t_s, s.heading_max_rate_hz)
        for name in HEADING_SOURCES:
            h = est.heading_deg.get(name)
            if h is None:
                continue
            ok = np.isfinite(h[::step])
            sink.scalars(f"/heading/{name}", *break_wraps(t_ns[::step][ok], h[::step][ok]))
        # Euler angles of the filter attitude, raw and EASR
        q = est.quat_wxyz["filter"][::step]
        ok = np.isfinite(q).all(axis=1)
        tq = t_ns[::step][ok]
        raw = np.degrees(np.column_stack(fr.quat_to_euler_zyx(q[ok])))
        easr = fr.easr_euler(q[ok], s.easr_threshold_deg)
        easr_deg = np.degrees(np.column_stack([easr.roll_rad, easr.pitch_rad, easr.heading_rad]))
        names = ["roll", "pitch", "yaw"]
        sink.scalars("/attitude/euler_raw", tq, raw, names)
        sink.scalars("/attitude/euler_easr", tq, easr_deg, names)
        # events: EASR crossings, interference intervals
        active = res.easr_active
        for k in _debounced_changes(t_s, active, s.easr_event_min_s):
            events.add(t_ns[k], "attitude: EASR " + ("active (|pitch| > "
                       f"{s.easr_threshold_deg:g}°)" if active[k] else "inactive"), "INFO")
        interf = res.interference_detected
        intervals = flags_to_intervals(t_s, interf)
        for a, b in intervals:
            ka, kb = np.searchsorted(t_s, a), np.searchsorted(t_s, b)
            events.add(t_ns[ka], "magnetic interference start (field magnitude/dip)", "INFO")
            events.add(t_ns[kb], f"magnetic interference end ({b - a:.1f} s)", "INFO")
        # internals
        istep = _decimation(t_s, s.internals_rate_hz)
        ti = t_ns[::istep]
        sink.scalars("/attitude/filter/heading_sigma_deg", ti, res.heading_sigma_deg[::istep])
        sink.scalars("/attitude/filter/tilt_sigma_deg", ti, res.tilt_sigma_deg[::istep])
        sink.scalars("/attitude/filter/gyro_bias_dps", ti,
                     np.degrees(res.gyro_bias_frd_radps[::istep]), ["x", "y", "z"])
        sink.scalars("/attitude/filter/ikf_heading_bias_rate_dps", ti,
                     res.ikf_heading_bias_rate_degps[::istep])
        sink.scalars("/attitude/filter/mag_perturbation_deg", ti,
                     res.mag_perturbation_deg[::istep])
        sink.scalars("/attitude/filter/field_ratio", ti, res.field_ratio[::istep])
        sink.scalars("/attitude/filter/dip_deg", ti, res.dip_deg[::istep])
        for flag in ("mag_trusted", "interference_detected", "easr_active", "at_rest"):
            sink.scalars(f"/attitude/filter/{flag}", ti[: len(_any_per(getattr(res, flag), istep))],
                         _any_per(getattr(res, flag), istep).astype(float))
        self._log_device(block, sink, t_ns[::istep], est.quat_wxyz["filter"][::istep])
        block.products["attitude"] = {
            "t_ns": t_ns,
            "heading_deg": est.heading_deg["filter"],
            "heading_sigma_deg": res.heading_sigma_deg,
            "quat_wxyz_frd2ned": np.ascontiguousarray(res.quat_wxyz),  # not a view of res
            "mag_trusted": res.mag_trusted,
            "interference": interf,
            "easr_active": res.easr_active,
            "mode": est.mode,
            "easr_threshold_deg": s.easr_threshold_deg,
            "init_index": res.init_index,
            "sources": est.heading_deg,
            "interference_intervals_ns": [(int(t_ns[np.searchsorted(t_s, a)]),
                                           int(t_ns[np.searchsorted(t_s, b)]))
                                          for a, b in intervals],
        }

    @staticmethod
    def _log_device(block: Block, sink, t_ns, q_frd2ned) -> None:
        """``/world/device``: Transform3D (device FLU axes → local ENU) at the GPS position when
        there is one, with a static axis triad (x red, y green, z blue, 1 m)."""
        import rerun as rr

        ok = np.isfinite(q_frd2ned).all(axis=1)
        if not ok.any():
            return
        t_ns, q = t_ns[ok], q_frd2ned[ok]
        q_flu2enu = fr.quat_multiply(fr.quat_multiply(fr.quat_conjugate(Q_NED_FROM_ENU), q),
                                     Q_FRD_FROM_FLU)
        translation = np.zeros((len(t_ns), 3))
        fix = block.columns.get("/gps/fix")
        if fix is not None and len(fix["stamp_ns"]):
            from navscope.stages.basic import origin_of, to_enu

            good = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"])
            if good.sum() > 1 and origin_of(block) is not None:
                enu = to_enu(block, fix["lat_deg"][good], fix["lon_deg"][good],
                             fix["height_m"][good])
                translation = _interp_rows(t_ns.astype(float), fix["stamp_ns"][good].astype(
                    float), enu)
                translation = np.nan_to_num(translation)
        xyzw = np.column_stack([q_flu2enu[:, 1:], q_flu2enu[:, :1]])
        sink.static("/world/device/axes", rr.Arrows3D(
            vectors=[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]],
            colors=[[230, 60, 60], [60, 200, 60], [60, 90, 230]]))
        sink.transforms("/world/device", t_ns, translation, xyzw)

    def finish(self, sink) -> None:
        pass
