"""Closed-loop loosely coupled GNSS/INS EKF, 15 states (THESIS_NOTES §5.1, §3.4): the reference
a user would pick today (source ``loose``).

Public API::

    LooseSettings, LooseEkf(state0, settings, gyro_bias_frd_radps, accel_bias_frd_mps2)
        .predict(dt_s, gyro_frd_radps, accel_frd_mps2)
        .update_position(lat_rad, lon_rad, height_m, sigma_ned_m, dt_since_s=0)
        .update_velocity(vel_ned_mps, sigma_mps, dt_since_s=0)
        .update_zupt(), .update_nhc()
    run_loose_ekf(t_s, gyro, accel, state0, gnss: LooseGnss, settings, ...) -> LooseResult

The INS is :mod:`estimators.ins.strapdown_ned` and the error state its 15-state model (δp NED m,
δv NED m/s, ψ NED rad, accelerometer bias FRD m/s², gyro bias FRD rad/s; ``δx = estimate − truth``,
biases = the part not yet compensated). The covariance is propagated every
``1/covariance_rate_hz`` with the mean specific force of the interval. Closed loop: after each
update the error state is fed back (position, velocity, attitude ``q ← q(−ψ) ∘ q``, biases added to
the compensation) and reset to zero.

Measurements: GNSS position (``p_INS − p_GNSS``, H = [I 0 …]) and velocity (only epochs with
≥ ``min_satellites``; a measurement tagged ``dt_since_s`` before the current INS time is moved
forward by ``v·dt``, which handles GNSS tags between IMU samples and an IMU clock offset);
ZUPT (``v = 0`` when the rest detector says so and the filter speed is below
``zupt_max_speed_mps``: smooth cruising can pass a vibration-threshold detector); non-holonomic
constraints: the car-frame lateral and vertical velocity ≈ 0, ``v_car = R_imu2car·R_b2nᵀ·v``
with ``R_imu2car`` from the misalignment estimate, rows ``[R·R_b2nᵀ, R·R_b2nᵀ·[v×]]`` on (δv, ψ).
A GNSS position gated ``max_gated_in_row`` times in a
row is accepted with P inflated to put it on the gate (re-acquisition after a long outage).

Without a magnetometer or known mounting (:func:`heading_by_hypotheses`,
:func:`car_axis_from_accel`, :func:`car_axis_from_velocity`, :func:`imu_to_car_rotation`): the
mounting axis from the levelled specific force against the GNSS along-track acceleration, the
heading from a bank of filters started at equally spaced headings.

Implementation: the strapdown step, covariance step and updates are numba kernels on plain
arrays, shared by the streaming :class:`LooseEkf` and the compiled loop of :func:`run_loose_ekf`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numba
import numpy as np

from estimators import _numba_cache
from estimators.frames import quat_to_rotmat

from . import strapdown_ned as sd

_numba_cache.drop_stale(__file__, sd.__file__)  # the kernels call strapdown_ned's


@dataclass
class LooseSettings:
    """Tuning (SI units). ``error_model`` is the IMU spec of the 15-state model."""

    error_model: sd.ErrorModel = field(default_factory=sd.ErrorModel)
    covariance_rate_hz: float = 10.0
    min_satellites: int = 4
    nhc: bool = True
    nhc_sigma_mps: float = 0.1
    nhc_rate_hz: float = 10.0
    zupt: bool = True
    zupt_sigma_mps: float = 0.02
    zupt_max_speed_mps: float = 5.0  # rest flags while the filter moves faster are ignored
    init_sigma_pos_m: float = 5.0
    init_sigma_vel_mps: float = 0.3
    init_sigma_tilt_rad: float = math.radians(0.5)
    init_sigma_heading_rad: float = math.radians(3.0)
    init_sigma_accel_bias_mps2: float = 0.05
    init_sigma_gyro_bias_radps: float = math.radians(0.05)
    innovation_gate_sigma: float = 6.0
    max_gated_in_row: int = 5  # then the GNSS position is trusted and P inflated (re-acquire)


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# ------------------------------------------------------------------------------------------
# compiled kernels (shared by LooseEkf and run_loose_ekf). Filter state in arrays: ``x`` the
# strapdown state [lat, lon, h, vN, vE, vD, qw, qx, qy, qz], ``P`` (15, 15), ``ba``/``bg`` the
# bias compensation (3,), ``acc`` = [Σdt, Σf·dt (3)] since the last covariance step, ``stats`` =
# [gated, Σ NIS/dof, NIS count, gated in a row], ``cfg`` = _CFG_* settings (floats).
# ------------------------------------------------------------------------------------------
(_CFG_PERIOD, _CFG_TAU_A, _CFG_TAU_G, _CFG_GATE2, _CFG_MAX_GATED, _CFG_ZUPT_VAR, _CFG_NHC_VAR,
 _CFG_MIN_SATS, _CFG_ZUPT, _CFG_NHC, _CFG_ZUPT_MAX_SPEED, _CFG_N) = range(12)


def _config(s: LooseSettings) -> np.ndarray:
    cfg = np.empty(_CFG_N)
    cfg[_CFG_PERIOD] = 1.0 / s.covariance_rate_hz - 1e-9
    cfg[_CFG_TAU_A] = s.error_model.accel_bias_tau_s
    cfg[_CFG_TAU_G] = s.error_model.gyro_bias_tau_s
    cfg[_CFG_GATE2] = s.innovation_gate_sigma**2
    cfg[_CFG_MAX_GATED] = s.max_gated_in_row
    cfg[_CFG_ZUPT_VAR] = s.zupt_sigma_mps**2
    cfg[_CFG_NHC_VAR] = s.nhc_sigma_mps**2
    cfg[_CFG_MIN_SATS] = s.min_satellites
    cfg[_CFG_ZUPT] = float(s.zupt)
    cfg[_CFG_NHC] = float(s.nhc)
    cfg[_CFG_ZUPT_MAX_SPEED] = s.zupt_max_speed_mps
    return cfg


@numba.njit(cache=True)
def _predict_k(x, ba, bg, acc, dt, gyro, accel, noq, cfg):
    """One strapdown step with the compensated samples; True when a covariance step is due."""
    f = np.empty(3)
    w = np.empty(3)
    for i in range(3):
        f[i] = accel[i] - ba[i]
        w[i] = gyro[i] - bg[i]
    sd.mech_step(x, w, f, dt, noq, False)
    acc[0] += dt
    for i in range(3):
        acc[1 + i] += f[i] * dt
    return acc[0] >= cfg[_CFG_PERIOD]


@numba.njit(cache=True)
def _flush_k(x, P, acc, Qc, cfg):
    """Covariance step over the accumulated interval with its mean specific force (§5.1)."""
    if acc[0] <= 0.0:
        return
    rot = np.empty((3, 3))
    sd.rotmat_nb(x[6:10], rot)
    fb = acc[1:4] / acc[0]
    f_n = np.dot(rot, fb)
    F = np.empty((sd.N_STATES, sd.N_STATES))
    G = np.empty((sd.N_STATES, 12))
    sd.error_model_fill(F, G, x[0], x[2], x[3:6], f_n, rot, cfg[_CFG_TAU_A], cfg[_CFG_TAU_G])
    sd.propagate_covariance_nb(P, F, G, Qc, acc[0])
    acc[:] = 0.0


@numba.njit(cache=True)
def _feedback_k(x, ba, bg, dx):
    """Closed loop: position, velocity, attitude ``q ← q(−ψ) ∘ q``, biases."""
    lat, h = x[0], x[2]
    r_m, r_n = sd.radii_nb(lat)
    x[0] = lat - dx[0] / (r_m + h)
    x[1] = x[1] - dx[1] / ((r_n + h) * math.cos(lat))
    x[2] = h + dx[2]
    for i in range(3):
        x[3 + i] -= dx[3 + i]
    rx, ry, rz = -dx[6], -dx[7], -dx[8]
    ang = math.sqrt(rx * rx + ry * ry + rz * rz)
    k = 0.5 - ang**2 / 48.0 if ang < 1e-8 else math.sin(0.5 * ang) / ang
    p0, p1, p2, p3 = math.cos(0.5 * ang), k * rx, k * ry, k * rz
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    n0 = p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3
    n1 = p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2
    n2 = p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1
    n3 = p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0
    nq = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2 + n3 * n3)
    sgn = -1.0 if n0 / nq < 0.0 else 1.0
    x[6], x[7], x[8], x[9] = sgn * (n0 / nq), sgn * (n1 / nq), sgn * (n2 / nq), sgn * (n3 / nq)
    for i in range(3):
        ba[i] += dx[9 + i]
        bg[i] += dx[12 + i]


@numba.njit(cache=True)
def _update_k(x, P, ba, bg, acc, stats, Qc, cfg, nu, H, R, count_nis):
    """Gated Kalman update with Joseph-form covariance, then feedback; True when accepted."""
    _flush_k(x, P, acc, Qc, cfg)
    m = nu.size
    Ht = H.T.copy()
    S = np.dot(np.dot(H, P), Ht) + R
    d2 = np.dot(nu, np.linalg.solve(S, nu))
    if count_nis:
        stats[1] += d2 / m
        stats[2] += 1.0
    limit = cfg[_CFG_GATE2] * m
    if d2 > limit:
        stats[0] += 1.0
        if not count_nis:
            return False
        stats[3] += 1.0
        if stats[3] < cfg[_CFG_MAX_GATED]:
            return False
        # the filter, not the GNSS, has drifted: inflate P to put the innovation on the gate
        P *= d2 / limit
        S = np.dot(np.dot(H, P), Ht) + R
    if count_nis:
        stats[3] = 0.0
    K = np.linalg.solve(S, np.dot(H, P)).T.copy()
    dx = np.dot(K, nu)
    ikh = np.eye(sd.N_STATES) - np.dot(K, H)
    P[:, :] = np.dot(np.dot(ikh, P), ikh.T.copy()) + np.dot(np.dot(K, R), K.T.copy())
    _feedback_k(x, ba, bg, dx)
    return True


@numba.njit(cache=True)
def _update_position_k(x, P, ba, bg, acc, stats, Qc, cfg, lat, lon, h, sigma, dt_since):
    r_m, r_n = sd.radii_nb(x[0])
    nu = np.empty(3)
    nu[0] = -((lat - x[0]) * (r_m + x[2]) + x[3] * dt_since)
    nu[1] = -((lon - x[1]) * (r_n + x[2]) * math.cos(x[0]) + x[4] * dt_since)
    nu[2] = -(-(h - x[2]) + x[5] * dt_since)
    H = np.zeros((3, sd.N_STATES))
    R = np.zeros((3, 3))
    for i in range(3):
        H[i, i] = 1.0
        R[i, i] = sigma[i] ** 2
    return _update_k(x, P, ba, bg, acc, stats, Qc, cfg, nu, H, R, True)


@numba.njit(cache=True)
def _update_velocity_k(x, P, ba, bg, acc, stats, Qc, cfg, vel, sigma):
    nu = np.empty(3)
    H = np.zeros((3, sd.N_STATES))
    R = np.zeros((3, 3))
    for i in range(3):
        nu[i] = x[3 + i] - vel[i]
        H[i, 3 + i] = 1.0
        R[i, i] = sigma[i] ** 2
    return _update_k(x, P, ba, bg, acc, stats, Qc, cfg, nu, H, R, False)


@numba.njit(cache=True)
def _update_zupt_k(x, P, ba, bg, acc, stats, Qc, cfg):
    nu = x[3:6].copy()
    H = np.zeros((3, sd.N_STATES))
    R = np.zeros((3, 3))
    for i in range(3):
        H[i, 3 + i] = 1.0
        R[i, i] = cfg[_CFG_ZUPT_VAR]
    return _update_k(x, P, ba, bg, acc, stats, Qc, cfg, nu, H, R, False)


@numba.njit(cache=True)
def _update_nhc_k(x, P, ba, bg, acc, stats, Qc, cfg, imu_to_car):
    rot = np.empty((3, 3))
    sd.rotmat_nb(x[6:10], rot)
    c = np.dot(imu_to_car, rot.T.copy())
    v = x[3:6].copy()
    v_car = np.dot(c, v)
    sk = np.zeros((3, 3))
    sk[0, 1], sk[0, 2], sk[1, 2] = -v[2], v[1], -v[0]  # [v×]
    sk[1, 0], sk[2, 0], sk[2, 1] = v[2], -v[1], v[0]
    csk = np.dot(c, sk)
    H = np.zeros((2, sd.N_STATES))
    R = np.zeros((2, 2))
    for i in range(2):
        for j in range(3):
            H[i, 3 + j] = c[1 + i, j]
            H[i, 6 + j] = csk[1 + i, j]
        R[i, i] = cfg[_CFG_NHC_VAR]
    return _update_k(x, P, ba, bg, acc, stats, Qc, cfg, v_car[1:3].copy(), H, R, False)


@numba.njit(cache=True)
def _run_k(t, gyro, accel, k_start, x, P, ba, bg, acc, stats, Qc, cfg, imu_to_car, rest,
           g_t, g_lat, g_lon, g_h, g_vel, g_sig_pos, g_sig_vel, g_sats, gi, every, nhc_every,
           out):
    """The loop of :func:`run_loose_ekf`; returns (GNSS epochs used, output rows)."""
    noq = np.zeros(4)
    used = 0
    n_out = 0
    for k in range(k_start + 1, t.size):
        if _predict_k(x, ba, bg, acc, t[k] - t[k - 1], gyro[k], accel[k], noq, cfg):
            _flush_k(x, P, acc, Qc, cfg)
        while gi < g_t.size and g_t[gi] <= t[k]:
            if g_sats[gi] >= cfg[_CFG_MIN_SATS] and np.isfinite(g_lat[gi]):
                lag = t[k] - g_t[gi]
                ok = _update_position_k(x, P, ba, bg, acc, stats, Qc, cfg, g_lat[gi],
                                        g_lon[gi], g_h[gi], g_sig_pos[gi], lag)
                if np.isfinite(g_vel[gi, 0]) and np.isfinite(g_vel[gi, 1]) and \
                        np.isfinite(g_vel[gi, 2]):
                    ok_v = _update_velocity_k(x, P, ba, bg, acc, stats, Qc, cfg, g_vel[gi],
                                              g_sig_vel[gi])
                    ok = ok or ok_v
                used += int(ok)
            gi += 1
        if (k - k_start) % nhc_every == 0:
            speed = math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5])
            if cfg[_CFG_ZUPT] != 0.0 and rest[k] and speed < cfg[_CFG_ZUPT_MAX_SPEED]:
                _update_zupt_k(x, P, ba, bg, acc, stats, Qc, cfg)
            elif cfg[_CFG_NHC] != 0.0:
                _update_nhc_k(x, P, ba, bg, acc, stats, Qc, cfg, imu_to_car)
        if (k - k_start) % every == 0:
            _flush_k(x, P, acc, Qc, cfg)
            row = out[n_out]
            row[0] = t[k]
            row[1:11] = x
            for i in range(3):
                row[11 + i] = math.sqrt(P[i, i])
                row[14 + i] = ba[i]
                row[17 + i] = bg[i]
            n_out += 1
    return used, n_out


class LooseEkf:
    """Streaming closed-loop 15-state EKF (module docstring); the compiled kernels above."""

    def __init__(self, state0: sd.NavState, settings: LooseSettings | None = None,
                 gyro_bias_frd_radps=(0.0, 0.0, 0.0), accel_bias_frd_mps2=(0.0, 0.0, 0.0),
                 imu_to_car=None):
        s = self.settings = settings or LooseSettings()
        self.ins = sd.StrapdownNed(state0)
        self.gyro_bias = np.array(gyro_bias_frd_radps, float)
        self.accel_bias = np.array(accel_bias_frd_mps2, float)
        self.imu_to_car = np.eye(3) if imu_to_car is None else np.array(imu_to_car, float)
        self.P = np.diag(np.concatenate([
            np.full(3, s.init_sigma_pos_m**2), np.full(3, s.init_sigma_vel_mps**2),
            [s.init_sigma_tilt_rad**2, s.init_sigma_tilt_rad**2, s.init_sigma_heading_rad**2],
            np.full(3, s.init_sigma_accel_bias_mps2**2),
            np.full(3, s.init_sigma_gyro_bias_radps**2)]))
        self.Qc = sd.noise_psd(s.error_model)
        self._cfg = _config(s)
        self._acc = np.zeros(4)  # Σdt s, Σ f·dt FRD m/s since the last covariance step
        self._stats = np.zeros(4)  # gated, Σ NIS/dof, NIS count, gated in a row
        self._noq = np.zeros(4)

    gated = property(lambda self: int(self._stats[0]),
                     lambda self, v: self._stats.__setitem__(0, v))
    nis_sum = property(lambda self: float(self._stats[1]),  # Σ d²/dof of GNSS position updates
                       lambda self, v: self._stats.__setitem__(1, v))
    nis_count = property(lambda self: int(self._stats[2]),
                         lambda self, v: self._stats.__setitem__(2, v))
    gated_in_row = property(lambda self: int(self._stats[3]),
                            lambda self, v: self._stats.__setitem__(3, v))

    @property
    def state(self) -> sd.NavState:
        return self.ins.state

    def _arrays(self):
        """Arrays the kernels update in place (attributes made contiguous float64 first)."""
        for name in ("P", "gyro_bias", "accel_bias", "Qc", "imu_to_car"):
            setattr(self, name, np.ascontiguousarray(getattr(self, name), dtype=float))
        return (self.ins._x, self.P, self.accel_bias, self.gyro_bias, self._acc, self._stats,
                self.Qc, self._cfg)

    def predict(self, dt_s: float, gyro_frd_radps, accel_frd_mps2) -> None:
        x, P, ba, bg, acc, _, Qc, cfg = self._arrays()
        if _predict_k(x, ba, bg, acc, float(dt_s), np.asarray(gyro_frd_radps, float),
                      np.asarray(accel_frd_mps2, float), self._noq, cfg):
            _flush_k(x, P, acc, Qc, cfg)

    def flush(self) -> None:
        """Propagate the covariance over the samples accumulated since the last call."""
        x, P, _, _, acc, _, Qc, cfg = self._arrays()
        _flush_k(x, P, acc, Qc, cfg)

    def update_position(self, lat_rad, lon_rad, height_m, sigma_ned_m, dt_since_s=0.0) -> bool:
        sig = np.broadcast_to(np.asarray(sigma_ned_m, float), (3,)).copy()
        return bool(_update_position_k(*self._arrays(), float(lat_rad), float(lon_rad),
                                       float(height_m), sig, float(dt_since_s)))

    def update_velocity(self, vel_ned_mps, sigma_mps, dt_since_s=0.0) -> bool:
        sig = np.broadcast_to(np.asarray(sigma_mps, float), (3,)).copy()
        return bool(_update_velocity_k(*self._arrays(), np.asarray(vel_ned_mps, float), sig))

    def update_zupt(self) -> bool:
        return bool(_update_zupt_k(*self._arrays()))

    def update_nhc(self) -> bool:
        arrays = self._arrays()
        return bool(_update_nhc_k(*arrays, self.imu_to_car))


@dataclass
class LooseGnss:
    """GNSS fixes on the IMU time axis (s): geodetic position (rad, rad, m), NED velocity (m/s),
    σ (m, m/s; NaN velocity = not available), satellites used."""

    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    vel_ned_mps: np.ndarray
    sigma_pos_m: np.ndarray
    sigma_vel_mps: np.ndarray
    num_sats: np.ndarray


class LooseResult(NamedTuple):
    """Output at ``covariance_rate_hz``: times (M,), geodetic position, NED velocity, attitude
    (M, 4), σ of δp (M, 3) m, accelerometer/gyro bias estimates (M, 3); GNSS updates used."""

    t_s: np.ndarray
    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    vel_ned_mps: np.ndarray
    quat_wxyz_frd2ned: np.ndarray
    sigma_pos_m: np.ndarray
    accel_bias_frd_mps2: np.ndarray
    gyro_bias_frd_radps: np.ndarray
    gnss_used: int
    mean_nis: float = float("nan")


def run_loose_ekf(t_s, gyro_frd_radps, accel_frd_mps2, k_start: int, state0: sd.NavState,
                  gnss: LooseGnss, settings: LooseSettings | None = None,
                  gyro_bias_frd_radps=(0.0, 0.0, 0.0), accel_bias_frd_mps2=(0.0, 0.0, 0.0),
                  at_rest=None, imu_to_car=None) -> LooseResult:
    """Batch filter from IMU sample ``k_start`` (where ``state0`` holds) to the end.
    ``at_rest`` (N,) bool enables ZUPT at those samples."""
    s = settings or LooseSettings()
    t = np.asarray(t_s, float)
    gyro = np.asarray(gyro_frd_radps, float)
    accel = np.asarray(accel_frd_mps2, float)
    ekf = LooseEkf(state0, s, gyro_bias_frd_radps, accel_bias_frd_mps2, imu_to_car)
    rest = np.zeros(t.size, bool) if at_rest is None else np.asarray(at_rest, bool)
    g_t = np.asarray(gnss.t_s, float)
    gi = int(np.searchsorted(g_t, t[k_start], side="right"))
    every = max(1, int(round((1.0 / s.covariance_rate_hz) / np.median(np.diff(t[:1000])))))
    nhc_every = max(1, int(round((1.0 / s.nhc_rate_hz) / np.median(np.diff(t[:1000])))))
    n = np.asarray(gnss.lat_rad).size

    def per_epoch3(a):  # (n,) or (n, 3) or scalar → (n, 3)
        a = np.asarray(a, float)
        return np.ascontiguousarray(np.broadcast_to(a[:, None] if a.ndim == 1 else a, (n, 3)))

    x, P, ba, bg, acc, stats, Qc, cfg = ekf._arrays()
    out = np.empty((max(0, (t.size - 1 - k_start) // every), 20))
    used, n_out = _run_k(
        np.ascontiguousarray(t), np.ascontiguousarray(gyro), np.ascontiguousarray(accel),
        int(k_start), x, P, ba, bg, acc, stats, Qc, cfg, ekf.imu_to_car, np.ascontiguousarray(rest),
        np.ascontiguousarray(g_t), np.ascontiguousarray(gnss.lat_rad, dtype=float),
        np.ascontiguousarray(gnss.lon_rad, dtype=float),
        np.ascontiguousarray(gnss.height_m, dtype=float),
        np.ascontiguousarray(np.reshape(np.asarray(gnss.vel_ned_mps, float), (n, 3))),
        per_epoch3(gnss.sigma_pos_m), per_epoch3(gnss.sigma_vel_mps),
        np.ascontiguousarray(gnss.num_sats, dtype=float), gi, every, nhc_every, out)
    o = out[:n_out]
    nis = ekf.nis_sum / ekf.nis_count if ekf.nis_count else float("nan")
    return LooseResult(o[:, 0], o[:, 1], o[:, 2], o[:, 3], o[:, 4:7], o[:, 7:11], o[:, 11:14],
                       o[:, 14:17], o[:, 17:20], int(used), nis)


def heading_by_hypotheses(t_s, gyro_frd_radps, accel_frd_mps2, k_start: int,
                          state0: sd.NavState, gnss: LooseGnss, t_end_s: float,
                          settings: LooseSettings | None = None, n_hypotheses: int = 12,
                          gyro_bias_frd_radps=(0.0, 0.0, 0.0), accel_bias_frd_mps2=(0.0, 0.0, 0.0),
                          at_rest=None, refinements: int = 3,
                          imu_to_car=None) -> tuple[float, LooseResult]:
    """Initial heading without a magnetometer (MEMS gyros cannot gyrocompass, THESIS_NOTES §2.2):
    the loose EKF (with NHC when ``imu_to_car`` is given, else without) is run from
    ``n_hypotheses`` equally spaced headings over the GNSS positions up to ``t_end_s`` (the car
    must move and turn in that window); the hypothesis with the smallest mean normalised
    position innovation wins, then ``refinements`` times the spacing is divided by 3 around
    it. ``state0``'s tilt is kept, its heading replaced. Returns
    (heading rad, the winning run)."""
    from estimators.frames import euler_zyx_to_quat, quat_to_euler_zyx

    s = settings or LooseSettings()
    s = LooseSettings(**{**s.__dict__, "nhc": imu_to_car is not None,
                         "init_sigma_heading_rad": math.pi / n_hypotheses})
    t = np.asarray(t_s, float)
    k_end = int(np.searchsorted(t, t_end_s))
    roll, pitch, _ = quat_to_euler_zyx(np.asarray(state0.quat_wxyz_frd2ned, float))

    def trial(yaw):
        st = sd.NavState(state0.lat_rad, state0.lon_rad, state0.height_m,
                         np.asarray(state0.vel_ned_mps, float).copy(),
                         euler_zyx_to_quat(float(roll), float(pitch), yaw))
        return run_loose_ekf(t[:k_end], gyro_frd_radps[:k_end], accel_frd_mps2[:k_end], k_start,
                             st, gnss, s, gyro_bias_frd_radps, accel_bias_frd_mps2,
                             None if at_rest is None else np.asarray(at_rest)[:k_end],
                             imu_to_car)

    step = 2.0 * math.pi / n_hypotheses
    best = None
    for yaw in -math.pi + step * np.arange(n_hypotheses):
        res = trial(float(yaw))
        if best is None or res.mean_nis < best[1].mean_nis:
            best = (float(yaw), res)
    for _ in range(refinements):  # then a third of the spacing around the winner
        step /= 3.0
        for yaw in (best[0] - step, best[0] + step):
            res = trial(yaw)
            if res.mean_nis < best[1].mean_nis:
                best = (yaw, res)
    return best


def car_axis_from_velocity(result: LooseResult, min_speed_mps: float = 3.0) -> np.ndarray:
    """IMU-to-car forward axis (unit vector, IMU FRD axes): the mean direction of the filter
    velocity expressed in IMU axes while moving (no lateral slip, THESIS_NOTES §3 NHC)."""
    v = np.asarray(result.vel_ned_mps, float)
    speed = np.linalg.norm(v, axis=1)
    ok = speed > min_speed_mps
    if not ok.any():
        return np.array([1.0, 0.0, 0.0])
    rot = quat_to_rotmat(np.asarray(result.quat_wxyz_frd2ned, float)[ok])
    vb = np.einsum("nji,nj->ni", rot, v[ok]) / speed[ok, None]
    axis = vb.mean(axis=0)
    return axis / np.linalg.norm(axis)


def car_axis_from_accel(t_s, accel_frd_mps2, quat_level_wxyz, gnss_t_s, gnss_ned_m,
                        t_end_s: float, fit_half_window_s: float = 4.0, gyro_frd_radps=None,
                        iterations: int = 2) -> np.ndarray:
    """IMU-to-car forward axis (IMU FRD) without heading: the specific force levelled with the
    initial-alignment tilt (``quat_level_wxyz``, heading irrelevant) is regressed on the car's
    along-track acceleration ``d|v|/dt`` from the GNSS positions (local quadratic fits over
    ±``fit_half_window_s``), up to ``t_end_s``. Longitudinal acceleration appears only along the
    car axis; vibration is uncorrelated with it. With ``gyro_frd_radps`` the centripetal term
    ``ω_z·v`` along the current lateral axis is removed first (braking into turns would bias
    the regression), ``iterations`` times. Returns the horizontal car axis in IMU axes."""
    gt = np.asarray(gnss_t_s, float)
    p = np.asarray(gnss_ned_m, float)
    use = gt <= t_end_s
    acc_t, acc_a, acc_v = [], [], []
    for i in np.flatnonzero(use):
        m = np.abs(gt - gt[i]) <= fit_half_window_s
        if m.sum() < 5:
            continue
        dt = gt[m] - gt[i]
        c = np.polynomial.polynomial.polyfit(dt, p[m, 0:2], 2)  # (3, 2): p0, v, a/2
        v, a = c[1], 2.0 * c[2]
        speed = float(np.hypot(*v))
        if speed < 2.0:
            continue
        acc_t.append(gt[i])
        acc_a.append(float(v @ a) / speed)
        acc_v.append(speed)
    rot = quat_to_rotmat(np.asarray(quat_level_wxyz, float))
    t = np.asarray(t_s, float)
    if len(acc_t) < 10:
        return np.array([1.0, 0.0, 0.0])
    at = np.asarray(acc_t)
    f_lev = np.asarray(accel_frd_mps2, float) @ rot.T  # levelled (heading-free) frame
    f = np.column_stack([np.interp(at, t, _box(t, f_lev[:, i], 1.0)) for i in range(2)])
    wz = (np.interp(at, t, _box(t, (np.asarray(gyro_frd_radps, float) @ rot.T)[:, 2], 1.0))
          if gyro_frd_radps is not None else None)
    a = np.asarray(acc_a) - np.mean(acc_a)
    fh = f
    axis_lev = None
    for _ in range(1 + (iterations if wz is not None else 0)):
        cx, cy = (float(np.dot(fh[:, i] - fh[:, i].mean(), a)) for i in range(2))
        axis_lev = np.array([cx, cy]) / math.hypot(cx, cy)
        if wz is None:
            break
        lateral = np.array([-axis_lev[1], axis_lev[0]])  # down × forward
        fh = f - (wz * np.asarray(acc_v))[:, None] * lateral[None, :]
    return rot.T @ np.array([axis_lev[0], axis_lev[1], 0.0])


def _box(t, x, width_s):
    """Moving mean over ``width_s`` (uniform sampling assumed)."""
    n = max(1, int(round(width_s / float(np.median(np.diff(t[:1000]))))))
    return np.convolve(x, np.ones(n) / n, mode="same")


def imu_to_car_rotation(car_axis) -> np.ndarray:
    """Rotation IMU FRD → car FRD from the car's forward axis in IMU axes (yaw and pitch of the
    mounting; roll about the forward axis not observable from velocity, taken as zero)."""
    a = np.asarray(car_axis, float) / np.linalg.norm(car_axis)
    az, el = math.atan2(a[1], a[0]), math.asin(-a[2])
    ca, sa, ce, se = math.cos(az), math.sin(az), math.cos(el), math.sin(el)
    car_in_imu = np.array([[ca * ce, -sa, ca * se], [sa * ce, ca, sa * se], [-se, 0.0, ce]])
    return car_in_imu.T

