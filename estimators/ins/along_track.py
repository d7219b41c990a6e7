"""The thesis's simplified along-track INS for a land vehicle (thesis §6.2, eq. 6.7–6.10,
THESIS_NOTES §5.2) and the IMU-to-car misalignment estimate.

Public API::

    car_axis_frd(azimuth_rad, elevation_rad) -> (3,)
    along_track_inputs(quat_wxyz_frd2ned, accel_frd_mps2, gravity_mps2, car_axis)
        -> AlongTrackInputs
    integrate_along_track(t_s, accel_along_mps2, pitch_rad, heading_rad, speed0_mps=0,
                          pos0_ned_m=0) -> (speed_mps (N,), pos_ned_m (N, 3))
    MisalignmentEstimator().update(quat_wxyz_frd2ned, vel_ned_mps, yaw_rate_radps)
    mounting_azimuth(t_s, quat, gyro_frd, accel_frd, gnss_t_s, gnss_speed_mps)
        -> MountingAzimuth  (heading-independent azimuth of the car axis, causal)
    speed_gained_mps(t_s, accel_along_mps2) -> (N,)  (∫ a dt from the first sample)
    estimate_gnss_velocity_delay(t_s, accel_along_mps2, gnss_t_s, gnss_speed_mps) -> s
    straight_down_frd(t_s, gyro_frd, accel_frd, gravity_mps2) -> (N, 3)  (NaN while turning)
    gyro_tilt(t_s, quat, gyro_frd, gyro_bias_frd, tau_s, k0, down_frd, car_axis_frd,
              roll_tau_s) -> (N, 4)

Model (vehicle moving along its forward axis, lateral velocity neglected)::

    v̇_AT = a_fwd − g·sin θ          ṗ_N = v_AT cos θ cos ψ
    ṗ_E = v_AT cos θ sin ψ          ṗ_D = −v_AT sin θ

with θ, ψ the pitch and heading *of the car's forward axis*, taken as known from the drift-free
attitude filter. The car axis is not the IMU x axis (the IMU is mounted with an unknown
misalignment): it is the unit vector ``car_axis`` in IMU FRD axes, so the car direction in NED is
``u = R_b2n·car_axis`` (θ = asin(−u_D), ψ = atan2(u_E, u_N)) and ``a_fwd − g sin θ`` is computed as
``u·(R_b2n f) + g·u_D`` — identical to eq. 6.7 when the IMU is aligned, and free of the
``g·sin(misalignment)`` leak (0.34 m/s² per 2° of pitch misalignment) otherwise.

Misalignment (estimated from GPS when moving): the GNSS velocity expressed in IMU axes,
``R_b2nᵀ·v_gnss``, points along the car axis when the car neither slips nor turns; the estimator
averages its unit vector over epochs with speed above ``min_speed_mps`` and |yaw rate| below
``max_yaw_rate_radps`` (lever-arm velocity in turns excluded), optionally with an exponential
forgetting time. Because it compares the *filter's* attitude with the GNSS course, it also absorbs
the heading error of the attitude filter at that time (tens of degrees with an uncalibrated car
magnetometer) into the body-frame axis; the along-track acceleration ``axis·f`` then picks up
``sin(that error)`` of the centripetal acceleration in every turn (0.5 m/s² per m/s² at 30°).
:func:`mounting_azimuth` estimates the azimuth from the accelerations instead (heading-free); the
land-vehicle stage uses it for the azimuth and this estimator for the elevation only.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from estimators.attitude.strapdown import _quat_mul_rotvec
from estimators.frames import quat_to_rotmat


def car_axis_frd(azimuth_rad: float, elevation_rad: float) -> np.ndarray:
    """Unit vector of the car's forward axis in IMU FRD axes: azimuth about the IMU z (down)
    axis from IMU x towards IMU y, elevation positive up."""
    ce = math.cos(elevation_rad)
    return np.array([ce * math.cos(azimuth_rad), ce * math.sin(azimuth_rad),
                     -math.sin(elevation_rad)])


class AlongTrackInputs(NamedTuple):
    """Per IMU sample: car pitch θ (rad), heading ψ (rad), along-track acceleration
    ``a_fwd − g sin θ`` (m/s²), car direction (N, 3) NED unit vectors."""

    pitch_rad: np.ndarray
    heading_rad: np.ndarray
    accel_along_mps2: np.ndarray
    dir_ned: np.ndarray


def along_track_inputs(quat_wxyz_frd2ned, accel_frd_mps2, gravity_mps2,
                       car_axis=(1.0, 0.0, 0.0)) -> AlongTrackInputs:
    """Inputs of eq. 6.7–6.10 from the attitude filter's quaternion (N, 4) body FRD → NED and the
    specific force (N, 3) FRD m/s² (module docstring); ``gravity_mps2`` scalar or (N,)."""
    rot = quat_to_rotmat(np.asarray(quat_wxyz_frd2ned, float))
    axis = np.asarray(car_axis, float)
    axis = axis / np.linalg.norm(axis)
    u = rot @ axis
    f_n = np.einsum("nij,nj->ni", rot, np.asarray(accel_frd_mps2, float))
    accel = np.einsum("ni,ni->n", u, f_n) + np.asarray(gravity_mps2, float) * u[:, 2]
    pitch = np.arcsin(np.clip(-u[:, 2], -1.0, 1.0))
    heading = np.arctan2(u[:, 1], u[:, 0])
    return AlongTrackInputs(pitch, heading, accel, u)


@numba.njit(cache=True)
def _integrate(t, a, u, v0, p0, v_out, p_out):
    v = v0
    p = p0.copy()
    v_out[0] = v
    p_out[0] = p
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        v1 = v + a[k] * dt
        vm = 0.5 * (v + v1)
        for i in range(3):
            p[i] += vm * u[k, i] * dt
        v = v1
        v_out[k] = v
        p_out[k] = p


def integrate_along_track(t_s, accel_along_mps2, pitch_rad, heading_rad, speed0_mps: float = 0.0,
                          pos0_ned_m=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Standalone (unaided) along-track INS, eq. 6.7–6.10: speed (N,) m/s and position (N, 3)
    local NED metres (trapezoidal speed, rectangular direction)."""
    t = np.ascontiguousarray(t_s, float)
    th = np.asarray(pitch_rad, float)
    ps = np.asarray(heading_rad, float)
    u = np.ascontiguousarray(np.column_stack([np.cos(th) * np.cos(ps), np.cos(th) * np.sin(ps),
                                              -np.sin(th)]))
    v = np.empty(t.size)
    p = np.empty((t.size, 3))
    _integrate(t, np.ascontiguousarray(accel_along_mps2, float), u, float(speed0_mps),
               np.asarray(pos0_ned_m, float), v, p)
    return v, p


