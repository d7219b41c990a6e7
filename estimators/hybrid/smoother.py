"""Two-filter smoother of the pedestrian hybrid for replay (post-processing).

The closed-loop EKF of :mod:`estimators.hybrid.loose_ped_ekf` is causal: through a GPS outage its
error grows from the last fix before it to the first fix after it. In replay the whole recording
is known, so the same filter also runs **backward**: over the time-reversed inputs (walking
direction ``ψ + π``, samples in reverse order) and fixes (reversed times, velocities negated).
At every input sample the two position estimates are combined by their covariances (the N/E
block only)::

    x = (P_f⁻¹ + P_b⁻¹)⁻¹·(P_f⁻¹·x_f + P_b⁻¹·x_b),   P = 2·(P_f⁻¹ + P_b⁻¹)⁻¹

so that inside an outage the end nearer in time dominates and the middle gets both. ``x`` is
Fraser and Potter's two-filter estimate; ``P`` is covariance intersection with ω = ½ (Julier and
Uhlmann), consistent whatever the correlation of the two runs: they share the correlated fix
errors, the fixes of the epoch samples and the process model. The two-filter covariance
``(P_f⁻¹ + P_b⁻¹)⁻¹`` was optimistic: NEES in the 95 % bounds at 0.73–0.92 of the epochs on
indoor-walk seeds 18, 1 (300 s) and 0, 0.97 with ω = ½ on all three. Where only one filter has
a position (before the forward alignment, after the backward one) it is used as is. The fix
decisions, modes and innovations stay the forward filter's (the real-time logic).

**Seeded backward run** (``seed_backward``, default): the backward run starts from the forward
run's final heading-bias, bias-rate, offset and speed-coefficient states and their covariance
(:class:`~estimators.hybrid.loose_ped_ekf.HeadingSpeedState`, the bias rate negated for the
reversed time) instead of the initial σ, its position from the last fix as before. Otherwise a
walk that ends soon after an outage leaves the backward run a few tens of seconds to learn the
gyro drift and the coefficients before it enters the outage. The backward run is then no
longer independent of the forward one; the ω = ½ covariance above does not assume it is.
indoor-walk seeds 0–19 / 20–29: combined p95 4.95 → 4.76 m / 6.12 → 5.44 m.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from estimators.hybrid.gps_quality import GpsEpoch
from estimators.hybrid.loose_ped_ekf import HybridInputs, HybridResult, HybridSettings, run_hybrid


def _flip_heading(psi_rad):
    return (np.asarray(psi_rad, float)[::-1] + 2.0 * np.pi) % (2.0 * np.pi) - np.pi


def reversed_inputs(inp: HybridInputs) -> HybridInputs:
    """The input samples in reverse time order (``t' = T − t``), walking backwards."""
    def rev(a):
        return None if a is None else np.asarray(a)[::-1].copy()

    t = np.asarray(inp.t_s, float)
    return HybridInputs(t[-1] - t[::-1], rev(inp.mean_mps2), rev(inp.freq_hz), rev(inp.std_mps2),
                        rev(inp.walking), _flip_heading(inp.psi_primary_rad),
                        _flip_heading(inp.psi_aiding_rad), rev(inp.field_clean),
                        rev(inp.interference), inp.coefficients, rev(inp.speed_mps))


def reversed_epochs(epochs: list[GpsEpoch], t0_ns: int, t1_ns: int) -> list[GpsEpoch]:
    """Fixes on the reversed clock ``t' = t0 + t1 − t`` (ns), velocities negated."""
    return [dataclasses.replace(e, t_ns=t0_ns + t1_ns - e.t_ns, vel_ne_mps=-e.vel_ne_mps)
            for e in epochs[::-1]]


def covariance_per_sample(res: HybridResult, n: int) -> np.ndarray:
    """(n, 2, 2) N/E covariance at each input sample: that of its propagation step."""
    k = np.searchsorted(res.step_index, np.arange(n), side="right") - 1
    out = np.full((n, 2, 2), np.nan)
    ok = k >= 0
    out[ok] = res.cov_ne_m2[k[ok]]
    return out


def _inv2(m: np.ndarray) -> np.ndarray:
    """Inverses of (n, 2, 2) matrices (closed form: several times faster than LAPACK's)."""
    a, b, c, d = m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1]
    det = a * d - b * c
    return np.stack([np.stack([d, -b], axis=-1), np.stack([-c, a], axis=-1)], axis=1) \
        / det[:, None, None]


def combine(x_f, p_f, x_b, p_b) -> tuple[np.ndarray, np.ndarray]:
    """Covariance-weighted combination of two (n, 2) estimates with (n, 2, 2) covariances
    (module doc); rows where one is missing (NaN) take the other."""
    x_f, x_b = np.asarray(x_f, float), np.asarray(x_b, float)
    ok_f = np.isfinite(x_f).all(axis=1) & np.isfinite(p_f).all(axis=(1, 2))
    ok_b = np.isfinite(x_b).all(axis=1) & np.isfinite(p_b).all(axis=(1, 2))
    x = np.where(ok_f[:, None], x_f, x_b)
    p = np.where(ok_f[:, None, None], p_f, p_b)
    both = ok_f & ok_b
    if both.any():
        i_f, i_b = _inv2(p_f[both]), _inv2(p_b[both])
        p_two = _inv2(i_f + i_b)
        x[both] = np.einsum("kij,kj->ki", p_two, np.einsum("kij,kj->ki", i_f, x_f[both])
                            + np.einsum("kij,kj->ki", i_b, x_b[both]))
        p[both] = 2.0 * p_two
    return x, p


@dataclass
class SmoothedTrack:
    """Per input sample: combined N, E (m) and their 2 × 2 covariance (m²); the backward run."""

    north_m: np.ndarray
    east_m: np.ndarray
    cov_ne_m2: np.ndarray
    backward: HybridResult


def smooth(inp: HybridInputs, s: HybridSettings, epochs: list[GpsEpoch], t0_ns: int,
           forward: HybridResult, seed_backward: bool = True) -> SmoothedTrack:
    """The backward run (aligned at its first accepted fix, i.e. the walk's last) and its
    combination with ``forward`` (:func:`run_hybrid` over the same inputs). ``seed_backward``:
    the backward run starts from the forward run's final heading and speed-model states
    (module doc)."""
    n = np.asarray(inp.t_s).size
    t1_ns = t0_ns + int(round(float(inp.t_s[-1]) * 1e9))
    seed = forward.final_state.time_reversed() if seed_backward and forward.final_state else None
    back = run_hybrid(reversed_inputs(inp), s, reversed_epochs(epochs, t0_ns, t1_ns), t0_ns,
                      None, seed)
    x_b = np.column_stack([back.north_m, back.east_m])[::-1]
    p_b = covariance_per_sample(back, n)[::-1]
    x, p = combine(np.column_stack([forward.north_m, forward.east_m]),
                   covariance_per_sample(forward, n), x_b, p_b)
    return SmoothedTrack(x[:, 0], x[:, 1], p, back)
