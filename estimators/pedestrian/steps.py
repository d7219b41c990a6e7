"""Step detection, walking/standing detection and motion recognition on the acceleration
magnitude (thesis §3.5.1–3.5.2, §6.3: walking by variance threshold; §5.3.1: motion recognition).

Step detector (batch): the local step frequency ``f_k`` is the centred 2 s periodogram
(:func:`.step_frequency.sliding_periodogram_frequency`); the magnitude is band-passed by a bank of
zero-phase Butterworth band-passes ``[f_c/r, f_c·r]`` with geometrically spaced centres, each
sample taking the output of the filter centred nearest ``f_k`` ("band-pass around the periodogram
frequency"); steps are the maxima of that signal above a fraction of its local RMS, selected by
height with a refractory period of ``refractory_fraction / f_k``, inside walking periods.

Motion recognition (§5.3.1, Fig. 5.9): sliding 2 s variance of ``a_k`` with two thresholds —
below threshold 1 ⇒ idle pedestrian, above threshold 2 ⇒ walking pedestrian, between ⇒ vehicle or
unknown (the caller takes the worst case, i.e. vehicle dynamics).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage, signal

from .step_frequency import (
    DEFAULT_BAND_HZ,
    cumsum0,
    sliding_periodogram_frequency,
    window_bounds,
)

MOTION_IDLE = 0
MOTION_WALKING = 1
MOTION_VEHICLE_OR_UNKNOWN = 2
MOTION_NAMES = {MOTION_IDLE: "idle", MOTION_WALKING: "walking",
                MOTION_VEHICLE_OR_UNKNOWN: "vehicle_or_unknown"}


@dataclass
class StepSettings:
    """Thresholds and tuning of step / walking detection and motion recognition."""

    # walking / standing detection (windowed variance of a_k, centred in batch)
    walking_window_s: float = 1.0
    walking_variance_min_m2ps4: float = 0.25
    walking_gap_fill_s: float = 0.6  # standing shorter than this stays walking
    walking_min_duration_s: float = 1.0  # walking shorter than this is discarded
    # motion recognition §5.3.1 (2 s sliding variance, two thresholds)
    motion_window_s: float = 2.0
    motion_idle_variance_max_m2ps4: float = 0.02  # threshold 1
    motion_walking_variance_min_m2ps4: float = 0.5  # threshold 2
    # step detector
    freq_window_s: float = 2.0
    band_hz: tuple[float, float] = DEFAULT_BAND_HZ
    filter_centre_ratio: float = 1.12  # spacing of the filter-bank centres
    filter_half_width_ratio: float = 1.45  # pass band [f_c / r, f_c · r]
    filter_order: int = 2
    refractory_fraction: float = 0.6  # of the local step period 1/f_k
    min_peak_rms_fraction: float = 0.3  # peak height ≥ this × local RMS of the band-passed signal


def sliding_variance(accel_norm_mps2: np.ndarray, sample_rate_hz: float, window_s: float,
                     centred: bool = False) -> np.ndarray:
    """Variance (m/s²)² of ``a_k`` over a sliding window at every sample (cumulative sums)."""
    a = np.asarray(accel_norm_mps2, dtype=float)
    n = a.size
    lo, hi = window_bounds(n, max(int(round(window_s * sample_rate_hz)), 1), centred)
    y = a - (a.mean() if n else 0.0)
    s1, s2 = cumsum0(y), cumsum0(y * y)
    cnt = (hi - lo).astype(float)
    m1 = (s1[hi] - s1[lo]) / cnt
    return np.maximum((s2[hi] - s2[lo]) / cnt - m1 * m1, 0.0)


def detect_walking(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                   settings: StepSettings | None = None, centred: bool = True) -> np.ndarray:
    """Walking (True) / standing mask: windowed variance above the threshold, short standing gaps
    filled and short walking bursts removed (morphological closing then opening)."""
    s = settings or StepSettings()
    var = sliding_variance(accel_norm_mps2, sample_rate_hz, s.walking_window_s, centred)
    mask = var > s.walking_variance_min_m2ps4
    gap = int(round(s.walking_gap_fill_s * sample_rate_hz))
    if gap > 0:
        mask = ndimage.binary_closing(mask, structure=np.ones(gap, bool), border_value=0) | mask
    keep = int(round(s.walking_min_duration_s * sample_rate_hz))
    if keep > 0:
        lab, nlab = ndimage.label(mask)
        if nlab:
            sizes = np.bincount(lab)[1:]
            small = np.flatnonzero(sizes < keep) + 1
            mask = mask & ~np.isin(lab, small)
    return mask


def recognise_motion(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                     settings: StepSettings | None = None, centred: bool = False
                     ) -> tuple[np.ndarray, np.ndarray]:
    """§5.3.1 motion class per sample (``MOTION_*`` codes) and the 2 s variance (m/s²)² used."""
    s = settings or StepSettings()
    var = sliding_variance(accel_norm_mps2, sample_rate_hz, s.motion_window_s, centred)
    motion = np.full(var.shape, MOTION_VEHICLE_OR_UNKNOWN, dtype=np.int8)
    motion[var < s.motion_idle_variance_max_m2ps4] = MOTION_IDLE
    motion[var > s.motion_walking_variance_min_m2ps4] = MOTION_WALKING
    return motion, var


def motion_class(variance_m2ps4: float, settings: StepSettings | None = None) -> int:
    """Streaming form of :func:`recognise_motion` for one 2 s variance value."""
    s = settings or StepSettings()
    if variance_m2ps4 < s.motion_idle_variance_max_m2ps4:
        return MOTION_IDLE
    if variance_m2ps4 > s.motion_walking_variance_min_m2ps4:
        return MOTION_WALKING
    return MOTION_VEHICLE_OR_UNKNOWN


@dataclass(frozen=True)
class StepDetection:
    """Detected steps: sample indices, times (s) and the intermediate signals (for inspection)."""

    step_indices: np.ndarray
    step_times_s: np.ndarray
    step_freq_hz: np.ndarray  # local periodogram frequency per sample
    walking: np.ndarray  # walking mask per sample
    bandpassed_mps2: np.ndarray  # adaptive band-passed magnitude per sample

    @property
    def count(self) -> int:
        return int(self.step_indices.size)


def adaptive_bandpass(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                      freq_hz: np.ndarray, settings: StepSettings | None = None) -> np.ndarray:
    """Band-pass of ``a_k`` around the local frequency ``freq_hz`` (filter bank, zero phase)."""
    s = settings or StepSettings()
    a = np.asarray(accel_norm_mps2, dtype=float)
    y = a - a.mean()
    lo_c, hi_c = s.band_hz
    n_filt = int(np.ceil(np.log(hi_c / lo_c) / np.log(s.filter_centre_ratio))) + 1
    centres = lo_c * s.filter_centre_ratio ** np.arange(n_filt)
    nyq = 0.5 * sample_rate_hz
    f = np.where(np.isfinite(freq_hz), freq_hz, np.sqrt(lo_c * hi_c))
    choice = np.clip(np.rint(np.log(f / lo_c) / np.log(s.filter_centre_ratio)), 0, n_filt - 1)
    choice = choice.astype(int)
    out = np.zeros_like(y)
    padlen = min(y.size - 1, int(3 * sample_rate_hz / lo_c))
    for j in np.unique(choice):
        fc = centres[j]
        band = [fc / s.filter_half_width_ratio, min(fc * s.filter_half_width_ratio, 0.95 * nyq)]
        sos = signal.butter(s.filter_order, band, btype="bandpass", fs=sample_rate_hz,
                            output="sos")
        sel = choice == j
        out[sel] = signal.sosfiltfilt(sos, y, padlen=padlen)[sel]
    return out


def _select_peaks(x: np.ndarray, cand: np.ndarray, refractory: np.ndarray) -> np.ndarray:
    """Keep candidates by decreasing height, dropping any within the refractory period
    (samples, per candidate) of an already kept one."""
    order = cand[np.argsort(-x[cand], kind="stable")]
    blocked = np.zeros(x.size, bool)
    kept = []
    for p in order:
        if blocked[p]:
            continue
        kept.append(p)
        r = refractory[p]
        blocked[max(p - r + 1, 0): p + r] = True
    return np.sort(np.asarray(kept, dtype=int))


def detect_steps(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                 settings: StepSettings | None = None, time_s: np.ndarray | None = None
                 ) -> StepDetection:
    """Batch step detection (module docstring). Step times are refined to sub-sample precision
    by a parabola through the peak and its neighbours; ``time_s`` defaults to ``k / fs``."""
    s = settings or StepSettings()
    a = np.asarray(accel_norm_mps2, dtype=float)
    n = a.size
    t = np.arange(n) / sample_rate_hz if time_s is None else np.asarray(time_s, float)
    freq = sliding_periodogram_frequency(a, sample_rate_hz, s.freq_window_s, True, s.band_hz)
    walking = detect_walking(a, sample_rate_hz, s)
    bp = adaptive_bandpass(a, sample_rate_hz, freq, s)
    w = max(int(round(s.freq_window_s * sample_rate_hz)), 1)
    lo, hi = window_bounds(n, w, True)
    s2 = cumsum0(bp * bp)
    local_rms = np.sqrt((s2[hi] - s2[lo]) / (hi - lo))
    cand = np.flatnonzero((bp[1:-1] > bp[:-2]) & (bp[1:-1] >= bp[2:])) + 1
    cand = cand[(bp[cand] > s.min_peak_rms_fraction * local_rms[cand]) & walking[cand]]
    f_loc = np.where(np.isfinite(freq), freq, s.band_hz[1])
    refractory = np.maximum(np.rint(s.refractory_fraction * sample_rate_hz / f_loc), 1).astype(int)
    idx = _select_peaks(bp, cand, refractory) if cand.size else np.empty(0, int)
    # sub-sample refinement
    if idx.size:
        ym, y0, yp = bp[idx - 1], bp[idx], bp[idx + 1]
        den = ym - 2 * y0 + yp
        off = np.where(den < 0, 0.5 * (ym - yp) / np.where(den < 0, den, -1.0), 0.0)
        off = np.clip(off, -0.5, 0.5)
        times = np.interp(idx + off, np.arange(n), t)
    else:
        times = np.empty(0)
    return StepDetection(idx, times, freq, walking, bp)


def walking_from_steps(time_s: np.ndarray, step_times_s: np.ndarray, max_step_gap_s: float = 1.5
                       ) -> np.ndarray:
    """Walking mask from detected steps (batch): a bout spans consecutive steps closer than
    ``max_step_gap_s``, extended by half the adjacent step period at each end. Tighter than the
    variance mask at starts and stops, where a 2 s FREQ window still sees the gait."""
    t = np.asarray(time_s, float)
    st = np.asarray(step_times_s, float)
    mask = np.zeros(t.size, bool)
    if st.size < 2:
        return mask
    gaps = np.diff(st)
    breaks = np.flatnonzero(gaps > max_step_gap_s)
    starts = np.concatenate([[0], breaks + 1])
    ends = np.concatenate([breaks, [st.size - 1]])
    for a, b in zip(starts, ends, strict=True):
        if b == a:
            continue
        t0 = st[a] - 0.5 * (st[a + 1] - st[a])
        t1 = st[b] + 0.5 * (st[b] - st[b - 1])
        mask |= (t >= t0) & (t < t1)
    return mask
