"""Stochastic processes shared by every sensor model (and by the estimators' process models).

One implementation of each (DESIGN.md "one implementation of each shared model"):

- :func:`gauss_markov` — first-order Gauss–Markov with the exact discretisation
  ``x_{k+1} = e^{−dt/τ}·x_k + σ·sqrt(1 − e^{−2dt/τ})·w_k`` (THESIS_NOTES §3.3, eq. 4.9/4.13, σ the
  steady-state standard deviation); :func:`gauss_markov_coefficients` gives ``(φ, q_std)`` for
  filters;
- :func:`random_walk` — ``x_{k+1} = x_k + N·sqrt(dt)·w_k`` from a density N (unit/√s);
- :func:`white_noise` — sampled white noise of density N (unit/√Hz): per-sample std ``N/sqrt(dt)``.

Noise-density convention: N is the Allan/IEEE-952 coefficient, i.e. the Allan deviation of the
white noise at τ = 1 s is N, the continuous-time white-noise intensity is N² (as used in a Kalman
filter's Q), the two-sided PSD is N² and the one-sided PSD (``scipy.signal.welch`` default) is 2N².

Also: :func:`allan_deviation` (overlapping) and the theoretical Allan variances of white noise
and of a first-order Gauss–Markov process, used by the tests to check the sensor models.
All draws come from a ``numpy.random.Generator``: same seed ⇒ identical arrays.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter


def gauss_markov_coefficients(dt_s: float, sigma, tau_s):
    """Transition ``φ = e^{−dt/τ}`` and driving-noise std ``σ·sqrt(1 − φ²)`` of a first-order
    Gauss–Markov process of steady-state std σ and correlation time τ (s)."""
    phi = np.exp(-dt_s / np.asarray(tau_s, dtype=float))
    return phi, np.asarray(sigma, dtype=float) * np.sqrt(1.0 - phi**2)


def gauss_markov(
    n: int,
    dt_s: float,
    sigma,
    tau_s,
    rng: np.random.Generator,
    size: tuple[int, ...] = (),
    x0=None,
) -> np.ndarray:
    """First-order Gauss–Markov samples, shape ``(n, *size)``.

    ``sigma`` (unit) and ``tau_s`` (s) are scalars (or broadcast over ``size``) for a stationary
    process, computed with ``scipy.signal.lfilter``; or arrays of length ``n`` (time-varying
    parameters, one value per step, evaluated in a loop — used for 1 Hz GPS streams whose
    environment changes). ``x0`` defaults to a draw from the stationary distribution N(0, σ₀²).
    """
    sigma = np.asarray(sigma, dtype=float)
    tau = np.asarray(tau_s, dtype=float)
    white = rng.standard_normal((n, *size))
    if n == 0:
        return white
    varying = (sigma.ndim >= 1 and sigma.shape[0] == n and len(size) < sigma.ndim) or (
        tau.ndim >= 1 and tau.shape[0] == n and len(size) < tau.ndim
    )
    if not varying:
        phi, q = gauss_markov_coefficients(dt_s, sigma, tau)
        start = sigma * white[0] if x0 is None else np.broadcast_to(x0, white[0].shape)
        drive = white * q
        drive[0] = start
        if np.ndim(phi) == 0:
            return lfilter([1.0], [1.0, -float(phi)], drive, axis=0)
        out = np.empty_like(drive)
        phi_b = np.broadcast_to(phi, white[0].shape)
        for idx in np.ndindex(*white[0].shape):
            out[(slice(None), *idx)] = lfilter(
                [1.0], [1.0, -phi_b[idx]], drive[(slice(None), *idx)]
            )
        return out
    sigma_k = np.broadcast_to(
        sigma.reshape(sigma.shape + (1,) * (white.ndim - sigma.ndim)), white.shape
    )
    tau_k = np.broadcast_to(tau.reshape(tau.shape + (1,) * (white.ndim - tau.ndim)), white.shape)
    phi, q = gauss_markov_coefficients(dt_s, sigma_k, tau_k)
    out = np.empty_like(white)
    out[0] = sigma_k[0] * white[0] if x0 is None else x0
    for k in range(1, n):
        # the state is carried as a unit-variance process rescaled by the current σ so that a
        # change of environment changes the error level without a transient
        unit = out[k - 1] / np.where(sigma_k[k - 1] > 0, sigma_k[k - 1], 1.0)
        unit = phi[k] * unit + np.sqrt(1.0 - phi[k] ** 2) * white[k]
        out[k] = sigma_k[k] * unit
    return out


def random_walk(
    n: int, dt_s: float, density, rng: np.random.Generator, size: tuple[int, ...] = (), x0=0.0
) -> np.ndarray:
    """Random walk ``x_{k+1} = x_k + N·sqrt(dt)·w_k`` (shape ``(n, *size)``, ``x_0 = x0``);
    ``density`` N in unit/√s, so the std after time T is ``N·sqrt(T)``."""
    steps = rng.standard_normal((n, *size)) * (np.asarray(density, dtype=float) * np.sqrt(dt_s))
    if n:
        steps[0] = 0.0
    return np.cumsum(steps, axis=0) + x0


def white_noise(
    n: int, dt_s: float, density, rng: np.random.Generator, size: tuple[int, ...] = ()
) -> np.ndarray:
    """Sampled white noise of density N (unit/√Hz, Allan convention): per-sample std
    ``N/sqrt(dt)``, shape ``(n, *size)``."""
    return rng.standard_normal((n, *size)) * (np.asarray(density, dtype=float) / np.sqrt(dt_s))


def allan_deviation(x: np.ndarray, dt_s: float, taus_s) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping Allan deviation of rate samples ``x`` (n, ...) at averaging times ``taus_s``
    (rounded to whole samples). Returns ``(taus_used_s, adev)``, adev shaped (len(taus), ...)."""
    x = np.asarray(x, dtype=float)
    n = x.shape[0]
    theta = np.concatenate([np.zeros((1,) + x.shape[1:]), np.cumsum(x, axis=0) * dt_s], axis=0)
    ms = np.unique(np.clip(np.round(np.asarray(taus_s) / dt_s).astype(int), 1, (n - 1) // 2))
    out = []
    for m in ms:
        d = theta[2 * m :] - 2.0 * theta[m:-m] + theta[: -2 * m]
        tau = m * dt_s
        out.append(np.sqrt(np.mean(d**2, axis=0) / (2.0 * tau**2)))
    return ms * dt_s, np.array(out)


def white_noise_allan_variance(taus_s, density):
    """Allan variance ``N²/τ`` of white noise of density N (unit/√Hz)."""
    return np.asarray(density, dtype=float) ** 2 / np.asarray(taus_s, dtype=float)


def gauss_markov_allan_variance(taus_s, sigma, tau_c_s):
    """Allan variance of a first-order Gauss–Markov process of steady-state std σ and correlation
    time T: ``σ²T²/τ²·(4e^{−τ/T} − e^{−2τ/T} + 2τ/T − 3)`` (→ 2σ²T/τ for τ ≫ T,
    → 2σ²τ/(3T) for τ ≪ T)."""
    r = np.asarray(taus_s, dtype=float) / tau_c_s
    return sigma**2 / r**2 * (4.0 * np.exp(-r) - np.exp(-2.0 * r) + 2.0 * r - 3.0)