class MisalignmentEstimator:
    """IMU-to-car misalignment from GNSS velocity while moving (module docstring).

    ``update`` returns True when the epoch was used; ``car_axis`` is the current estimate
    (IMU x axis until ``min_epochs`` epochs were used); ``azimuth_rad``/``elevation_rad`` are
    its angles.
    """

    def __init__(self, min_speed_mps: float = 4.0, max_yaw_rate_radps: float = math.radians(3.0),
                 min_epochs: int = 10, forgetting_s: float = math.inf):
        self.min_speed_mps = min_speed_mps
        self.max_yaw_rate_radps = max_yaw_rate_radps
        self.min_epochs = min_epochs
        self.forgetting_s = forgetting_s
        self._sum = np.zeros(3)
        self._weight = 0.0
        self.epochs_used = 0
        self._last_t = None

    def update(self, quat_wxyz_frd2ned, vel_ned_mps, yaw_rate_radps: float = 0.0,
               t_s: float | None = None) -> bool:
        v = np.asarray(vel_ned_mps, float)
        speed = float(np.linalg.norm(v))
        if not np.isfinite(speed) or speed < self.min_speed_mps:
            return False
        if abs(yaw_rate_radps) > self.max_yaw_rate_radps:
            return False
        q = np.asarray(quat_wxyz_frd2ned, float)
        if not np.all(np.isfinite(q)):
            return False
        v_b = quat_to_rotmat(q).T @ v / speed
        if math.isfinite(self.forgetting_s) and t_s is not None and self._last_t is not None:
            decay = math.exp(-(t_s - self._last_t) / self.forgetting_s)
            self._sum *= decay
            self._weight *= decay
        self._last_t = t_s
        self._sum += v_b
        self._weight += 1.0
        self.epochs_used += 1
        return True

    @property
    def ready(self) -> bool:
        return self.epochs_used >= self.min_epochs

    @property
    def car_axis(self) -> np.ndarray:
        if not self.ready:
            return np.array([1.0, 0.0, 0.0])
        return self._sum / np.linalg.norm(self._sum)

    @property
    def azimuth_rad(self) -> float:
        a = self.car_axis
        return math.atan2(a[1], a[0])

    @property
    def elevation_rad(self) -> float:
        return math.asin(-float(self.car_axis[2]))


