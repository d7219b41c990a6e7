"""Straight-walk PNS error bound (thesis §3.5.6, eq. 3.43–3.47, Table 3.9, Fig. 3.38–3.41).

Worst case, walker always walking at ``speed_mps`` on a straight line, constant biases:

- distance (along-track): ``v_t = v̂ + σ_v`` (3.43) ⇒ ``σ_d,k = σ_v·t_k`` (3.44);
- heading, constant heading-rate bias α̇: ``σ_h,k = Σ_{n≤k} d_n·sin(α̇·t_n)`` (3.45) with ``d_n``
  the distance walked during epoch n — the cross-track offset of the curved estimated path;
- heading, constant heading bias α: ``σ_h,k = D_k·sin α`` (3.46), ``D_k`` the distance walked;
- ``ε_2D,k = sqrt(σ_d,k² + σ_h,k²)`` (3.47).

Table 3.9 prints the velocity bias as "2.0 m/s", which would give 1200 m of distance error alone
after 10 min and contradicts the ≈ 300 m / 120 m totals reported; 0.2 m/s with a ≈ 1.1 m/s walker
reproduces them (≈ 300 m drifting heading, ≈ 130 m constant heading bias), so
:data:`TABLE_3_9` uses 0.2 m/s and says so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TABLE_3_9 = {
    "heading_bias_deg": 5.0,
    "heading_rate_bias_deg_per_h": 300.0,
    "speed_bias_mps": 0.2,  # printed "2.0 m/s" — see module docstring
    "duration_s": 600.0,
    "speed_mps": 1.1,  # not given in the table; a normal walk
}


@dataclass(frozen=True)
class StraightWalkErrorBound:
    """Error-bound curves (m) at ``time_s``."""

    time_s: np.ndarray
    distance_error_m: np.ndarray  # σ_d (3.44)
    cross_track_rate_bias_m: np.ndarray  # σ_h, heading-rate bias (3.45)
    cross_track_heading_bias_m: np.ndarray  # σ_h, constant heading bias (3.46)
    error_2d_rate_bias_m: np.ndarray  # ε_2D with (3.45)
    error_2d_heading_bias_m: np.ndarray  # ε_2D with (3.46)


def straight_walk_error_bound(duration_s: float = TABLE_3_9["duration_s"],
                              speed_mps: float = TABLE_3_9["speed_mps"],
                              speed_bias_mps: float = TABLE_3_9["speed_bias_mps"],
                              heading_bias_deg: float = TABLE_3_9["heading_bias_deg"],
                              heading_rate_bias_deg_per_h: float =
                              TABLE_3_9["heading_rate_bias_deg_per_h"],
                              step_s: float = 1.0) -> StraightWalkErrorBound:
    """Eq. 3.43–3.47 evaluated every ``step_s`` from 0 to ``duration_s``."""
    t = np.arange(0.0, duration_s + 0.5 * step_s, step_s)
    sigma_d = speed_bias_mps * t
    rate = np.deg2rad(heading_rate_bias_deg_per_h) / 3600.0
    d_n = np.full(t.size, speed_mps * step_s)
    d_n[0] = 0.0
    cross_rate = np.cumsum(d_n * np.sin(rate * t))
    cross_bias = speed_mps * t * np.sin(np.deg2rad(heading_bias_deg))
    return StraightWalkErrorBound(t, sigma_d, cross_rate, cross_bias,
                                  np.hypot(sigma_d, cross_rate), np.hypot(sigma_d, cross_bias))
