"""Quaternion strapdown attitude (thesis §3.2, Appendix B) and static gyro-bias estimation.

Body frame FRD, navigation frame NED, quaternions (w, x, y, z) body→NED. The gyro output is taken
as the rate of the body w.r.t. NED (Earth and transport rates are below MEMS noise, eq. 3.23).

Edwards' update (Appendix B): angular increment ``Θ_k = ω_k·Ts`` over ``(t_{k−1}, t_k]``,
coning correction ``Θc = Θ_k + (1/12)·Θ_{k−1} × Θ_k``,
``q_k = q_{k−1} ∘ [cos(|Θc|/2), Θc/|Θc|·sin(|Θc|/2)]``, then normalisation (eq. 3.9 integrated
exactly for a constant rate).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "StaticBias",
    "detect_rest",
    "edwards_update",
    "estimate_static_gyro_bias",
    "integrate_gyro",
]


@numba.njit(cache=True, inline="always")
def _quat_mul_rotvec(qw, qx, qy, qz, tx, ty, tz):
    """``q ∘ exp(Θ/2)`` for a rotation vector Θ (rad), normalised."""
    angle = math.sqrt(tx * tx + ty * ty + tz * tz)
    if angle < 1e-8:
        k = 0.5 - angle * angle / 48.0
    else:
        k = math.sin(0.5 * angle) / angle
    pw = math.cos(0.5 * angle)
    px, py, pz = k * tx, k * ty, k * tz
    rw = qw * pw - qx * px - qy * py - qz * pz
    rx = qw * px + qx * pw + qy * pz - qz * py
    ry = qw * py - qx * pz + qy * pw + qz * px
    rz = qw * pz + qx * py - qy * px + qz * pw
    n = math.sqrt(rw * rw + rx * rx + ry * ry + rz * rz)
    return rw / n, rx / n, ry / n, rz / n


def edwards_update(
    quat_wxyz: np.ndarray, dtheta_frd_rad: np.ndarray, dtheta_prev_frd_rad: np.ndarray
) -> np.ndarray:
    """One Edwards step: ``q ∘ exp((Θ + Θ*×Θ/12)/2)``, normalised (Appendix B).

    ``dtheta_frd_rad`` is this epoch's angular increment, ``dtheta_prev_frd_rad`` the previous one
    (zeros at the first epoch).
    """
    q = np.asarray(quat_wxyz, dtype=float)
    th = np.asarray(dtheta_frd_rad, dtype=float)
    th_c = th + np.cross(np.asarray(dtheta_prev_frd_rad, dtype=float), th) / 12.0
    return np.array(_quat_mul_rotvec(q[0], q[1], q[2], q[3], th_c[0], th_c[1], th_c[2]))


@numba.njit(cache=True)
def _integrate(gyro, dt, q0, bias, coning):
    n = gyro.shape[0]
    out = np.empty((n, 4))
    qw, qx, qy, qz = q0[0], q0[1], q0[2], q0[3]
    px = py = pz = 0.0
    for k in range(n):
        tx = (gyro[k, 0] - bias[0]) * dt[k]
        ty = (gyro[k, 1] - bias[1]) * dt[k]
        tz = (gyro[k, 2] - bias[2]) * dt[k]
        if coning:
            cx = tx + (py * tz - pz * ty) / 12.0
            cy = ty + (pz * tx - px * tz) / 12.0
            cz = tz + (px * ty - py * tx) / 12.0
        else:
            cx, cy, cz = tx, ty, tz
        qw, qx, qy, qz = _quat_mul_rotvec(qw, qx, qy, qz, cx, cy, cz)
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = qw, qx, qy, qz
        px, py, pz = tx, ty, tz
    return out


def integrate_gyro(
    t_s: np.ndarray,
    gyro_frd_radps: np.ndarray,
    quat0_wxyz: np.ndarray,
    gyro_bias_frd_radps: np.ndarray | None = None,
    coning: bool = True,
) -> np.ndarray:
    """Strapdown attitude over arrays (Edwards + coning, compiled).

    ``t_s`` (N,) sample times, ``gyro_frd_radps`` (N, 3). Sample k's rate acts over
    ``(t_{k−1}, t_k]``; ``quat0_wxyz`` is the attitude at ``t_0`` (the first sample adds nothing).
    Returns body→NED quaternions (N, 4) at every ``t_k``.
    """
    t = np.asarray(t_s, dtype=float)
    gyro = np.ascontiguousarray(gyro_frd_radps, dtype=float)
    dt = np.empty_like(t)
    dt[0] = 0.0
    dt[1:] = np.diff(t)
    bias = np.zeros(3) if gyro_bias_frd_radps is None else np.asarray(gyro_bias_frd_radps, float)
    q0 = np.asarray(quat0_wxyz, dtype=float)
    return _integrate(gyro, dt, q0 / np.linalg.norm(q0), bias, coning)


def detect_rest(
    t_s: np.ndarray,
    gyro_frd_radps: np.ndarray,
    accel_frd_mps2: np.ndarray,
    window_s: float = 0.5,
    gyro_std_max_radps: float = 0.03,
    accel_std_max_mps2: float = 0.05,
    gravity_mps2: float = 9.80665,
    accel_norm_tol_mps2: float = 0.3,
) -> np.ndarray:
    """Per-sample rest flag (moving-window test, thesis §4.4 ZUPT detection).

    At rest when, over a centred window of ``window_s``: the std of every gyro axis is below
    ``gyro_std_max_radps`` (≈ 1.7× the 100 Hz MTi noise of 0.1 °/s/√Hz·√100 ≈ 0.0175 rad/s), the
    std of every accelerometer axis below ``accel_std_max_mps2``, and the mean specific-force
    norm within ``accel_norm_tol_mps2`` of g. The gyro *mean* is not tested (it holds the bias).
    """
    t = np.asarray(t_s, dtype=float)
    gyro = np.asarray(gyro_frd_radps, dtype=float)
    acc = np.asarray(accel_frd_mps2, dtype=float)
    n = t.size
    if n == 0:
        return np.zeros(0, dtype=bool)
    dt = float(np.median(np.diff(t))) if n > 1 else 0.01
    half = max(1, int(round(0.5 * window_s / dt)))

    def moving(x):
        c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
        lo = np.clip(np.arange(n) - half, 0, n)
        hi = np.clip(np.arange(n) + half + 1, 0, n)
        return (c[hi] - c[lo]) / (hi - lo)[:, None]

    def moving_std(x):
        mean = moving(x)
        return np.sqrt(np.maximum(moving(x * x) - mean * mean, 0.0)), mean

    g_std, _ = moving_std(gyro)
    a_std, a_mean = moving_std(acc)
    norm_ok = np.abs(np.linalg.norm(a_mean, axis=1) - gravity_mps2) < accel_norm_tol_mps2
    return (
        (g_std.max(axis=1) < gyro_std_max_radps)
        & (a_std.max(axis=1) < accel_std_max_mps2)
        & norm_ok
    )


class StaticBias(NamedTuple):
    """Static gyro bias estimate from the initial rest period."""

    gyro_bias_frd_radps: np.ndarray
    gyro_bias_sigma_frd_radps: np.ndarray
    rest_end_s: float
    n_samples: int


def estimate_static_gyro_bias(
    t_s: np.ndarray,
    gyro_frd_radps: np.ndarray,
    accel_frd_mps2: np.ndarray,
    max_duration_s: float = 10.0,
    min_duration_s: float = 1.0,
    **rest_kwargs,
) -> StaticBias | None:
    """Turn-on gyro bias as the mean rate over the initial rest period (thesis §3.3, §4.4).

    Uses the samples from the start up to the first non-rest sample (at most ``max_duration_s``).
    Returns None when the recording does not start with at least ``min_duration_s`` of rest.
    The σ is the standard error of the mean (white-noise assumption).
    """
    t = np.asarray(t_s, dtype=float)
    gyro = np.asarray(gyro_frd_radps, dtype=float)
    rest = detect_rest(t, gyro, accel_frd_mps2, **rest_kwargs)
    moving = np.flatnonzero(~rest)
    end = int(moving[0]) if moving.size else t.size
    end = min(end, int(np.searchsorted(t, t[0] + max_duration_s, side="right")))
    if end < 2 or t[end - 1] - t[0] < min_duration_s:
        return None
    seg = gyro[:end]
    return StaticBias(
        gyro_bias_frd_radps=seg.mean(axis=0),
        gyro_bias_sigma_frd_radps=seg.std(axis=0, ddof=1) / math.sqrt(end),
        rest_end_s=float(t[end - 1]),
        n_samples=end,
    )