class MountingAzimuth(NamedTuple):
    """Causal heading-independent mounting azimuth estimates: after GNSS interval k (ending at
    ``t_s[k]``) the estimate is ``azimuth_rad[k]`` (NaN until ``ready[k]``)."""

    t_s: np.ndarray
    azimuth_rad: np.ndarray
    ready: np.ndarray


def mounting_azimuth(t_s, quat_wxyz_frd2ned, gyro_frd_radps, accel_frd_mps2, gnss_t_s,
                     gnss_speed_mps, max_gap_s: float = 1.5, min_excitation_mps2: float = 0.5,
                     prior_sigma_deg: float = 2.0,
                     accel_noise_mps2: float = 0.3) -> MountingAzimuth:
    """IMU-to-car azimuth of the car axis from accelerations, independent of the attitude
    filter's heading error (which :class:`MisalignmentEstimator` absorbs into the axis, so that
    ``axis·f`` then leaks a ``sin(heading error)`` share of the centripetal acceleration into
    the along-track acceleration).

    Model (no slip, rigid car; lever-arm terms neglected): between two GNSS epochs the mean
    horizontal specific force in the *levelled IMU frame* (tilt from the attitude filter, yaw the
    IMU's own, so a heading error cancels) is the car-frame acceleration
    ``c = (v̇, v·ω_D)`` (GNSS speed difference, mean speed × vertical angular rate) rotated by
    the azimuth β: ``a_L = Rz(β)·c``. MAP estimate over the intervals so far with ``|c| ≥
    min_excitation_mps2`` (cumulative, causal) with a zero-mean prior of σ ``prior_sigma_deg``
    (a mounting of a few degrees) against residuals of σ ``accel_noise_mps2`` (vibration,
    levelling error, lever arm): ``β = atan2(Σ c × a_L, Σ c · a_L + λ)``, ``λ = σ_a²/σ_β²`` (the
    small-angle normal equations). ``ready`` once one interval was used."""
    t = np.asarray(t_s, float)
    gt = np.asarray(gnss_t_s, float)
    gs = np.asarray(gnss_speed_mps, float)
    rot = quat_to_rotmat(np.asarray(quat_wxyz_frd2ned, float))
    f_n = np.einsum("nij,nj->ni", rot, np.asarray(accel_frd_mps2, float))
    w_d = np.einsum("nj,nj->n", rot[:, 2, :], np.asarray(gyro_frd_radps, float))
    yaw = np.arctan2(rot[:, 1, 0], rot[:, 0, 0])
    fl_x = np.cos(yaw) * f_n[:, 0] + np.sin(yaw) * f_n[:, 1]
    fl_y = -np.sin(yaw) * f_n[:, 0] + np.cos(yaw) * f_n[:, 1]
    ok_imu = np.isfinite(fl_x) & np.isfinite(fl_y) & np.isfinite(w_d)
    cs = [np.concatenate([[0.0], np.cumsum(np.where(ok_imu, x, 0.0))])
          for x in (fl_x, fl_y, w_d, ok_imu.astype(float))]
    k_end = np.searchsorted(t, gt, side="right")
    n = gt.size
    cross = np.zeros(n)
    dot = np.zeros(n)
    count = np.zeros(n)
    for k in range(1, n):
        dt = gt[k] - gt[k - 1]
        if not (0.0 < dt <= max_gap_s and np.isfinite(gs[k]) and np.isfinite(gs[k - 1])):
            continue
        i0, i1 = k_end[k - 1], k_end[k]
        m = cs[3][i1] - cs[3][i0]
        if m < 1:
            continue
        ax, ay, wd = ((cs[j][i1] - cs[j][i0]) / m for j in range(3))
        cx = (gs[k] - gs[k - 1]) / dt
        cy = 0.5 * (gs[k] + gs[k - 1]) * wd
        if math.hypot(cx, cy) < min_excitation_mps2:
            continue
        cross[k] = cx * ay - cy * ax
        dot[k] = cx * ax + cy * ay
        count[k] = 1.0
    sc, sd_, sn = (np.cumsum(x) for x in (cross, dot, count))
    lam = (accel_noise_mps2 / math.radians(prior_sigma_deg)) ** 2
    ready = sn >= 1
    az = np.where(ready, np.arctan2(sc, sd_ + lam), np.nan)

    return MountingAzimuth(gt, az, ready)


