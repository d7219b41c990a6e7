"""Classical strapdown INS in local-level NED and its 15-state error model (THESIS_NOTES §2.4,
thesis §3.4; discretisation of THESIS_NOTES §5.1 / Appendix C).

Public API::

    NavState(lat_rad, lon_rad, height_m, vel_ned_mps (3,), quat_wxyz_frd2ned (4,))
    mechanize_ned(t_s, gyro_frd_radps, accel_frd_mps2, state0, gyro_bias_frd_radps=0,
                  accel_bias_frd_mps2=0, quat_wxyz_frd2ned=None) -> Trajectory     (batch, numba)
    StrapdownNed(state0).update(dt_s, gyro_frd_radps, accel_frd_mps2)             (streaming)
    align_static(gyro_frd_radps, accel_frd_mps2, lat_rad, heading_rad) -> Alignment
    ErrorModel (sensor spec), error_model_matrices(...) -> (F, G), noise_psd(model) -> Qc,
    discretize(F, G, Qc, dt_s) -> (Phi, Qd), propagate_covariance(P, F, G, Qc, dt_s) -> P
    static_error_covariance(P0, lat_rad, height_m, quat_wxyz_frd2ned, model, duration_s, dt_s)

Mechanisation (navigation frame n = local NED, body b = FRD; rates in rad/s, specific force in
m/s², at rest ``f_z = −g``):

- attitude: ``q ← q(−ω_in·dt) ∘ q ∘ q(ω_ib·dt)`` with ``ω_in = ω_ie + ω_en`` (Earth rate and
  transport rate, :mod:`estimators.earth`), rotation-vector increments (exact for a constant rate);
- velocity: ``v̇ = R_b2n·f − (2ω_ie + ω_en) × v + g(φ, h)`` (Coriolis, Somigliana gravity), with the
  specific force rotated by the mid-interval attitude;
- position: ``φ̇ = v_N/(R_M + h)``, ``λ̇ = v_E/((R_N + h) cos φ)``, ``ḣ = −v_D`` (trapezoidal in v).

C-INS = this mechanisation with the gyro attitude; E-INS = the same velocity/position integration
with the attitude given as an input (``quat_wxyz_frd2ned``, e.g. the drift-free filter's, thesis
§6.3.2.1): then the gyros are not used.

15-state error model, state order and units (``δx = estimate − truth``)::

    0:3   δp  position error, local NED metres (north, east, down)
    3:6   δv  velocity error, NED m/s
    6:9   ψ   attitude error, NED rad: R_est = (I + [ψ×])·R_true
    9:12  b_a accelerometer bias not yet compensated, FRD m/s²   (first-order Gauss–Markov)
    12:15 b_g gyro bias not yet compensated, FRD rad/s            (first-order Gauss–Markov)

    δṗ = δv                                        (curvature terms neglected, < 1e-6 /s)
    δv̇ = −[fⁿ×]ψ + R·b_a − (2ω_ie + ω_en)×δv + (2g/R₀)·δp_D·e_D + R·n_a
    ψ̇  = −ω_in×ψ + R·b_g + R·n_g
    ḃ  = −b/τ + w,  E[w wᵀ] = 2σ²/τ

The scale factors (thesis: negligible, Fig. 3.17) are not states. Noise inputs of ``G`` (15×12):
accelerometer white noise, gyro white noise, accelerometer GM driver, gyro GM driver; ``Qc`` holds
their power spectral densities (``N²`` for a white-noise density N in unit/√Hz, ``2σ²/τ`` for a GM
of steady-state σ and correlation time τ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np

from estimators import earth as _earth
from estimators.earth import (
    EARTH_RATE_RADPS,
    WGS84_A_M,
    WGS84_E2,
    earth_rate_ned_radps,
    normal_gravity_mps2,
    transport_rate_ned_radps,
)
from estimators.frames import quat_to_rotmat

N_STATES = 15
IDX_POS, IDX_VEL, IDX_ATT, IDX_BA, IDX_BG = 0, 3, 6, 9, 12
STATE_NAMES = ("dp_n_m", "dp_e_m", "dp_d_m", "dv_n_mps", "dv_e_mps", "dv_d_mps",
               "psi_n_rad", "psi_e_rad", "psi_d_rad", "ba_x_mps2", "ba_y_mps2", "ba_z_mps2",
               "bg_x_radps", "bg_y_radps", "bg_z_radps")


@dataclass
class NavState:
    """Navigation state: geodetic position (rad, rad, ellipsoidal m), NED velocity (m/s),
    attitude quaternion body FRD → NED (w, x, y, z)."""

    lat_rad: float
    lon_rad: float
    height_m: float
    vel_ned_mps: np.ndarray
    quat_wxyz_frd2ned: np.ndarray

    def as_array(self) -> np.ndarray:
        return np.concatenate([[self.lat_rad, self.lon_rad, self.height_m],
                               np.asarray(self.vel_ned_mps, float),
                               np.asarray(self.quat_wxyz_frd2ned, float)])

    @classmethod
    def from_array(cls, x) -> NavState:
        x = np.asarray(x, float)
        return cls(float(x[0]), float(x[1]), float(x[2]), x[3:6].copy(), x[6:10].copy())


class Trajectory(NamedTuple):
    """Batch mechanisation output at every input sample (N,): geodetic position, NED velocity,
    attitude (N, 4) body FRD → NED."""

    lat_rad: np.ndarray
    lon_rad: np.ndarray
    height_m: np.ndarray
    vel_ned_mps: np.ndarray
    quat_wxyz_frd2ned: np.ndarray


# ------------------------------------------------------------------------------------------
# compiled mechanisation
# ------------------------------------------------------------------------------------------
@numba.njit(cache=True, inline="always")
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@numba.njit(cache=True, inline="always")
def _rv2q(x, y, z):
    ang = math.sqrt(x * x + y * y + z * z)
    if ang < 1e-12:
        return 1.0, 0.5 * x, 0.5 * y, 0.5 * z
    s = math.sin(0.5 * ang) / ang
    return math.cos(0.5 * ang), x * s, y * s, z * s


@numba.njit(cache=True, inline="always")
def _rot(q0, q1, q2, q3, vx, vy, vz):
    r00 = 1.0 - 2.0 * (q2 * q2 + q3 * q3)
    r01 = 2.0 * (q1 * q2 - q0 * q3)
    r02 = 2.0 * (q1 * q3 + q0 * q2)
    r10 = 2.0 * (q1 * q2 + q0 * q3)
    r11 = 1.0 - 2.0 * (q1 * q1 + q3 * q3)
    r12 = 2.0 * (q2 * q3 - q0 * q1)
    r20 = 2.0 * (q1 * q3 - q0 * q2)
    r21 = 2.0 * (q2 * q3 + q0 * q1)
    r22 = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    return (r00 * vx + r01 * vy + r02 * vz, r10 * vx + r11 * vy + r12 * vz,
            r20 * vx + r21 * vy + r22 * vz)


_SOM_K = float(_earth._SOMIGLIANA_K)
_H1 = 2.0 / WGS84_A_M * (1.0 + _earth.WGS84_F + float(_earth._M_RATIO))
_H2 = 2.0 / WGS84_A_M * 2.0 * _earth.WGS84_F
_GE = _earth.GAMMA_EQUATOR_MPS2


@numba.njit(cache=True)
def _gravity(lat, h):
    """Same Somigliana formula as :func:`estimators.earth.normal_gravity_mps2` (scalar)."""
    s2 = math.sin(lat) ** 2
    g0 = _GE * (1.0 + _SOM_K * s2) / math.sqrt(1.0 - WGS84_E2 * s2)
    return g0 * (1.0 - (_H1 - _H2 * s2) * h + 3.0 * h * h / WGS84_A_M**2)


@numba.njit(cache=True)
def mech_step(x, gyro, accel, dt, ext_q, use_ext):
    """One mechanisation step in place. ``x`` = [lat, lon, h, vN, vE, vD, qw, qx, qy, qz];
    ``gyro`` ω_ib FRD rad/s and ``accel`` f FRD m/s² already bias-compensated; ``ext_q`` the
    attitude at the end of the step when ``use_ext`` (E-INS)."""
    lat, h = x[0], x[2]
    vn, ve, vd = x[3], x[4], x[5]
    sl, cl = math.sin(lat), math.cos(lat)
    w = math.sqrt(1.0 - WGS84_E2 * sl * sl)
    rm = WGS84_A_M * (1.0 - WGS84_E2) / (w * w * w)
    rn = WGS84_A_M / w
    wie_n, wie_d = EARTH_RATE_RADPS * cl, -EARTH_RATE_RADPS * sl
    wen_n = ve / (rn + h)
    wen_e = -vn / (rm + h)
    wen_d = -ve * sl / cl / (rn + h)
    q0, q1, q2, q3 = x[6], x[7], x[8], x[9]
    if use_ext:
        p0, p1, p2, p3 = ext_q[0], ext_q[1], ext_q[2], ext_q[3]
    else:
        b0, b1, b2, b3 = _rv2q(gyro[0] * dt, gyro[1] * dt, gyro[2] * dt)
        p0, p1, p2, p3 = _qmul(q0, q1, q2, q3, b0, b1, b2, b3)
        n0, n1, n2, n3 = _rv2q(-(wie_n + wen_n) * dt, -wen_e * dt, -(wie_d + wen_d) * dt)
        p0, p1, p2, p3 = _qmul(n0, n1, n2, n3, p0, p1, p2, p3)
        nq = math.sqrt(p0 * p0 + p1 * p1 + p2 * p2 + p3 * p3)
        p0, p1, p2, p3 = p0 / nq, p1 / nq, p2 / nq, p3 / nq
    # mid-interval attitude (normalised average, fine at IMU rates)
    m0, m1, m2, m3 = q0 + p0, q1 + p1, q2 + p2, q3 + p3
    nm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2 + m3 * m3)
    fn, fe, fd = _rot(m0 / nm, m1 / nm, m2 / nm, m3 / nm, accel[0], accel[1], accel[2])
    g = _gravity(lat, h)
    cn, ce, cd = 2.0 * wie_n + wen_n, wen_e, 2.0 * wie_d + wen_d
    an = fn - (ce * vd - cd * ve)
    ae = fe - (cd * vn - cn * vd)
    ad = fd - (cn * ve - ce * vn) + g
    vn1, ve1, vd1 = vn + an * dt, ve + ae * dt, vd + ad * dt
    x[2] = h - 0.5 * (vd + vd1) * dt
    x[0] = lat + 0.5 * (vn + vn1) * dt / (rm + h)
    x[1] = x[1] + 0.5 * (ve + ve1) * dt / ((rn + h) * cl)
    x[3], x[4], x[5] = vn1, ve1, vd1
    x[6], x[7], x[8], x[9] = p0, p1, p2, p3


@numba.njit(cache=True)
def _mechanize(x, t, gyro, accel, bg, ba, ext, use_ext, out):
    out[0] = x
    g = np.empty(3)
    a = np.empty(3)
    for k in range(1, t.size):
        dt = t[k] - t[k - 1]
        for i in range(3):  # rectangular rule on the interval's end sample
            g[i] = gyro[k, i] - bg[i]
            a[i] = accel[k, i] - ba[i]
        mech_step(x, g, a, dt, ext[k], use_ext)
        out[k] = x


def mechanize_ned(t_s, gyro_frd_radps, accel_frd_mps2, state0: NavState,
                  gyro_bias_frd_radps=0.0, accel_bias_frd_mps2=0.0,
                  quat_wxyz_frd2ned=None) -> Trajectory:
    """Batch strapdown mechanisation (module docstring) from ``state0`` at ``t_s[0]``.

    ``gyro_bias``/``accel_bias`` (3,) are subtracted from the samples. With
    ``quat_wxyz_frd2ned`` (N, 4) the attitude is taken from it (E-INS) and the gyros are unused.
    """
    t = np.ascontiguousarray(t_s, dtype=float)
    gyro = np.ascontiguousarray(gyro_frd_radps, dtype=float)
    accel = np.ascontiguousarray(accel_frd_mps2, dtype=float)
    bg = np.broadcast_to(np.asarray(gyro_bias_frd_radps, float), (3,)).copy()
    ba = np.broadcast_to(np.asarray(accel_bias_frd_mps2, float), (3,)).copy()
    use_ext = quat_wxyz_frd2ned is not None
    ext = (np.ascontiguousarray(quat_wxyz_frd2ned, dtype=float) if use_ext
           else np.zeros((t.size, 4)))
    out = np.empty((t.size, 10))
    x = state0.as_array()
    if use_ext:
        x[6:10] = ext[0]
    _mechanize(x, t, gyro, accel, bg, ba, ext, use_ext, out)
    return Trajectory(out[:, 0], out[:, 1], out[:, 2], out[:, 3:6], out[:, 6:10])


class StrapdownNed:
    """Streaming mechanisation: ``update(dt_s, gyro_frd_radps, accel_frd_mps2)`` (compensated
    samples) advances ``state``; the same compiled step as :func:`mechanize_ned`."""

    def __init__(self, state0: NavState):
        self._x = state0.as_array()
        self._noq = np.zeros(4)

    @property
    def state(self) -> NavState:
        return NavState.from_array(self._x)

    @state.setter
    def state(self, value: NavState) -> None:
        self._x = value.as_array()

    def update(self, dt_s: float, gyro_frd_radps, accel_frd_mps2,
               quat_wxyz_frd2ned=None) -> None:
        ext = self._noq if quat_wxyz_frd2ned is None else np.asarray(quat_wxyz_frd2ned, float)
        mech_step(self._x, np.asarray(gyro_frd_radps, float), np.asarray(accel_frd_mps2, float),
                  float(dt_s), ext, quat_wxyz_frd2ned is not None)


# ------------------------------------------------------------------------------------------
# alignment
# ------------------------------------------------------------------------------------------
class Alignment(NamedTuple):
    """Static alignment: attitude (roll/pitch from levelling, heading given), turn-on gyro bias
    (mean rate minus the Earth rate in body axes), vertical accelerometer bias (``|f| − g``
    along the vertical; the horizontal biases are absorbed by the levelling tilt)."""

    quat_wxyz_frd2ned: np.ndarray
    gyro_bias_frd_radps: np.ndarray
    accel_bias_frd_mps2: np.ndarray


def align_static(gyro_frd_radps, accel_frd_mps2, lat_rad: float, heading_rad: float,
                 height_m: float = 0.0) -> Alignment:
    """Initial alignment over a window at rest (THESIS_NOTES §2.2 levelling in FRD:
    ``φ = atan2(−f_y, −f_z)``, ``θ = atan2(f_x, sqrt(f_y² + f_z²))``). MEMS gyros cannot
    gyrocompass: the heading is an input (magnetometer, attitude filter or GPS course)."""
    from estimators.frames import euler_zyx_to_quat

    f = np.mean(np.asarray(accel_frd_mps2, float), axis=0)
    w = np.mean(np.asarray(gyro_frd_radps, float), axis=0)
    roll = math.atan2(-f[1], -f[2])
    pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
    q = euler_zyx_to_quat(roll, pitch, heading_rad)
    rot = quat_to_rotmat(q)
    w_ie_b = rot.T @ earth_rate_ned_radps(lat_rad)
    g = float(normal_gravity_mps2(lat_rad, height_m))
    up_b = rot.T @ np.array([0.0, 0.0, -1.0])
    accel_bias = (np.linalg.norm(f) - g) * up_b
    return Alignment(q, w - w_ie_b, accel_bias)


# ------------------------------------------------------------------------------------------
# error model
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ErrorModel:
    """Sensor error specification of the 15-state model (an IMU datasheet / the thesis's
    Table 3.1–3.2 figures; white-noise densities in unit/√Hz, GM σ steady state)."""

    accel_noise_density_mps2_rthz: float = 0.001
    gyro_noise_density_radps_rthz: float = math.radians(0.1)
    accel_bias_sigma_mps2: float = 0.02
    accel_bias_tau_s: float = 300.0
    gyro_bias_sigma_radps: float = math.radians(0.05)
    gyro_bias_tau_s: float = 200.0


def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def error_model_matrices(lat_rad: float, height_m: float, vel_ned_mps, specific_force_ned_mps2,
                         rot_b2n, model: ErrorModel = ErrorModel()
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time ``F`` (15×15) and noise-input ``G`` (15×12) at one operating point
    (module docstring for the state order and equations)."""
    v = np.asarray(vel_ned_mps, float)
    f_n = np.asarray(specific_force_ned_mps2, float)
    rot = np.asarray(rot_b2n, float)
    w_ie = earth_rate_ned_radps(lat_rad)
    w_en = transport_rate_ned_radps(lat_rad, height_m, v)
    g = float(normal_gravity_mps2(lat_rad, height_m))
    F = np.zeros((N_STATES, N_STATES))
    F[0:3, 3:6] = np.eye(3)
    F[3:6, 3:6] = -_skew(2.0 * w_ie + w_en)
    F[3:6, 6:9] = -_skew(f_n)
    F[3:6, 9:12] = rot
    F[5, 2] = 2.0 * g / WGS84_A_M
    F[6:9, 6:9] = -_skew(w_ie + w_en)
    F[6:9, 12:15] = rot
    F[9:12, 9:12] = -np.eye(3) / model.accel_bias_tau_s
    F[12:15, 12:15] = -np.eye(3) / model.gyro_bias_tau_s
    G = np.zeros((N_STATES, 12))
    G[3:6, 0:3] = rot
    G[6:9, 3:6] = rot
    G[9:12, 6:9] = np.eye(3)
    G[12:15, 9:12] = np.eye(3)
    return F, G


