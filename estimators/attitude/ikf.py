"""Inclination Kalman filter (IKF), 16 states (thesis §4.3.1, eq. 4.8–4.18) — compiled kernels.

State ``x`` (16,): quaternion body(FRD)→NED ``q`` (w, x, y, z) [0:4], gyro bias ``b_ω`` rad/s
[4:7], true body rate ``ω`` rad/s [7:10], accelerometer bias ``b_a`` m/s² [10:13], true (user,
non-gravitational) acceleration ``a`` m/s² in FRD [13:16].

Process (per step ``Ts``; the rate states are predicted and updated with the gyro sample of the
interval *before* the quaternion is propagated with them, so sample k's rate drives
``(t_{k−1}, t_k]`` exactly as in the strapdown — no one-sample lag):
- ``q_{k+1} = q_k ∘ exp(½ω_k Ts)`` — eq. 4.8 ``(I + ½Ω(ω)Ts)q`` integrated exactly for constant
  ω; Jacobian ``∂q/∂ω = (Ts/2)·Ξ(q)``;
- ``ω, a``: first-order Gauss–Markov ``x_{k+1} = e^{−βTs}x_k + w``,
  ``var(w) = σ²(1 − e^{−2βTs})`` with σ the steady-state std (eq. 4.9–4.14);
- ``b_ω, b_a``: the same driving noise ``var(w) = σ²(1 − e^{−2βTs})`` (the in-run GM part), but
  the mean is *not* decayed: a bias is a turn-on random constant plus the in-run process, and a
  decay towards zero would pull a correctly estimated turn-on bias away (by Ts/τ per step).
Measurements (sequential scalar updates, each relinearised at the current estimate):
- gyro ``ω_meas = ω + b_ω + n`` (eq. 4.15);
- accelerometer ``f = a + R_n2b(q)·(0, 0, −g) + b_a + n`` (eq. 4.16), optionally with the
  quaternion gain projected off the heading direction (our choice: gravity does not observe
  heading, and letting mis-modelled user accelerations rotate the heading made the IKF heading
  drift several times faster than the gyro alone);
- quaternion norm pseudo-measurement ``|q|² = 1`` (eq. 4.17), followed by a renormalisation;
- optional direct rate measurements ``ω_i = value`` (zero-rate update at rest, §4.4; the
  magnetometer-derived rates of the single-gyro design, eq. 4.26–4.28).

All kernels work in place on ``x`` (16,) and ``P`` (16, 16); ``work`` is a (16,) scratch array.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = [
    "IKF_STATE_SIZE",
    "ikf_init",
    "ikf_predict",
    "ikf_propagate_quat",
    "ikf_update_accel",
    "ikf_update_gravity_nav",
    "ikf_update_gyro",
    "ikf_update_norm",
    "ikf_update_rate",
    "ikf_update_rate_keep_heading",
    "ikf_decouple_heading",
    "quat_error_cov",
]

IKF_STATE_SIZE = 16
Q0, BG0, W0, BA0, A0 = 0, 4, 7, 10, 13


@numba.njit(cache=True)
def _innovation_variance(P, idx, hv, nnz, r, ph):
    """``ph = P·hᵀ`` for a sparse row ``h`` (indices ``idx[:nnz]``, values ``hv``) and the
    innovation variance ``s = h·P·hᵀ + r``."""
    n = P.shape[0]
    for i in range(n):
        acc = 0.0
        for m in range(nnz):
            acc += P[i, idx[m]] * hv[m]
        ph[i] = acc
    s = r
    for m in range(nnz):
        s += hv[m] * ph[idx[m]]
    return s


@numba.njit(cache=True)
def _scalar_update(x, P, idx, hv, nnz, innov, r, ph):
    """Sequential scalar EKF update with a sparse measurement row (indices ``idx[:nnz]``)."""
    n = x.shape[0]
    s = _innovation_variance(P, idx, hv, nnz, r, ph)
    if s <= 0.0:
        return 0.0
    inv_s = 1.0 / s
    for i in range(n):
        x[i] += ph[i] * inv_s * innov
    for i in range(n):
        ki = ph[i] * inv_s
        for j in range(i, n):
            v = P[i, j] - ki * ph[j]
            P[i, j] = v
            P[j, i] = v
    return s


@numba.njit(cache=True)
def _scalar_update_tilt_only(x, P, idx, hv, nnz, innov, r, ph, project_bias=True):
    """Scalar update whose quaternion gain is projected orthogonally to a rotation about the NED
    down axis (heading) and (``project_bias``) whose gyro-bias gain is projected off the
    body-frame vertical, with the Joseph form (valid for a sub-optimal gain):
    ``P ← P − k·phᵀ − ph·kᵀ + s·k·kᵀ``."""
    n = x.shape[0]
    s = _innovation_variance(P, idx, hv, nnz, r, ph)
    if s <= 0.0:
        return 0.0
    k = np.empty(n)
    for i in range(n):
        k[i] = ph[i] / s
    # heading direction in q-space: ∂(qz(δ)∘q)/∂δ ∝ (−qz, −qy, qx, qw)
    v0, v1, v2, v3 = -x[3], -x[2], x[1], x[0]
    vv = v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3
    c = (v0 * k[0] + v1 * k[1] + v2 * k[2] + v3 * k[3]) / vv
    k[0] -= c * v0
    k[1] -= c * v1
    k[2] -= c * v2
    k[3] -= c * v3
    # the gyro-bias gain likewise loses its component along the body-frame vertical
    # u_b = R_n2b·e_down (third row of R_b2n): gravity does not observe the rate about it
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    u0 = 2.0 * (qx * qz - qw * qy)
    u1 = 2.0 * (qy * qz + qw * qx)
    u2 = 1.0 - 2.0 * (qx * qx + qy * qy)
    uu = u0 * u0 + u1 * u1 + u2 * u2
    if project_bias:
        c = (u0 * k[BG0] + u1 * k[BG0 + 1] + u2 * k[BG0 + 2]) / uu
        k[BG0] -= c * u0
        k[BG0 + 1] -= c * u1
        k[BG0 + 2] -= c * u2
    for i in range(n):
        x[i] += k[i] * innov
    for i in range(n):
        for j in range(i, n):
            v = P[i, j] - k[i] * ph[j] - ph[i] * k[j] + s * k[i] * k[j]
            P[i, j] = v
            P[j, i] = v
    return s


@numba.njit(cache=True)
def ikf_predict(x, P, dt, beta_bg, sig_bg, beta_w, sig_w, beta_ba, sig_ba, beta_a, sig_a, work):
    """Gauss–Markov time update of ``b_ω, ω, b_a, a`` over ``dt`` (the quaternion is propagated
    by :func:`ikf_propagate_quat` once the rate of the interval has been measured)."""
    e_bg = math.exp(-beta_bg * dt)
    e_w = math.exp(-beta_w * dt)
    e_ba = math.exp(-beta_ba * dt)
    e_a = math.exp(-beta_a * dt)
    d = work
    for i in range(4):
        d[i] = 1.0
    for i in range(3):
        d[BG0 + i] = 1.0  # biases: turn-on constant + in-run GM ⇒ mean not decayed
        d[W0 + i] = e_w
        d[BA0 + i] = 1.0
        d[A0 + i] = e_a
    for i in range(4, 16):
        x[i] *= d[i]
    for i in range(16):
        for j in range(i, 16):
            v = d[i] * P[i, j] * d[j]
            P[i, j] = v
            P[j, i] = v
    qb = sig_bg * sig_bg * (1.0 - e_bg * e_bg)
    qw_ = sig_w * sig_w * (1.0 - e_w * e_w)
    qba = sig_ba * sig_ba * (1.0 - e_ba * e_ba)
    qa = sig_a * sig_a * (1.0 - e_a * e_a)
    for i in range(3):
        P[BG0 + i, BG0 + i] += qb
        P[W0 + i, W0 + i] += qw_
        P[BA0 + i, BA0 + i] += qba
        P[A0 + i, A0 + i] += qa


@numba.njit(cache=True)
def ikf_propagate_quat(x, P, dt, q_var, work):
    """Quaternion time update ``q ← q ∘ exp(½ω·dt)`` (eq. 4.8, exact for constant ω) with
    ``F = [[A, C], [0, I]]`` on (q, ω): ``A`` the right-multiplication matrix of the increment,
    ``C = (dt/2)·Ξ(q)``; structure-exploiting ``F P Fᵀ``."""
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    wx, wy, wz = x[7] * dt, x[8] * dt, x[9] * dt
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    if angle < 1e-8:
        k = 0.5 - angle * angle / 48.0
    else:
        k = math.sin(0.5 * angle) / angle
    pw = math.cos(0.5 * angle)
    px, py, pz = k * wx, k * wy, k * wz
    A = np.empty((4, 4))
    A[0, 0], A[0, 1], A[0, 2], A[0, 3] = pw, -px, -py, -pz
    A[1, 0], A[1, 1], A[1, 2], A[1, 3] = px, pw, pz, -py
    A[2, 0], A[2, 1], A[2, 2], A[2, 3] = py, -pz, pw, px
    A[3, 0], A[3, 1], A[3, 2], A[3, 3] = pz, py, -px, pw
    h = 0.5 * dt
    C = np.empty((4, 3))
    C[0, 0], C[0, 1], C[0, 2] = -qx * h, -qy * h, -qz * h
    C[1, 0], C[1, 1], C[1, 2] = qw * h, -qz * h, qy * h
    C[2, 0], C[2, 1], C[2, 2] = qz * h, qw * h, -qx * h
    C[3, 0], C[3, 1], C[3, 2] = -qy * h, qx * h, qw * h
    for i in range(4):
        work[i] = A[i, 0] * qw + A[i, 1] * qx + A[i, 2] * qy + A[i, 3] * qz
    for i in range(4):
        x[i] = work[i]
    n = 16
    # rows 0..3 of F P (other rows unchanged)
    T = np.empty((4, n))
    for i in range(4):
        for j in range(n):
            T[i, j] = (A[i, 0] * P[0, j] + A[i, 1] * P[1, j] + A[i, 2] * P[2, j]
                       + A[i, 3] * P[3, j] + C[i, 0] * P[7, j] + C[i, 1] * P[8, j]
                       + C[i, 2] * P[9, j])
    # (F P Fᵀ)[i, j] for j < 4 uses row i of F P; for j >= 4 it equals (F P)[i, j]
    Pq = np.empty((4, 4))
    for i in range(4):
        for j in range(4):
            Pq[i, j] = (T[i, 0] * A[j, 0] + T[i, 1] * A[j, 1] + T[i, 2] * A[j, 2]
                        + T[i, 3] * A[j, 3] + T[i, 7] * C[j, 0] + T[i, 8] * C[j, 1]
                        + T[i, 9] * C[j, 2])
    for i in range(4):
        for j in range(4, n):
            P[i, j] = T[i, j]
            P[j, i] = T[i, j]
    for i in range(4):
        for j in range(4):
            P[i, j] = 0.5 * (Pq[i, j] + Pq[j, i])
        P[i, i] += q_var


@numba.njit(cache=True)
def ikf_update_gyro(x, P, gyro_frd_radps, r_gyro, use_x, use_y, use_z, work):
    """Gyro measurement ``ω + b_ω`` per axis (eq. 4.15); axes can be switched off (single gyro)."""
    idx = np.empty(2, dtype=np.int64)
    hv = np.ones(2)
    for i in range(3):
        if (i == 0 and not use_x) or (i == 1 and not use_y) or (i == 2 and not use_z):
            continue
        idx[0] = W0 + i
        idx[1] = BG0 + i
        innov = gyro_frd_radps[i] - (x[W0 + i] + x[BG0 + i])
        _scalar_update(x, P, idx, hv, 2, innov, r_gyro, work)


@numba.njit(cache=True)
def ikf_update_rate(x, P, axis, rate_radps, r_rate, work):
    """Direct measurement of the true rate ``ω_axis`` (zero-rate update or mag-derived rate)."""
    idx = np.empty(1, dtype=np.int64)
    hv = np.ones(1)
    idx[0] = W0 + axis
    return _scalar_update(x, P, idx, hv, 1, rate_radps - x[W0 + axis], r_rate, work)


@numba.njit(cache=True)
def ikf_update_rate_keep_heading(x, P, axis, rate_radps, r_rate, work):
    """Zero-rate update ``ω_axis = value`` whose quaternion gain is projected off the heading
    direction (the bias gain is not: the vertical bias is observable at rest).

    A full EKF gain turned the heading through its correlation with the unobserved vertical bias:
    at the first rest sample after minutes of walking the IKF heading jumped by 3–4° (simulated
    pocket walk), which the HKF took for a real turn. The heading is the HKF's (§4.3.2); see
    also :func:`ikf_decouple_heading`."""
    idx = np.empty(1, dtype=np.int64)
    hv = np.ones(1)
    idx[0] = W0 + axis
    return _scalar_update_tilt_only(x, P, idx, hv, 1, rate_radps - x[W0 + axis], r_rate, work,
                                    False)


@numba.njit(cache=True)
def ikf_decouple_heading(x, P, work):
    """Remove every correlation of the quaternion's heading direction with the other states
    (``P ← P − V wᵀ − w Vᵀ + 2c V Vᵀ``, ``w = P V``, ``c = Vᵀ P V``, V the unit heading direction
    of q; its own variance is kept).

    The IKF does not observe heading (the HKF owns it, §4.3.2); left alone, minutes of walking
    correlate the heading with the unobservable vertical gyro bias, and the first zero-rate update
    then "corrected" the heading retroactively for the whole walk (−74° within 0.2 s at a stop in
    a simulated pocket walk, whether or not the zero-rate gain itself was projected)."""
    v0, v1, v2, v3 = -x[3], -x[2], x[1], x[0]
    nv = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2 + v3 * v3)
    v0, v1, v2, v3 = v0 / nv, v1 / nv, v2 / nv, v3 / nv
    n = P.shape[0]
    w = work
    for i in range(n):
        w[i] = P[i, 0] * v0 + P[i, 1] * v1 + P[i, 2] * v2 + P[i, 3] * v3
    c = w[0] * v0 + w[1] * v1 + w[2] * v2 + w[3] * v3
    vv = (v0, v1, v2, v3)
    # V is non-zero in the quaternion block only: rows and columns 0..3 change
    for i in range(4):
        for j in range(n):
            P[i, j] -= vv[i] * w[j]
    for j in range(4):
        for i in range(n):
            P[i, j] -= w[i] * vv[j]
    for i in range(4):
        for j in range(4):
            P[i, j] += 2.0 * c * vv[i] * vv[j]


@numba.njit(cache=True)
def ikf_update_accel(x, P, accel_frd_mps2, gravity_mps2, r_accel, tilt_only, work):
    """Accelerometer ``a + R_n2b(q)(0,0,−g) + b_a`` per axis (eq. 4.16); returns Σ innov²/S.

    ``tilt_only``: gravity carries no heading information, but through the covariance the
    optimal gain still rotates q about the vertical whenever the user acceleration is mis-modelled;
    with this flag the quaternion part of the gain is projected off the heading direction (the
    heading is left to the HKF); the gyro-bias gain likewise loses its component along the
  body-frame vertical (else the unobservable vertical bias runs away under mis-modelled
  accelerations: +1.5 °/s in 5 min in a simulated pocket walk). Joseph-form update."""
    idx = np.empty(6, dtype=np.int64)
    hv = np.empty(6)
    nis = 0.0
    g = gravity_mps2
    for i in range(3):
        qw, qx, qy, qz = x[0], x[1], x[2], x[3]
        # third row of R_b2n (= R_n2b · e_down) and its q-derivatives
        if i == 0:
            r2 = 2.0 * (qx * qz - qw * qy)
            d0, d1, d2, d3 = -2.0 * qy, 2.0 * qz, -2.0 * qw, 2.0 * qx
        elif i == 1:
            r2 = 2.0 * (qy * qz + qw * qx)
            d0, d1, d2, d3 = 2.0 * qx, 2.0 * qw, 2.0 * qz, 2.0 * qy
        else:
            r2 = 1.0 - 2.0 * (qx * qx + qy * qy)
            d0, d1, d2, d3 = 0.0, -4.0 * qx, -4.0 * qy, 0.0
        pred = -g * r2 + x[BA0 + i] + x[A0 + i]
        idx[0], idx[1], idx[2], idx[3], idx[4], idx[5] = 0, 1, 2, 3, BA0 + i, A0 + i
        hv[0], hv[1], hv[2], hv[3] = -g * d0, -g * d1, -g * d2, -g * d3
        hv[4] = 1.0
        hv[5] = 1.0
        innov = accel_frd_mps2[i] - pred
        if tilt_only:
            s = _scalar_update_tilt_only(x, P, idx, hv, 6, innov, r_accel, work)
        else:
            s = _scalar_update(x, P, idx, hv, 6, innov, r_accel, work)
        if s > 0.0:
            nis += innov * innov / s
    return nis


@numba.njit(cache=True)
def ikf_update_gravity_nav(x, P, f_ned_mps2, r_b2n_lp, r, work):
    """Low-passed navigation-frame specific force (our addition, the idea of VQF's tilt
    correction): ``f̄ⁿ`` = low-pass of ``R_b2n(q̂)(f − b̂_a)``, in which the periodic gait
    accelerations (the lever arm of a swinging thigh, rectified in the body frame) average out
    and gravity is left. Pseudo-measurement: the horizontal components of
    ``R_b2n(q)·f̄ᵇ − R̄·(b_a − b̂_a)`` are zero, with ``f̄ᵇ = R_n2b(q̂)·f̄ⁿ`` held fixed and ``R̄``
    (``r_b2n_lp``, 3×3 row-major) the same low-pass of ``R_b2n`` — the accelerometer bias is
    observable as the walker turns (the tilt error stays put in NED, the bias turns with the
    body). One scalar update for north and one for east, relinearised in turn, the quaternion
    gain projected off the heading (tilt only). Returns Σ innov²/S."""
    idx = np.empty(7, dtype=np.int64)
    hv = np.empty(7)
    for i in range(4):
        idx[i] = i
    for i in range(3):
        idx[4 + i] = BA0 + i
    qw, qx, qy, qz = x[0], x[1], x[2], x[3]
    # f̄ᵇ = R_n2b(q̂)·f̄ⁿ (R_n2b = R_b2nᵀ)
    v0 = ((1.0 - 2.0 * (qy * qy + qz * qz)) * f_ned_mps2[0] + 2.0 * (qx * qy + qw * qz)
          * f_ned_mps2[1] + 2.0 * (qx * qz - qw * qy) * f_ned_mps2[2])
    v1 = (2.0 * (qx * qy - qw * qz) * f_ned_mps2[0] + (1.0 - 2.0 * (qx * qx + qz * qz))
          * f_ned_mps2[1] + 2.0 * (qy * qz + qw * qx) * f_ned_mps2[2])
    v2 = (2.0 * (qx * qz + qw * qy) * f_ned_mps2[0] + 2.0 * (qy * qz - qw * qx)
          * f_ned_mps2[1] + (1.0 - 2.0 * (qx * qx + qy * qy)) * f_ned_mps2[2])
    b0, b1, b2 = x[BA0], x[BA0 + 1], x[BA0 + 2]
    nis = 0.0
    for j in range(2):
        qw, qx, qy, qz = x[0], x[1], x[2], x[3]
        if j == 0:  # north row of R_b2n(q)·v and its q-derivatives
            h = ((1.0 - 2.0 * (qy * qy + qz * qz)) * v0 + 2.0 * (qx * qy - qw * qz) * v1
                 + 2.0 * (qx * qz + qw * qy) * v2)
            hv[0] = -2.0 * qz * v1 + 2.0 * qy * v2
            hv[1] = 2.0 * qy * v1 + 2.0 * qz * v2
            hv[2] = -4.0 * qy * v0 + 2.0 * qx * v1 + 2.0 * qw * v2
            hv[3] = -4.0 * qz * v0 - 2.0 * qw * v1 + 2.0 * qx * v2
        else:  # east row
            h = (2.0 * (qx * qy + qw * qz) * v0 + (1.0 - 2.0 * (qx * qx + qz * qz)) * v1
                 + 2.0 * (qy * qz - qw * qx) * v2)
            hv[0] = 2.0 * qz * v0 - 2.0 * qx * v2
            hv[1] = 2.0 * qy * v0 - 4.0 * qx * v1 - 2.0 * qw * v2
            hv[2] = 2.0 * qx * v0 + 2.0 * qz * v2
            hv[3] = 2.0 * qw * v0 - 4.0 * qz * v1 + 2.0 * qy * v2
        for i in range(3):
            hv[4 + i] = -r_b2n_lp[3 * j + i]
        # the bias changed by the first (north) update: its effect on the east row
        h -= (r_b2n_lp[3 * j] * (x[BA0] - b0) + r_b2n_lp[3 * j + 1] * (x[BA0 + 1] - b1)
              + r_b2n_lp[3 * j + 2] * (x[BA0 + 2] - b2))
        innov = -h
        s = _scalar_update_tilt_only(x, P, idx, hv, 7, innov, r, work)
        if s > 0.0:
            nis += innov * innov / s
    return nis


@numba.njit(cache=True)
def ikf_update_norm(x, P, r_norm, work):
    """Quaternion-norm pseudo-measurement ``|q|² = 1`` (eq. 4.17), then renormalise."""
    idx = np.arange(4)
    hv = np.empty(4)
    nq = 0.0
    for i in range(4):
        hv[i] = 2.0 * x[i]
        nq += x[i] * x[i]
    _scalar_update(x, P, idx, hv, 4, 1.0 - nq, r_norm, work)
    n = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2] + x[3] * x[3])
    for i in range(4):
        x[i] /= n


@numba.njit(cache=True)
def quat_error_cov(q, sig_body_rad, out):
    """Quaternion covariance (4, 4) of small body-frame rotation errors with stds
    ``sig_body_rad`` (3,): ``δq = ½Ξ(q)δθ`` ⇒ ``P_q = ¼ Ξ diag(σ²) Ξᵀ``."""
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    xi = np.empty((4, 3))
    xi[0, 0], xi[0, 1], xi[0, 2] = -qx, -qy, -qz
    xi[1, 0], xi[1, 1], xi[1, 2] = qw, -qz, qy
    xi[2, 0], xi[2, 1], xi[2, 2] = qz, qw, -qx
    xi[3, 0], xi[3, 1], xi[3, 2] = -qy, qx, qw
    for i in range(4):
        for j in range(4):
            acc = 0.0
            for m in range(3):
                acc += xi[i, m] * xi[j, m] * sig_body_rad[m] * sig_body_rad[m]
            out[i, j] = 0.25 * acc
    # keep the norm direction slightly uncertain so P stays positive definite
    for i in range(4):
        out[i, i] += 1e-10


@numba.njit(cache=True)
def ikf_init(x, P, quat_wxyz, sig_att_body_rad, gyro_bias_frd_radps, sig_bg, rate_frd_radps,
             sig_w, sig_ba, sig_a):
    """Initial state and diagonal-block covariance (quaternion block from body-axis stds)."""
    for i in range(16):
        x[i] = 0.0
        for j in range(16):
            P[i, j] = 0.0
    for i in range(4):
        x[i] = quat_wxyz[i]
    pq = np.empty((4, 4))
    quat_error_cov(quat_wxyz, sig_att_body_rad, pq)
    for i in range(4):
        for j in range(4):
            P[i, j] = pq[i, j]
    for i in range(3):
        x[BG0 + i] = gyro_bias_frd_radps[i]
        P[BG0 + i, BG0 + i] = sig_bg[i] * sig_bg[i]
        x[W0 + i] = rate_frd_radps[i]
        P[W0 + i, W0 + i] = sig_w * sig_w
        P[BA0 + i, BA0 + i] = sig_ba * sig_ba
        P[A0 + i, A0 + i] = sig_a * sig_a