@numba.njit(cache=True)
def _gyro_tilt(t, q_ref, gyro, bias, gain_per_s, k0, down_acc, axis, roll_gain_per_s, out):
    for k in range(k0 + 1):
        for i in range(4):
            out[k, i] = q_ref[k, i]
    w0, x0, y0, z0 = q_ref[k0, 0], q_ref[k0, 1], q_ref[k0, 2], q_ref[k0, 3]
    for k in range(k0 + 1, t.size):
        dt = t[k] - t[k - 1]
        # down vectors in body axes (third row of R_b2n) of the propagated and reference tilts
        dcx = 2.0 * (x0 * z0 - w0 * y0)
        dcy = 2.0 * (y0 * z0 + w0 * x0)
        dcz = 1.0 - 2.0 * (x0 * x0 + y0 * y0)
        a, b, c, d = q_ref[k, 0], q_ref[k, 1], q_ref[k, 2], q_ref[k, 3]
        dfx = 2.0 * (b * d - a * c)
        dfy = 2.0 * (c * d + a * b)
        dfz = 1.0 - 2.0 * (b * b + c * c)
        g = gain_per_s * dt
        # g·(d_ref × d_prop) turns the tilt to the reference
        cx = g * (dfy * dcz - dfz * dcy)
        cy = g * (dfz * dcx - dfx * dcz)
        cz = g * (dfx * dcy - dfy * dcx)
        if roll_gain_per_s > 0.0:
            # the roll about the car axis u: from the accelerometers where they hold it (the
            # reference's roll share of the correction removed)
            ux, uy, uz = axis[k, 0], axis[k, 1], axis[k, 2]
            r = cx * ux + cy * uy + cz * uz
            cx -= r * ux
            cy -= r * uy
            cz -= r * uz
            ax, ay, az = down_acc[k, 0], down_acc[k, 1], down_acc[k, 2]
            if ax == ax:
                gr = roll_gain_per_s * dt
                r = ((ay * dcz - az * dcy) * ux + (az * dcx - ax * dcz) * uy
                     + (ax * dcy - ay * dcx) * uz)
                cx += gr * r * ux
                cy += gr * r * uy
                cz += gr * r * uz
        rx = (gyro[k, 0] - bias[0]) * dt + cx
        ry = (gyro[k, 1] - bias[1]) * dt + cy
        rz = (gyro[k, 2] - bias[2]) * dt + cz
        w0, x0, y0, z0 = _quat_mul_rotvec(w0, x0, y0, z0, rx, ry, rz)
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = w0, x0, y0, z0


def straight_down_frd(t_s, gyro_frd_radps, accel_frd_mps2, gravity_mps2: float,
                      window_s: float = 0.5, max_yaw_rate_dps: float = 1.0,
                      max_norm_error_mps2: float = 0.5) -> np.ndarray:
    """Down direction (N, 3) in body FRD axes from the accelerometers, ``−f̄/|f̄|`` of the
    ``window_s`` moving mean, where a car holds it about its own axis: not turning (mean
    |ω_z| ≤ ``max_yaw_rate_dps``, so no centripetal acceleration) and ``||f̄| − g|`` ≤
    ``max_norm_error_mps2``; NaN elsewhere. The car's along-track acceleration tilts this
    vector about the lateral axis only, which a roll about the car axis does not see."""
    t = np.asarray(t_s, float)
    f = np.asarray(accel_frd_mps2, float)
    n = max(1, int(round(window_s / max(np.median(np.diff(t)), 1e-6)))) if t.size > 1 else 1
    box = np.ones(n) / n
    fm = np.column_stack([np.convolve(f[:, i], box, mode="same") for i in range(3)])
    wz = np.convolve(np.asarray(gyro_frd_radps, float)[:, 2], box, mode="same")
    norm = np.linalg.norm(fm, axis=1)
    ok = (np.abs(wz) <= math.radians(max_yaw_rate_dps)) \
        & (np.abs(norm - gravity_mps2) <= max_norm_error_mps2)
    down = -fm / np.where(norm > 0, norm, 1.0)[:, None]
    down[~ok] = np.nan
    return down


