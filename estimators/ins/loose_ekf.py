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
ZUPT (``v = 0`` when at rest); non-holonomic constraints: the car-frame lateral and vertical
velocity ≈ 0, ``v_car = R_imu2car·R_b2nᵀ·v`` with ``R_imu2car`` from the misalignment estimate, rows
``[R·R_b2nᵀ, R·R_b2nᵀ·[v×]]`` on (δv, ψ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from estimators.earth import radii_of_curvature_m
from estimators.frames import quat_multiply, quat_normalize, quat_to_rotmat, rotvec_to_quat

from . import strapdown_ned as sd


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
    init_sigma_pos_m: float = 5.0
    init_sigma_vel_mps: float = 0.3
    init_sigma_tilt_rad: float = math.radians(0.5)
    init_sigma_heading_rad: float = math.radians(3.0)
    init_sigma_accel_bias_mps2: float = 0.05
    init_sigma_gyro_bias_radps: float = math.radians(0.05)
    innovation_gate_sigma: float = 6.0


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class LooseEkf:
    """Streaming closed-loop 15-state EKF (module docstring)."""

    def __init__(self, state0: sd.NavState, settings: LooseSettings | None = None,
                 gyro_bias_frd_radps=(0.0, 0.0, 0.0), accel_bias_frd_mps2=(0.0, 0.0, 0.0),
                 imu_to_car=None):
        s = self.settings = settings or LooseSettings()
        self.ins = sd.StrapdownNed(state0)
        self.gyro_bias = np.array(gyro_bias_frd_radps, float)
        self.accel_bias = np.array(accel_bias_frd_mps2, float)
        self.imu_to_car = np.eye(3) if imu_to_car is None else np.asarray(imu_to_car, float)
        self.P = np.diag(np.concatenate([
            np.full(3, s.init_sigma_pos_m**2), np.full(3, s.init_sigma_vel_mps**2),
            [s.init_sigma_tilt_rad**2, s.init_sigma_tilt_rad**2, s.init_sigma_heading_rad**2],
            np.full(3, s.init_sigma_accel_bias_mps2**2),
            np.full(3, s.init_sigma_gyro_bias_radps**2)]))
        self.Qc = sd.noise_psd(s.error_model)
        self._acc_dt = 0.0
        self._acc_f = np.zeros(3)
        self.gated = 0

    @property
    def state(self) -> sd.NavState:
        return self.ins.state

    def predict(self, dt_s: float, gyro_frd_radps, accel_frd_mps2) -> None:
        f = np.asarray(accel_frd_mps2, float) - self.accel_bias
        self.ins.update(dt_s, np.asarray(gyro_frd_radps, float) - self.gyro_bias, f)
        self._acc_dt += dt_s
        self._acc_f += f * dt_s
        if self._acc_dt >= 1.0 / self.settings.covariance_rate_hz - 1e-9:
            self.flush()

    def flush(self) -> None:
        """Propagate the covariance over the samples accumulated since the last call."""
        if self._acc_dt <= 0.0:
            return
        st = self.ins.state
        rot = quat_to_rotmat(st.quat_wxyz_frd2ned)
        f_n = rot @ (self._acc_f / self._acc_dt)
        F, G = sd.error_model_matrices(st.lat_rad, st.height_m, st.vel_ned_mps, f_n, rot,
                                       self.settings.error_model)
        self.P = sd.propagate_covariance(self.P, F, G, self.Qc, self._acc_dt)
        self._acc_dt = 0.0
        self._acc_f[:] = 0.0

    def _update(self, nu, H, R) -> bool:
        self.flush()
        nu, H, R = np.atleast_1d(nu), np.atleast_2d(H), np.atleast_2d(R)
        S = H @ self.P @ H.T + R
        d2 = float(nu @ np.linalg.solve(S, nu))
        if d2 > (self.settings.innovation_gate_sigma**2) * nu.size:
            self.gated += 1
            return False
        K = np.linalg.solve(S, H @ self.P).T
        dx = K @ nu
        ikh = np.eye(sd.N_STATES) - K @ H
        self.P = ikh @ self.P @ ikh.T + K @ R @ K.T
        self._feedback(dx)
        return True

    def _feedback(self, dx) -> None:
        st = self.ins.state
        r_m, r_n = radii_of_curvature_m(st.lat_rad)
        lat = st.lat_rad - dx[0] / (r_m + st.height_m)
        lon = st.lon_rad - dx[1] / ((r_n + st.height_m) * math.cos(st.lat_rad))
        h = st.height_m + dx[2]
        vel = st.vel_ned_mps - dx[3:6]
        q = quat_normalize(quat_multiply(rotvec_to_quat(-dx[6:9]), st.quat_wxyz_frd2ned))
        self.ins.state = sd.NavState(lat, lon, h, vel, q)
        self.accel_bias += dx[9:12]
        self.gyro_bias += dx[12:15]

    def update_position(self, lat_rad, lon_rad, height_m, sigma_ned_m, dt_since_s=0.0) -> bool:
        st = self.ins.state
        r_m, r_n = radii_of_curvature_m(st.lat_rad)
        meas = np.array([(lat_rad - st.lat_rad) * (r_m + st.height_m),
                         (lon_rad - st.lon_rad) * (r_n + st.height_m) * math.cos(st.lat_rad),
                         -(height_m - st.height_m)]) + st.vel_ned_mps * dt_since_s
        H = np.zeros((3, sd.N_STATES))
        H[:, 0:3] = np.eye(3)
        return self._update(-meas, H, np.diag(np.broadcast_to(np.asarray(sigma_ned_m, float),
                                                              (3,)) ** 2))

    def update_velocity(self, vel_ned_mps, sigma_mps, dt_since_s=0.0) -> bool:
        st = self.ins.state
        H = np.zeros((3, sd.N_STATES))
        H[:, 3:6] = np.eye(3)
        nu = st.vel_ned_mps - np.asarray(vel_ned_mps, float)
        return self._update(nu, H, np.diag(np.broadcast_to(np.asarray(sigma_mps, float),
                                                           (3,)) ** 2))

    def update_zupt(self) -> bool:
        st = self.ins.state
        H = np.zeros((3, sd.N_STATES))
        H[:, 3:6] = np.eye(3)
        return self._update(st.vel_ned_mps, H, np.eye(3) * self.settings.zupt_sigma_mps**2)

    def update_nhc(self) -> bool:
        st = self.ins.state
        rot = quat_to_rotmat(st.quat_wxyz_frd2ned)
        c = self.imu_to_car @ rot.T
        v_car = c @ st.vel_ned_mps
        H = np.zeros((2, sd.N_STATES))
        H[:, 3:6] = c[1:3]
        H[:, 6:9] = (c @ _skew(st.vel_ned_mps))[1:3]
        return self._update(v_car[1:3], H, np.eye(2) * self.settings.nhc_sigma_mps**2)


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
    out = []
    used = 0
    for k in range(k_start + 1, t.size):
        ekf.predict(t[k] - t[k - 1], gyro[k], accel[k])
        while gi < g_t.size and g_t[gi] <= t[k]:
            if gnss.num_sats[gi] >= s.min_satellites and np.isfinite(gnss.lat_rad[gi]):
                lag = t[k] - g_t[gi]
                ok = ekf.update_position(gnss.lat_rad[gi], gnss.lon_rad[gi], gnss.height_m[gi],
                                         gnss.sigma_pos_m[gi], lag)
                if np.all(np.isfinite(gnss.vel_ned_mps[gi])):
                    ok |= ekf.update_velocity(gnss.vel_ned_mps[gi], gnss.sigma_vel_mps[gi], lag)
                used += int(ok)
            gi += 1
        if (k - k_start) % nhc_every == 0:
            if s.zupt and rest[k]:
                ekf.update_zupt()
            elif s.nhc:
                ekf.update_nhc()
        if (k - k_start) % every == 0:
            ekf.flush()
            st = ekf.state
            out.append((t[k], st.lat_rad, st.lon_rad, st.height_m, *st.vel_ned_mps,
                        *st.quat_wxyz_frd2ned, *np.sqrt(np.diag(ekf.P)[0:3]), *ekf.accel_bias,
                        *ekf.gyro_bias))
    o = np.array(out).reshape(-1, 20)
    return LooseResult(o[:, 0], o[:, 1], o[:, 2], o[:, 3], o[:, 4:7], o[:, 7:11], o[:, 11:14],
                       o[:, 14:17], o[:, 17:20], used)

