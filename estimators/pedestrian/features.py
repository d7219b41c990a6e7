"""Features of the acceleration magnitude (thesis §3.5.2.1, Table 3.3, eq. 3.34).

``a_k = |f_k|`` (m/s², orientation-free). Two kinds of windows:

- **time-tagged**: a window of ``window_s`` (1, 2 or 5 s in the thesis) evaluated at *every*
  sample, causal (samples ``k−n+1 … k``, usable live) or centred (``k−n/2 … k+n/2−1``, replay);
  windows shrink at the record edges. Computed with cumulative sums / O(N) running filters.
- **step-tagged**: the samples between step occurrences ``i_j … i_{j+m}`` (m = 1 or 2 steps).

Definitions (n samples of the window W, MEAN_k its mean; the vague ones of Table 3.3 fixed here):

=======  ==================================================================  ==============
MEAN     ``(1/n) Σ a_i``                                                      m/s²
VAR1     ``(1/n) Σ (a_i − MEAN_k)²`` (population variance)                     (m/s²)²
VAR2     ``(1/n) Σ ĵ_i²`` with the jerk ``ĵ_i = (a_i − a_{i−1})·fs``:          (m/s³)²
         the mean squared jerk, i.e. the "variance" of the jerk about zero.
         The thesis's wording ("jerk relative to the mean … instead of
         relative to contiguous samples") is ambiguous; this is the
         well-defined, orientation-free jerk statistic. For a sinusoid of
         frequency f it equals ``(2 fs sin(πf/fs))²·VAR1``.
RMS1     ``sqrt(VAR1)`` (the model's STD)                                      m/s²
RMS2     ``sqrt(VAR2)`` (RMS jerk)                                             m/s³
ABS      mean absolute deviation. Step-tagged: ``(1/n) Σ |a_i − MEAN_W|``.     m/s²
         Time-tagged: ``(1/n) Σ |a_i − MEAN_i|`` — each sample relative to
         the same-type window mean *at that sample* (keeps it O(N); for a
         stationary gait it equals the former).
AMP      ``max − min`` over the window (per stride when step-tagged, m = 2)    m/s²
M3       ``(1/n) Σ (a_i − MEAN_k)³`` (third central moment)                    (m/s²)³
FREQ     periodogram step frequency (:mod:`.step_frequency`)                   Hz
=======  ==================================================================  ==============

The first difference ``ĵ_0`` (no predecessor) is 0.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from scipy import ndimage

from .step_frequency import (
    DEFAULT_BAND_HZ,
    cumsum0,
    sliding_periodogram_frequency,
    window_bounds,
)

__all__ = [
    "AccelFeatures",
    "accel_norm_mps2",
    "step_window_features",
    "time_window_features",
    "window_bounds",
]


@dataclass(frozen=True)
class AccelFeatures:
    """Feature arrays of the acceleration magnitude (one value per sample or per step window)."""

    mean_mps2: np.ndarray
    var1_m2ps4: np.ndarray
    var2_m2ps6: np.ndarray
    rms1_mps2: np.ndarray
    rms2_mps3: np.ndarray
    abs_mps2: np.ndarray
    amp_mps2: np.ndarray
    m3_m3ps6: np.ndarray
    freq_hz: np.ndarray

    def as_dict(self) -> dict[str, np.ndarray]:
        """Name → array (names carry the units)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def accel_norm_mps2(specific_force_mps2: np.ndarray) -> np.ndarray:
    """Acceleration magnitude ``a_k = sqrt(fx² + fy² + fz²)`` (eq. 3.34), m/s², of (N, 3)."""
    f = np.asarray(specific_force_mps2, dtype=float)
    return np.sqrt(np.einsum("ij,ij->i", f, f))


