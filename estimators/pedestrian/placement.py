"""Device placement recognition from the IMU: leg-mounted (trouser pocket) vs trunk-borne (hand,
ear, belt) — the speed-model features depend on it (THESIS_NOTES §2.5; the thesis calibrated one
placement per walk).

The acceleration magnitude of a device on the thigh carries the lever-arm (tangential and
centripetal) accelerations of the leg swing, a hand-held, ear or belt device only the trunk's: the
same walker at the same pace has a different MEAN and STD of ``|f|`` (pocket: higher MEAN, lower
STD on the seeded walks), while the step frequency FREQ is the same. A speed model calibrated in
one placement is therefore biased in the other (+18…+22 % hand/ear with pocket coefficients).

Recognition: the thigh swings by ±20–30° at the stride frequency, so the gyro of a leg-mounted
device oscillates at ≈ 1–3 rad/s; a trunk-borne device only bobs by a few degrees (≈ 0.03–0.4
rad/s). The statistic is the **rotation-rate spread** ``σ_ω,k = sqrt(Σ_axes var(ω_axis))`` over a
window (rad/s; the per-axis variance removes slow turns, which shift the mean rate only) — the
square root of the trace of the windowed gyro covariance, invariant to the device orientation.
Leg when ``σ_ω ≥ leg_min_radps``; the class is then smoothed by a majority over ``smooth_s``
(a device move lasts 1–2 s and its rotation must not flip the class for longer).
Measured on seeded simulations (2 s windows, walking samples): pocket 1st percentile 1.1 rad/s,
hand/ear 99th percentile 0.83 rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .step_frequency import cumsum0, window_bounds

TRUNK = 0
LEG = 1
PLACEMENT_NAMES = {TRUNK: "trunk", LEG: "leg"}
"""Placement class codes → names (``trunk``: hand / ear / belt; ``leg``: trouser pocket)."""


@dataclass
class PlacementSettings:
    """Thresholds of :func:`classify_placement`."""

    window_s: float = 2.0
    """Window of the rotation-rate spread (s; ≈ 2 strides at 1 Hz stride frequency)."""
    leg_min_radps: float = 1.0
    """Leg-mounted when the rotation-rate spread is at least this (rad/s)."""
    smooth_s: float = 5.0
    """Majority filter on the class over this many seconds (0: none)."""


def rotation_rate_spread_radps(gyro_radps: np.ndarray, sample_rate_hz: float,
                               window_s: float = 2.0, centred: bool = True) -> np.ndarray:
    """``sqrt(Σ_axes var(ω_axis))`` (rad/s) over a sliding window at every sample (cumulative
    sums, windows of :func:`.step_frequency.window_bounds`)."""
    g = np.asarray(gyro_radps, dtype=float)
    n = g.shape[0]
    lo, hi = window_bounds(n, max(int(round(window_s * sample_rate_hz)), 1), centred)
    cnt = (hi - lo).astype(float)
    var = np.zeros(n)
    for k in range(3):
        y = g[:, k] - (g[:, k].mean() if n else 0.0)
        s1, s2 = cumsum0(y), cumsum0(y * y)
        m = (s1[hi] - s1[lo]) / cnt
        var += np.maximum((s2[hi] - s2[lo]) / cnt - m * m, 0.0)
    return np.sqrt(var)


def classify_placement(gyro_radps: np.ndarray, sample_rate_hz: float,
                       settings: PlacementSettings | None = None, centred: bool = True
                       ) -> np.ndarray:
    """Placement class per sample (``LEG`` / ``TRUNK``, int8) from the rotation-rate spread
    (module docstring). Only meaningful while walking (at rest every device is ``TRUNK``)."""
    s = settings or PlacementSettings()
    spread = rotation_rate_spread_radps(gyro_radps, sample_rate_hz, s.window_s, centred)
    leg = spread >= s.leg_min_radps
    w = int(round(s.smooth_s * sample_rate_hz)) | 1
    if s.smooth_s > 0 and w > 1 and leg.size:
        frac = ndimage.uniform_filter1d(leg.astype(float), w, mode="nearest",
                                        origin=0 if centred else (w - 1) // 2)
        leg = frac > 0.5
    return np.where(leg, LEG, TRUNK).astype(np.int8)