def noise_psd(model: ErrorModel = ErrorModel()) -> np.ndarray:
    """``Qc`` (12×12): PSDs of the noise inputs of :func:`error_model_matrices`."""
    m = model
    return np.diag(np.repeat([m.accel_noise_density_mps2_rthz**2,
                              m.gyro_noise_density_radps_rthz**2,
                              2.0 * m.accel_bias_sigma_mps2**2 / m.accel_bias_tau_s,
                              2.0 * m.gyro_bias_sigma_radps**2 / m.gyro_bias_tau_s], 3))


def discretize(F, G, Qc, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """``Φ = I + F·dt + (F·dt)²/2`` and ``Q_k = ½(Φ·G Qc Gᵀ·Φᵀ + G Qc Gᵀ)·dt`` (THESIS_NOTES §5.1,
    trapezoidal form of ``Q_k ≈ G Q Gᵀ Ts``; sub-divide ``dt`` when F varies)."""
    fd = np.asarray(F) * dt_s
    phi = np.eye(fd.shape[0]) + fd + 0.5 * fd @ fd
    gqg = G @ Qc @ G.T
    return phi, 0.5 * (phi @ gqg @ phi.T + gqg) * dt_s


def propagate_covariance(P, F, G, Qc, dt_s: float) -> np.ndarray:
    """One covariance step ``Φ P Φᵀ + Q_k``."""
    phi, qd = discretize(F, G, Qc, dt_s)
    return phi @ P @ phi.T + qd


def initial_covariance_after_alignment(model: ErrorModel, align_s: float) -> np.ndarray:
    """Error covariance right after a static alignment of ``align_s`` seconds: the levelling tilt
    absorbs the horizontal accelerometer bias (position/velocity/tilt errors start at zero and the
    horizontal ``b_a`` residual is the in-run change only); the gyro and vertical accelerometer
    bias estimates carry the white-noise mean over the window (σ = N/√T)."""
    P = np.zeros((N_STATES, N_STATES))
    P[11, 11] = model.accel_noise_density_mps2_rthz**2 / align_s
    P[12:15, 12:15] = np.eye(3) * model.gyro_noise_density_radps_rthz**2 / align_s
    return P


def static_error_covariance(P0, lat_rad: float, height_m: float, quat_wxyz_frd2ned,
                            model: ErrorModel = ErrorModel(), duration_s: float = 60.0,
                            dt_s: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Covariance propagation of a stationary INS: times (M,) and covariances (M, 15, 15).

    The operating point is fixed (v = 0, ``fⁿ = −g e_D``), so Φ and Q_k are computed once."""
    rot = quat_to_rotmat(np.asarray(quat_wxyz_frd2ned, float))
    g = float(normal_gravity_mps2(lat_rad, height_m))
    F, G = error_model_matrices(lat_rad, height_m, np.zeros(3), np.array([0.0, 0.0, -g]), rot,
                                model)
    phi, qd = discretize(F, G, noise_psd(model), dt_s)
    n = int(round(duration_s / dt_s))
    out = np.empty((n + 1, N_STATES, N_STATES))
    P = np.array(P0, float)
    out[0] = P
    for k in range(n):
        P = phi @ P @ phi.T + qd
        out[k + 1] = P
    return np.arange(n + 1) * dt_s, out


# ------------------------------------------------------------------------------------------
# compiled error model (same equations as error_model_matrices / propagate_covariance, for the
# per-interval covariance step of the loose EKF)
# ------------------------------------------------------------------------------------------
_E2 = WGS84_E2
_A = WGS84_A_M
_FLAT = _earth.WGS84_F
_MR = float(_earth._M_RATIO)


@numba.njit(cache=True)
def gravity_nb(lat_rad, height_m):
    """:func:`estimators.earth.normal_gravity_mps2` for scalars, written term by term like it."""
    s2 = math.sin(lat_rad) ** 2
    g0 = _GE * (1.0 + _SOM_K * s2) / math.sqrt(1.0 - _E2 * s2)
    corr = (1.0 - 2.0 / _A * (1.0 + _FLAT + _MR - 2.0 * _FLAT * s2) * height_m
            + 3.0 * height_m**2 / _A**2)
    return g0 * corr


@numba.njit(cache=True)
def radii_nb(lat_rad):
    """:func:`estimators.earth.radii_of_curvature_m` for a scalar: (R_M, R_N) m."""
    s2 = math.sin(lat_rad) ** 2
    w = math.sqrt(1.0 - _E2 * s2)
    return _A * (1.0 - _E2) / w**3, _A / w


@numba.njit(cache=True)
def rotmat_nb(q, rot):
    """:func:`estimators.frames.quat_to_rotmat` of one quaternion (w, x, y, z) into ``rot``."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    rot[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    rot[0, 1] = 2.0 * (x * y - w * z)
    rot[0, 2] = 2.0 * (x * z + w * y)
    rot[1, 0] = 2.0 * (x * y + w * z)
    rot[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    rot[1, 2] = 2.0 * (y * z - w * x)
    rot[2, 0] = 2.0 * (x * z - w * y)
    rot[2, 1] = 2.0 * (y * z + w * x)
    rot[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@numba.njit(cache=True)
def error_model_fill(F, G, lat_rad, height_m, vel_ned_mps, f_n, rot, accel_bias_tau_s,
                     gyro_bias_tau_s):
    """Compiled :func:`error_model_matrices`: fills ``F`` (15×15) and ``G`` (15×12) (zeroed)."""
    F[:, :] = 0.0
    G[:, :] = 0.0
    sl, cl = math.sin(lat_rad), math.cos(lat_rad)
    r_m, r_n = radii_nb(lat_rad)
    vn, ve = vel_ned_mps[0], vel_ned_mps[1]
    wie0, wie2 = EARTH_RATE_RADPS * cl, -EARTH_RATE_RADPS * sl
    wen0 = ve / (r_n + height_m)
    wen1 = -vn / (r_m + height_m)
    wen2 = -ve * math.tan(lat_rad) / (r_n + height_m)
    a0, a1, a2 = 2.0 * wie0 + wen0, wen1, 2.0 * wie2 + wen2  # −[a×]
    b0, b1, b2 = wie0 + wen0, wen1, wie2 + wen2  # −[b×]
    for i in range(3):
        F[i, 3 + i] = 1.0
        F[9 + i, 9 + i] = -1.0 / accel_bias_tau_s
        F[12 + i, 12 + i] = -1.0 / gyro_bias_tau_s
        G[9 + i, 6 + i] = 1.0
        G[12 + i, 9 + i] = 1.0
        for j in range(3):
            F[3 + i, 9 + j] = rot[i, j]
            F[6 + i, 12 + j] = rot[i, j]
            G[3 + i, j] = rot[i, j]
            G[6 + i, 3 + j] = rot[i, j]
    F[3, 4], F[3, 5], F[4, 3], F[4, 5], F[5, 3], F[5, 4] = a2, -a1, -a2, a0, a1, -a0
    F[3, 7], F[3, 8], F[4, 6] = f_n[2], -f_n[1], -f_n[2]
    F[4, 8], F[5, 6], F[5, 7] = f_n[0], f_n[1], -f_n[0]
    F[6, 7], F[6, 8], F[7, 6], F[7, 8], F[8, 6], F[8, 7] = b2, -b1, -b2, b0, b1, -b0
    F[5, 2] = 2.0 * gravity_nb(lat_rad, height_m) / _A


@numba.njit(cache=True)
def propagate_covariance_nb(P, F, G, Qc, dt_s):
    """Compiled :func:`propagate_covariance` (``Φ P Φᵀ + Q_k``, :func:`discretize`), in place."""
    n = F.shape[0]
    fd = F * dt_s
    phi = np.eye(n) + fd + np.dot(0.5 * fd, fd)
    gqg = np.dot(np.dot(G, Qc), G.T.copy())
    phit = phi.T.copy()
    qd = 0.5 * (np.dot(np.dot(phi, gqg), phit) + gqg) * dt_s
    P[:, :] = np.dot(np.dot(phi, P), phit) + qd