def _window_sum(s: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return s[hi] - s[lo]


def _running_extrema(x: np.ndarray, w: int, centred: bool) -> tuple[np.ndarray, np.ndarray]:
    """Running max/min over the windows of :func:`window_bounds` (edges: ``mode='nearest'``
    repeats the end samples, which leaves max/min of the shrunk window unchanged)."""
    origin = 0 if centred else (w - 1) // 2
    mx = ndimage.maximum_filter1d(x, size=w, origin=origin, mode="nearest")
    mn = ndimage.minimum_filter1d(x, size=w, origin=origin, mode="nearest")
    return mx, mn


def time_window_features(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                         window_s: float = 2.0, centred: bool = False, with_freq: bool = True,
                         band_hz: tuple[float, float] = DEFAULT_BAND_HZ) -> AccelFeatures:
    """Time-tagged features (module docstring) over ``window_s`` at every sample.

    O(N) with cumulative sums; one hour at 100 Hz takes ≈ 0.1 s without FREQ, ≈ 0.4 s with it.
    ``freq_hz`` is NaN-filled when ``with_freq`` is False."""
    a = np.asarray(accel_norm_mps2, dtype=float)
    n = a.size
    w = max(int(round(window_s * sample_rate_hz)), 1)
    lo, hi = window_bounds(n, w, centred)
    cnt = (hi - lo).astype(float)
    ref = float(np.mean(a)) if n else 0.0
    y = a - ref  # centred data: keeps the raw-moment sums well conditioned
    s1, s2, s3 = cumsum0(y), cumsum0(y * y), cumsum0(y * y * y)
    m1 = _window_sum(s1, lo, hi) / cnt
    m2 = _window_sum(s2, lo, hi) / cnt
    m3raw = _window_sum(s3, lo, hi) / cnt
    var1 = np.maximum(m2 - m1 * m1, 0.0)
    m3 = m3raw - 3.0 * m1 * m2 + 2.0 * m1**3
    jerk = np.zeros(n)
    if n > 1:
        jerk[1:] = np.diff(a) * sample_rate_hz
    var2 = _window_sum(cumsum0(jerk * jerk), lo, hi) / cnt
    dev = np.abs(y - m1)  # deviation from the window mean at each sample
    abs_dev = _window_sum(cumsum0(dev), lo, hi) / cnt
    mx, mn = _running_extrema(a, w, centred) if n else (a, a)
    freq = (sliding_periodogram_frequency(a, sample_rate_hz, window_s, centred, band_hz)
            if with_freq else np.full(n, np.nan))
    return AccelFeatures(m1 + ref, var1, var2, np.sqrt(var1), np.sqrt(var2), abs_dev, mx - mn,
                         m3, freq)


def step_window_features(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                         step_indices: np.ndarray, steps_per_window: int = 1) -> AccelFeatures:
    """Step-tagged features over ``a[i_j : i_{j+m}]`` for m = ``steps_per_window`` (thesis
    Tables 3.4/3.5); FREQ is the step-timing frequency ``m·fs / (i_{j+m} − i_j)``. One value per
    window, tagged at the closing step ``i_{j+m}``."""
    a = np.asarray(accel_norm_mps2, dtype=float)
    idx = np.asarray(step_indices, dtype=int)
    m = int(steps_per_window)
    if idx.size <= m:
        empty = np.empty(0)
        return AccelFeatures(*([empty] * 9))
    lo, hi = idx[:-m], idx[m:]
    cnt = (hi - lo).astype(float)
    ref = float(np.mean(a))
    y = a - ref
    s1, s2, s3 = cumsum0(y), cumsum0(y * y), cumsum0(y**3)
    m1 = (s1[hi] - s1[lo]) / cnt
    m2 = (s2[hi] - s2[lo]) / cnt
    m3raw = (s3[hi] - s3[lo]) / cnt
    var1 = np.maximum(m2 - m1 * m1, 0.0)
    m3 = m3raw - 3.0 * m1 * m2 + 2.0 * m1**3
    jerk = np.zeros(a.size)
    jerk[1:] = np.diff(a) * sample_rate_hz
    sj = cumsum0(jerk * jerk)
    var2 = (sj[hi] - sj[lo]) / cnt
    abs_dev = np.array([np.mean(np.abs(y[p:q] - mu)) for p, q, mu in zip(lo, hi, m1, strict=True)])
    amp = np.array([np.ptp(a[p:q]) for p, q in zip(lo, hi, strict=True)])
    freq = m * sample_rate_hz / cnt
    return AccelFeatures(m1 + ref, var1, var2, np.sqrt(var1), np.sqrt(var2), abs_dev, amp, m3,
                         freq)
