"""Heading Kalman filter (HKF), 5 states (thesis §4.3.2, eq. 4.19–4.25) — compiled kernels.

State ``h`` (5,):
0. ``ψ`` true device heading, rad, *unwrapped* (random walk, driving noise ≈ 1° per 100 Hz epoch);
1. ``s`` scale factor of the IKF heading (random walk, tiny);
2. ``b`` IKF heading bias, rad, and 3. ``ḃ`` its rate, rad/s: integrated Gauss–Markov
   (``b_{k+1} = b_k + Ts·ḃ_k``, ``ḃ_{k+1} = ḃ_k + w``, ``var(w) = σ²(1 − e^{−2βTs})``) — the IKF
   heading drift left by the unobservable vertical gyro bias. The mean of ``ḃ`` is not decayed:
   after an in-motion start it holds the whole turn-on vertical bias (a constant, up to 0.6 °/s
   for the MTi), which a decay towards zero would fight;
4. ``I`` magnetic heading perturbation, rad (first-order GM, eq. 4.22).

Measurements:
- IKF heading, unwrapped and referred to its value at initialisation ``ψ_ref`` so that the scale
  factor acts on heading *changes* (a scale factor on a wrapped angle is ill-posed):
  ``u = (1 + s)·(ψ − ψ_ref) + b + n`` (eq. 4.24);
- magnetic heading ``ψ_mag = ψ + I + n_mag`` (eq. 4.23), innovation wrapped to [−π, π), with a
  χ² innovation gate; Magnetic Interference Mitigation (the filter's caller) skips this update
  while interference is flagged and resets ``I`` when the field is clean again.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from estimators import _numba_cache
from estimators.attitude import ikf as _ikf_module
from estimators.attitude.ikf import _scalar_update

_numba_cache.drop_stale(__file__, _ikf_module.__file__)

__all__ = [
    "HKF_STATE_SIZE",
    "hkf_init",
    "hkf_predict",
    "hkf_reset_perturbation",
    "hkf_update_ikf",
    "hkf_update_mag",
]

HKF_STATE_SIZE = 5
PSI, SF, BIAS, BIAS_RATE, PERT = 0, 1, 2, 3, 4


@numba.njit(cache=True)
def hkf_init(h, P, psi_rad, sig_psi_rad, sig_sf, sig_bias_rate_radps, sig_pert_rad):
    """Initial state: ``ψ = ψ_ref``, ``b = 0`` with ``ψ`` and ``b`` fully anti-correlated
    (the IKF heading equals the initial heading estimate exactly: ``ψ − ψ_ref + b = 0``)."""
    for i in range(5):
        h[i] = 0.0
        for j in range(5):
            P[i, j] = 0.0
    h[PSI] = psi_rad
    v = sig_psi_rad * sig_psi_rad
    P[PSI, PSI] = v
    P[BIAS, BIAS] = v
    P[PSI, BIAS] = -v * (1.0 - 1e-6)
    P[BIAS, PSI] = P[PSI, BIAS]
    P[SF, SF] = sig_sf * sig_sf
    P[BIAS_RATE, BIAS_RATE] = sig_bias_rate_radps * sig_bias_rate_radps
    P[PERT, PERT] = sig_pert_rad * sig_pert_rad


@numba.njit(cache=True)
def hkf_predict(h, P, dt, q_psi_var_per_s, q_sf_var_per_s, beta_rate, sig_rate, beta_pert,
                sig_pert):
    """Time update: random walks (ψ, s), integrated GM (b, ḃ), first-order GM (I)."""
    e_r = math.exp(-beta_rate * dt)
    e_p = math.exp(-beta_pert * dt)
    q_rate = sig_rate * sig_rate * (1.0 - e_r * e_r)
    e_r = 1.0  # ḃ holds the turn-on vertical bias (a constant): the mean is not decayed
    h[BIAS] += dt * h[BIAS_RATE]
    h[PERT] *= e_p
    # F = I except F[b, ḃ] = dt, F[I, I] = e_p
    # rows: P ← F P
    for j in range(5):
        P[BIAS, j] += dt * P[BIAS_RATE, j]
    for j in range(5):
        P[BIAS_RATE, j] *= e_r
        P[PERT, j] *= e_p
    # columns: P ← P Fᵀ
    for i in range(5):
        P[i, BIAS] += dt * P[i, BIAS_RATE]
    for i in range(5):
        P[i, BIAS_RATE] *= e_r
        P[i, PERT] *= e_p
    P[PSI, PSI] += q_psi_var_per_s * dt
    P[SF, SF] += q_sf_var_per_s * dt
    P[BIAS_RATE, BIAS_RATE] += q_rate
    P[PERT, PERT] += sig_pert * sig_pert * (1.0 - e_p * e_p)


@numba.njit(cache=True)
def hkf_update_ikf(h, P, ikf_heading_change_rad, psi_ref_rad, r_ikf, work):
    """IKF heading measurement ``u = (1+s)(ψ − ψ_ref) + b`` (eq. 4.24, linearised)."""
    idx = np.empty(3, dtype=np.int64)
    hv = np.empty(3)
    idx[0], idx[1], idx[2] = PSI, SF, BIAS
    dpsi = h[PSI] - psi_ref_rad
    hv[0] = 1.0 + h[SF]
    hv[1] = dpsi
    hv[2] = 1.0
    innov = ikf_heading_change_rad - ((1.0 + h[SF]) * dpsi + h[BIAS])
    _scalar_update(h, P, idx, hv, 3, innov, r_ikf, work)


@numba.njit(cache=True)
def hkf_update_mag(h, P, mag_heading_rad, r_mag, gate_sigma, soft_sigma, force, work):
    """Magnetic heading ``ψ + I`` (eq. 4.23), wrapped innovation, χ² gate of ``gate_sigma``.

    Returns the normalised innovation ``ν/√S``; the update is skipped (gated) when
    ``|ν/√S| > gate_sigma`` unless ``force``. Between ``soft_sigma`` and the gate the noise is
    inflated so that the normalised innovation is capped at ``soft_sigma`` (Huber weighting):
    the ramp of a disturbance that the gate will reject pulls the heading little.
    """
    innov = mag_heading_rad - (h[PSI] + h[PERT])
    innov = (innov + math.pi) % (2.0 * math.pi) - math.pi
    s = P[PSI, PSI] + 2.0 * P[PSI, PERT] + P[PERT, PERT] + r_mag
    z = innov / math.sqrt(s)
    if abs(z) > gate_sigma and not force:
        return z
    if abs(z) > soft_sigma:
        r_mag += innov * innov / (soft_sigma * soft_sigma) - s
    idx = np.empty(2, dtype=np.int64)
    hv = np.ones(2)
    idx[0], idx[1] = PSI, PERT
    _scalar_update(h, P, idx, hv, 2, innov, r_mag, work)
    return z


@numba.njit(cache=True)
def hkf_reset_perturbation(h, P, sig_pert):
    """Field clean again after an interference: ``I = 0`` with its steady-state variance."""
    h[PERT] = 0.0
    for i in range(5):
        P[i, PERT] = 0.0
        P[PERT, i] = 0.0
    P[PERT, PERT] = sig_pert * sig_pert