def speed_gained_mps(t_s, accel_along_mps2) -> np.ndarray:
    """The along-track speed gained since the first sample (N,), m/s: ``∫ a dt`` with sample
    k's acceleration held over (t_k, t_{k+1}] (NaN accelerations count as 0)."""
    t = np.asarray(t_s, float)
    a = np.asarray(accel_along_mps2, float)
    return np.concatenate([[0.0], np.cumsum(np.where(np.isfinite(a[:-1]), a[:-1], 0.0)
                                            * np.diff(t))])


def estimate_gnss_velocity_delay(t_s, accel_along_mps2, gnss_t_s, gnss_speed_mps,
                                 max_delay_s: float = 1.0, step_s: float = 0.02,
                                 max_gap_s: float = 1.5,
                                 min_speed_mps: float = 2.0) -> float:
    """Delay (s) of a receiver's velocity behind its time tag (a velocity averaged over the
    epoch is that of half an epoch earlier; a tracking loop's lags a little), from the data:
    the ``L`` in [0, ``max_delay_s``] that best matches the GNSS speed changes
    ``s_k − s_{k−1}`` to the along-track INS acceleration integrated over ``(t_{k−1} − L,
    t_k − L]``. Second differences of the residual remove the slow acceleration errors (pitch,
    bias). NaN with fewer than 30 usable intervals."""
    t = np.asarray(t_s, float)
    gt = np.asarray(gnss_t_s, float)
    gs = np.asarray(gnss_speed_mps, float)
    cum = speed_gained_mps(t, accel_along_mps2)
    dt = np.diff(gt)
    ok = (dt > 0) & (dt <= max_gap_s) & np.isfinite(gs[1:]) & np.isfinite(gs[:-1]) \
        & (np.minimum(gs[1:], gs[:-1]) >= min_speed_mps)
    pair = ok[1:] & ok[:-1]  # consecutive intervals for the second difference
    if pair.sum() < 30:
        return float("nan")
    ds = np.diff(gs)
    best, best_cost = 0.0, np.inf
    for lag in np.arange(0.0, max_delay_s + 1e-9, step_s):
        ai = np.interp(gt - lag, t, cum)
        r = ds - np.diff(ai)
        cost = float(np.sum(np.diff(r)[pair] ** 2))
        if cost < best_cost:
            best, best_cost = float(lag), cost
    return best


def gyro_tilt(t_s, quat_wxyz, gyro_frd_radps, gyro_bias_frd_radps, tau_s: float,
              k0: int = 0, down_frd=None, car_axis_frd=None,
              roll_tau_s: float = 0.0) -> np.ndarray:
    """The attitude (N, 4) body FRD → NED propagated by the gyros from ``quat_wxyz[k0]`` and
    pulled towards the tilt of ``quat_wxyz`` with time constant ``tau_s`` (a complementary
    filter on the tilt: the reference's slow tilt, the gyros' fast one). A car's sustained
    accelerations tilt an accelerometer-levelled attitude by ``a/g`` for seconds, which the
    along-track INS reads back as ``g·sin(pitch error)`` — the acceleration itself.

    With ``roll_tau_s`` > 0, ``down_frd`` (N, 3; NaN where not valid, e.g.
    :func:`straight_down_frd`) and ``car_axis_frd`` (N, 3) the roll about the car axis is pulled
    to ``down_frd`` instead (time constant ``roll_tau_s``; gyro only where it is NaN): a turn
    rotates a roll error into a pitch error, which the along-track INS integrates."""
    t = np.ascontiguousarray(t_s, float)
    q = np.ascontiguousarray(quat_wxyz, float)
    out = np.empty_like(q)
    if roll_tau_s > 0.0 and down_frd is not None and car_axis_frd is not None:
        down = np.ascontiguousarray(down_frd, float)
        axis = np.ascontiguousarray(np.broadcast_to(car_axis_frd, (t.size, 3)), float)
        roll_gain = 1.0 / roll_tau_s
    else:
        down = axis = np.zeros((1, 3))
        roll_gain = 0.0
    _gyro_tilt(t, q, np.ascontiguousarray(gyro_frd_radps, float),
               np.ascontiguousarray(gyro_bias_frd_radps, float), 1.0 / tau_s, int(k0), down,
               axis, roll_gain, out)
    return out
