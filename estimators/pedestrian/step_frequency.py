"""Step-frequency estimators of thesis Appendix D (FREQ feature of Table 3.3).

Every estimator works on a window of the acceleration magnitude ``a_k = |f|`` (m/s²) sampled
uniformly at ``sample_rate_hz`` and returns the dominant frequency (Hz) inside ``band_hz``:

1. step-occurrence timing (:func:`step_timing_frequency`),
2. periodogram, zero padded, parabolic peak interpolation on log power
   (:func:`periodogram_frequency`; every-sample batch :func:`sliding_periodogram_frequency`),
   and Welch PSD (:func:`welch_frequency`),
3. high-resolution methods: Prony (:func:`prony_frequency`), Levinson–Durbin autocorrelation AR
   (:func:`levinson_frequency`) and modified-covariance (forward–backward) AR
   (:func:`modified_covariance_frequency`), order 14 by default (Appendix D), frequency from the AR
   spectrum peak (Prony: strongest in-band exponential),
4. Kalman sinusoid tracker with state [M, A, F, Φ] (:class:`SinusoidTrackerKF`).

High-resolution methods first decimate to about ``decimate_to_hz`` (25 Hz by default, the thesis
worked at 50 Hz) so that an order-14 model spends its poles on the gait band. The band limits
(0.8–3.5 Hz by default) keep the search away from DC and from the stride (half-step) frequency of
slow walks; a walker stepping below 0.8 Hz is not handled.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import signal

DEFAULT_BAND_HZ = (0.8, 3.5)
DEFAULT_AR_ORDER = 14


# --------------------------------------------------------------------------- window helpers
def window_bounds(n_samples: int, window_samples: int, centred: bool
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Half-open sample bounds ``[lo_k, hi_k)`` of the window evaluated at every sample k.

    Causal: samples ``k−w+1 … k``; centred: ``k−w//2 … k−w//2+w−1``. Windows are shrunk at the
    record edges (never padded), so every sample has a value.
    """
    w = max(int(window_samples), 1)
    k = np.arange(n_samples)
    lo = k - w + 1 if not centred else k - w // 2
    hi = lo + w
    return np.clip(lo, 0, n_samples), np.clip(hi, 0, n_samples)


def cumsum0(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Exclusive cumulative sum (leading zero), so that ``sum(x[lo:hi]) = S[hi] − S[lo]``."""
    x = np.asarray(x)
    shape = list(x.shape)
    shape[axis] = 1
    return np.concatenate([np.zeros(shape, dtype=x.dtype), np.cumsum(x, axis=axis)], axis=axis)


def _parabolic_offset(y_m1: np.ndarray, y_0: np.ndarray, y_p1: np.ndarray) -> np.ndarray:
    """Vertex offset (in bins, within ±0.5) of the parabola through three equally spaced values."""
    with np.errstate(all="ignore"):
        den = y_m1 - 2.0 * y_0 + y_p1
        off = 0.5 * (y_m1 - y_p1) / den
        off = np.where(np.isfinite(off) & (den < 0), off, 0.0)
    return np.clip(off, -0.5, 0.5)


def _peak_in_band(freqs_hz: np.ndarray, power: np.ndarray, band_hz: tuple[float, float]) -> float:
    """Peak frequency of a sampled spectrum inside the band, refined by a parabola on log power."""
    sel = np.flatnonzero((freqs_hz >= band_hz[0]) & (freqs_hz <= band_hz[1]))
    if sel.size == 0 or not np.any(power[sel] > 0):
        return float("nan")
    i = sel[np.argmax(power[sel])]
    if i == 0 or i == len(power) - 1 or i == sel[0] or i == sel[-1]:
        return float(freqs_hz[i])
    lp = np.log(np.maximum(power[i - 1 : i + 2], 1e-300))
    off = float(_parabolic_offset(lp[0], lp[1], lp[2]))
    return float(freqs_hz[i] + off * (freqs_hz[1] - freqs_hz[0]))


# --------------------------------------------------------------------------- 1. step timing
def step_timing_frequency(step_times_s: np.ndarray, steps_per_window: int = 1
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Technique 1: frequency from step occurrences, ``m / (t_{j+m} − t_j)`` for m steps.

    Returns ``(time_s, freq_hz)``, each value tagged at the closing step ``t_{j+m}`` (causal).
    """
    t = np.asarray(step_times_s, dtype=float)
    m = int(steps_per_window)
    if t.size <= m:
        return np.empty(0), np.empty(0)
    return t[m:], m / (t[m:] - t[:-m])


def step_timing_frequency_at(time_s: np.ndarray, step_times_s: np.ndarray,
                             steps_per_window: int = 1) -> np.ndarray:
    """Step-timing frequency (Hz) held from each closing step onwards, at the query times.

    NaN before the first complete window."""
    tt, ff = step_timing_frequency(step_times_s, steps_per_window)
    out = np.full(np.shape(time_s), np.nan)
    if tt.size == 0:
        return out
    j = np.searchsorted(tt, time_s, side="right") - 1
    ok = j >= 0
    out[ok] = ff[j[ok]]
    return out.T


# --------------------------------------------------------------------------- 2. periodogram, PSD
def periodogram_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                          band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                          nfft: int | None = None, window: str = "boxcar") -> float:
    """Technique 2: peak of the zero-padded periodogram (mean removed) in ``band_hz``, Hz.

    ``nfft`` defaults to the power of two giving ≤ 0.02 Hz bins; the peak is refined by a parabola
    on log power (sub-bin accuracy)."""
    x = np.asarray(accel_norm_mps2, dtype=float)
    if x.size < 4:
        return float("nan")
    x = x - x.mean()
    if window != "boxcar":
        x = x * signal.get_window(window, x.size, fftbins=False)
    if nfft is None:
        nfft = int(2 ** np.ceil(np.log2(max(x.size, sample_rate_hz / 0.02))))
    power = np.abs(np.fft.rfft(x, nfft)) ** 2
    return _peak_in_band(np.fft.rfftfreq(nfft, 1.0 / sample_rate_hz), power, band_hz)


def welch_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                    segment_fraction: float = 0.75, nfft: int | None = None) -> float:
    """Technique 2 (PSD): peak of the Welch PSD (Hann segments of ``segment_fraction`` of the
    window, 50 % overlap, zero padded), parabolic refinement, Hz."""
    x = np.asarray(accel_norm_mps2, dtype=float)
    if x.size < 8:
        return float("nan")
    nper = max(int(segment_fraction * x.size), 8)
    if nfft is None:
        nfft = int(2 ** np.ceil(np.log2(max(nper, sample_rate_hz / 0.02))))
    f, p = signal.welch(x, fs=sample_rate_hz, window="hann", nperseg=nper, noverlap=nper // 2,
                        nfft=nfft, detrend="constant")
    return _peak_in_band(f, p, band_hz)


def _sliding_power_chunks(accel_norm_mps2, sample_rate_hz, window_s, freqs_hz, centred,
                          chunk_samples=32768):
    """Yield ``(c0, c1, power)`` with ``power[k − c0, j]`` the periodogram at sample k and grid
    frequency j (see :func:`sliding_periodogram_power`)."""
    x = np.asarray(accel_norm_mps2, dtype=float)
    n = x.size
    freqs = np.asarray(freqs_hz, dtype=float)
    w = max(int(round(window_s * sample_rate_hz)), 2)
    lo, hi = window_bounds(n, w, centred)
    y = x - (x.mean() if n else 0.0)
    s_y = cumsum0(y)
    cnt = (hi - lo).astype(float)
    mean_k = (s_y[hi] - s_y[lo]) / cnt
    seg_max = min(chunk_samples + w + 1, n)
    # (L, K) layout: rows at the window bounds are contiguous
    phasor = np.exp(-2j * np.pi * np.outer(np.arange(seg_max), freqs) / sample_rate_hz)
    s_ph = cumsum0(phasor, axis=0)
    for c0 in range(0, n, chunk_samples):
        c1 = min(c0 + chunk_samples, n)
        s0, s1 = lo[c0], hi[c1 - 1]
        sa = cumsum0(y[s0:s1, np.newaxis] * phasor[: s1 - s0], axis=0)
        a, b = lo[c0:c1] - s0, hi[c0:c1] - s0
        full = np.flatnonzero(cnt[c0:c1] == w)
        xk = np.empty((c1 - c0, freqs.size), dtype=complex)
        if full.size:  # full windows have contiguous bounds: slices instead of gathers
            f0, f1 = full[0], full[-1] + 1
            bs = slice(b[f0], b[f0] + (f1 - f0))
            as_ = slice(a[f0], a[f0] + (f1 - f0))
            xk[f0:f1] = (sa[bs] - sa[as_]) - mean_k[c0 + f0:c0 + f1, np.newaxis] * (
                s_ph[bs] - s_ph[as_])
        part = np.flatnonzero(cnt[c0:c1] != w)
        if part.size:  # shrunk windows at the record edges
            pa, pb = a[part], b[part]
            xk[part] = (sa[pb] - sa[pa]) - mean_k[c0 + part, np.newaxis] * (s_ph[pb] - s_ph[pa])
        yield c0, c1, (xk.real**2 + xk.imag**2) / cnt[c0:c1, np.newaxis]


def sliding_periodogram_power(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                              window_s: float, freqs_hz: np.ndarray, centred: bool = False,
                              chunk_samples: int = 32768) -> np.ndarray:
    """Periodogram power ``|Σ (a_i − MEAN_k) e^{−j2πf i/fs}|² / n_k`` at every sample k and every
    grid frequency, by cumulative sums of phasor-weighted samples (a sliding DFT: O(N·K)).

    Evaluating the DTFT on a dense grid equals zero padding. Returns shape (K, N), (m/s²)²."""
    n = np.size(accel_norm_mps2)
    out = np.empty((n, np.size(freqs_hz)))
    for c0, c1, pw in _sliding_power_chunks(accel_norm_mps2, sample_rate_hz, window_s, freqs_hz,
                                            centred, chunk_samples):
        out[c0:c1] = pw
    return out.T


def sliding_periodogram_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                                  window_s: float = 2.0, centred: bool = False,
                                  band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                                  grid_step_hz: float | None = None) -> np.ndarray:
    """Periodogram step frequency (Hz) over a ``window_s`` window at every sample (time-tagged
    FREQ, thesis §3.5.2.1 / §6.3). Grid step defaults to ``min(0.4 / window_s, 0.2)`` Hz (0.4 of
    the main-lobe half-width); with the parabolic refinement on log power the grid adds < 0.003 Hz
    RMS against a finely zero-padded periodogram for 1–5 s windows. One hour at 100 Hz, 2 s
    window: ≈ 0.2 s."""
    if grid_step_hz is None:
        grid_step_hz = min(0.4 / window_s, 0.2)
    freqs = np.arange(band_hz[0], band_hz[1] + 0.5 * grid_step_hz, grid_step_hz)
    n = np.size(accel_norm_mps2)
    out = np.full(n, np.nan)
    nk = freqs.size
    for c0, c1, pw in _sliding_power_chunks(accel_norm_mps2, sample_rate_hz, window_s, freqs,
                                            centred):
        rows = np.arange(c1 - c0)
        i = np.argmax(pw, axis=1)
        top = pw[rows, i]
        inner = (i > 0) & (i < nk - 1)
        im, ip = np.clip(i - 1, 0, nk - 1), np.clip(i + 1, 0, nk - 1)
        with np.errstate(divide="ignore"):
            off = _parabolic_offset(np.log(pw[rows, im]), np.log(top), np.log(pw[rows, ip]))
        f = freqs[i] + np.where(inner, off, 0.0) * grid_step_hz
        out[c0:c1] = np.where(top > 0, f, np.nan)
    return out


# --------------------------------------------------------------------------- 3. HR methods
def _decimated(x: np.ndarray, sample_rate_hz: float, decimate_to_hz: float | None
               ) -> tuple[np.ndarray, float]:
    q = 1 if not decimate_to_hz else int(sample_rate_hz // decimate_to_hz)
    x = x - np.mean(x)  # resample_poly pads with zeros: remove the mean first
    if q < 2:
        return x, sample_rate_hz
    return signal.resample_poly(x, 1, q), sample_rate_hz / q


def levinson_durbin(autocorr: np.ndarray, order: int) -> tuple[np.ndarray, float]:
    """Levinson–Durbin recursion: AR polynomial ``[1, a1..ap]`` and prediction-error power from
    the autocorrelation ``r[0..p]``."""
    r = np.asarray(autocorr, dtype=float)
    a = np.zeros(order + 1)
    a[0] = 1.0
    err = r[0]
    for m in range(1, order + 1):
        if err <= 0:
            break
        k = -np.dot(a[:m], r[m:0:-1]) / err
        a[: m + 1] = a[: m + 1] + k * a[m::-1][: m + 1]
        err *= 1.0 - k * k
    return a, float(err)


def ar_levinson(x: np.ndarray, order: int = DEFAULT_AR_ORDER) -> tuple[np.ndarray, float]:
    """Autocorrelation (Yule–Walker) AR model by Levinson–Durbin, biased autocorrelation."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = x.size
    r = np.array([np.dot(x[: n - k], x[k:]) / n for k in range(order + 1)])
    return levinson_durbin(r, order)


def ar_modified_covariance(x: np.ndarray, order: int = DEFAULT_AR_ORDER
                           ) -> tuple[np.ndarray, float]:
    """Modified-covariance AR model: least squares on forward and backward prediction errors."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n, p = x.size, order
    fwd = np.lib.stride_tricks.sliding_window_view(x, p + 1)  # rows x[i..i+p]
    # forward: x[i+p] = -sum a_j x[i+p-j]; backward: x[i] = -sum a_j x[i+j]
    a_f = fwd[:, :p][:, ::-1]
    a_b = fwd[:, 1:]
    mat = np.vstack([a_f, a_b])
    rhs = -np.concatenate([fwd[:, p], fwd[:, 0]])
    coef, *_ = np.linalg.lstsq(mat, rhs, rcond=None)
    res = rhs - mat @ coef
    return np.concatenate([[1.0], coef]), float(np.dot(res, res) / max(2 * (n - p), 1))


def _largest_area_peak(freqs_hz: np.ndarray, power: np.ndarray) -> float:
    """Local maximum of a sampled spectrum carrying the largest power between its two adjacent
    minima, parabola-refined. AR peak *heights* measure pole sharpness rather than power, so a
    weak but sharp harmonic would otherwise beat the step-frequency line."""
    if power.size < 3 or not np.all(np.isfinite(power)):
        return float("nan")
    d = np.diff(power)
    peaks = np.flatnonzero((d[:-1] > 0) & (d[1:] <= 0)) + 1
    if peaks.size == 0:
        return float(freqs_hz[np.argmax(power)])
    troughs = np.flatnonzero((d[:-1] <= 0) & (d[1:] > 0)) + 1
    edges = np.concatenate([[0], troughs, [power.size - 1]])
    best, best_area = peaks[0], -1.0
    for pk in peaks:
        j = np.searchsorted(edges, pk)
        area = float(np.sum(power[edges[j - 1]: edges[j] + 1]))
        if area > best_area:
            best, best_area = pk, area
    lp = np.log(np.maximum(power[best - 1: best + 2], 1e-300))
    off = float(_parabolic_offset(lp[0], lp[1], lp[2]))
    return float(freqs_hz[best] + off * (freqs_hz[1] - freqs_hz[0]))


def ar_spectrum_peak_frequency(ar_poly: np.ndarray, sample_rate_hz: float,
                               band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                               grid_step_hz: float = 0.005) -> float:
    """Dominant peak (Hz) of the AR spectrum ``1/|A(e^{jω})|²`` inside the band: the local
    maximum with the largest power between adjacent minima (see :func:`_largest_area_peak`)."""
    f = np.arange(band_hz[0], band_hz[1] + 0.5 * grid_step_hz, grid_step_hz)
    z = np.exp(-2j * np.pi * np.outer(f, np.arange(len(ar_poly))) / sample_rate_hz)
    power = 1.0 / np.maximum(np.abs(z @ ar_poly) ** 2, 1e-300)
    return _largest_area_peak(f, power)


def levinson_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                       band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                       order: int = DEFAULT_AR_ORDER, decimate_to_hz: float | None = 25.0
                       ) -> float:
    """Technique 3: Levinson–Durbin AR spectrum peak (Hz)."""
    x, fs = _decimated(np.asarray(accel_norm_mps2, float), sample_rate_hz, decimate_to_hz)
    if x.size <= order + 1:
        return float("nan")
    a, _ = ar_levinson(x, order)
    return ar_spectrum_peak_frequency(a, fs, band_hz)


def modified_covariance_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                                  band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                                  order: int = DEFAULT_AR_ORDER,
                                  decimate_to_hz: float | None = 25.0) -> float:
    """Technique 3: modified-covariance AR spectrum peak (Hz)."""
    x, fs = _decimated(np.asarray(accel_norm_mps2, float), sample_rate_hz, decimate_to_hz)
    if x.size <= 2 * order + 1:
        return float("nan")
    a, _ = ar_modified_covariance(x, order)
    return ar_spectrum_peak_frequency(a, fs, band_hz)


def prony_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                    band_hz: tuple[float, float] = DEFAULT_BAND_HZ,
                    order: int = DEFAULT_AR_ORDER, decimate_to_hz: float | None = 25.0) -> float:
    """Technique 3: least-squares Prony. Linear prediction (covariance method) gives the
    exponentials ``z_i`` (polynomial roots); their amplitudes come from the Vandermonde least
    squares; the result is the frequency ``angle(z_i)·fs/2π`` of the strongest in-band mode."""
    x, fs = _decimated(np.asarray(accel_norm_mps2, float), sample_rate_hz, decimate_to_hz)
    x = x - x.mean()
    n, p = x.size, order
    if n <= 2 * p:
        return float("nan")
    rows = np.lib.stride_tricks.sliding_window_view(x, p + 1)
    coef, *_ = np.linalg.lstsq(rows[:, :p][:, ::-1], -rows[:, p], rcond=None)
    roots = np.roots(np.concatenate([[1.0], coef]))
    freqs = np.angle(roots) * fs / (2 * np.pi)
    vander = roots[np.newaxis, :] ** np.arange(n)[:, np.newaxis]
    amp, *_ = np.linalg.lstsq(vander, x.astype(complex), rcond=None)
    # energy of each mode over the window (damped modes count less)
    energy = np.abs(amp) ** 2 * np.sum(np.abs(vander) ** 2, axis=0)
    ok = (freqs >= band_hz[0]) & (freqs <= band_hz[1])
    if not np.any(ok):
        return float("nan")
    return float(freqs[ok][np.argmax(energy[ok])])


# --------------------------------------------------------------------------- sliding batch
FrequencyEstimator = Callable[..., float]

ESTIMATORS: dict[str, FrequencyEstimator] = {
    "periodogram": periodogram_frequency,
    "welch": welch_frequency,
    "prony": prony_frequency,
    "levinson": levinson_frequency,
    "modcov": modified_covariance_frequency,
}


def sliding_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float, window_s: float,
                      method: str = "periodogram", hop_s: float = 0.1, centred: bool = True,
                      **kwargs) -> np.ndarray:
    """Any single-window estimator of :data:`ESTIMATORS` evaluated every ``hop_s`` over a sliding
    ``window_s`` window (causal or centred), linearly interpolated to every sample (Hz)."""
    x = np.asarray(accel_norm_mps2, dtype=float)
    n = x.size
    fn = ESTIMATORS[method]
    w = max(int(round(window_s * sample_rate_hz)), 4)
    hop = max(int(round(hop_s * sample_rate_hz)), 1)
    lo, hi = window_bounds(n, w, centred)
    ks = np.arange(0, n, hop)
    if ks.size and ks[-1] != n - 1:
        ks = np.append(ks, n - 1)
    vals = np.array([fn(x[lo[k]:hi[k]], sample_rate_hz, **kwargs) for k in ks])
    ok = np.isfinite(vals)
    if not np.any(ok):
        return np.full(n, np.nan)
    return np.interp(np.arange(n), ks[ok], vals[ok])


def window_frequencies(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                       bounds: np.ndarray, method: str = "periodogram", **kwargs) -> np.ndarray:
    """Estimator applied to explicit windows ``bounds`` (M×2 sample indices ``[lo, hi)``), e.g.
    step-tagged windows padded by 0.5 s on each side as in Appendix D."""
    x = np.asarray(accel_norm_mps2, dtype=float)
    fn = ESTIMATORS[method]
    return np.array([fn(x[max(a, 0):min(b, x.size)], sample_rate_hz, **kwargs)
                     for a, b in np.asarray(bounds, dtype=int)])


# --------------------------------------------------------------------------- 4. Kalman tracker
@dataclass
class SinusoidTrackerSettings:
    """Noise settings of :class:`SinusoidTrackerKF` (per-sample random-walk σ and measurement σ)."""

    mean_rw_mps2: float = 0.01
    amplitude_rw_mps2: float = 0.02
    freq_rw_hz: float = 0.002
    phase_rw_rad: float = 0.01
    meas_sigma_mps2: float = 0.5
    init_freq_sigma_hz: float = 0.3


class SinusoidTrackerKF:
    """Technique 4: EKF tracking ``a_k = M + A·sin(Φ_k)``, ``Φ_{k+1} = Φ_k + 2π·F·Ts``, state
    ``[M (m/s²), A (m/s²), F (Hz), Φ (rad)]`` (Appendix D). The thesis found it hard to converge on
    real data; it works on stationary synthetic signals."""

    def __init__(self, sample_rate_hz: float, init_freq_hz: float = 1.8,
                 init_mean_mps2: float = 9.81, init_amplitude_mps2: float = 1.0,
                 settings: SinusoidTrackerSettings | None = None):
        self.settings = settings or SinusoidTrackerSettings()
        s = self.settings
        self.ts_s = 1.0 / sample_rate_hz
        self.state = np.array([init_mean_mps2, init_amplitude_mps2, init_freq_hz, 0.0])
        self.cov = np.diag([1.0, 1.0, s.init_freq_sigma_hz**2, np.pi**2])
        self.q = np.diag([s.mean_rw_mps2, s.amplitude_rw_mps2, s.freq_rw_hz, s.phase_rw_rad]) ** 2
        self.trans = np.eye(4)
        self.trans[3, 2] = 2 * np.pi * self.ts_s

    def update(self, accel_norm_mps2: float) -> float:
        """Predict one sample and update with the measured magnitude; returns F (Hz)."""
        x = self.trans @ self.state
        p = self.trans @ self.cov @ self.trans.T + self.q
        m, a, _, ph = x
        h = np.array([1.0, np.sin(ph), 0.0, a * np.cos(ph)])
        innov = accel_norm_mps2 - (m + a * np.sin(ph))
        ph_vec = p @ h
        s = float(h @ ph_vec) + self.settings.meas_sigma_mps2**2
        gain = ph_vec / s
        x = x + gain * innov
        p = p - np.outer(gain, ph_vec)
        if x[1] < 0:  # keep A > 0: (−A, Φ) ≡ (A, Φ + π)
            x[1], x[3] = -x[1], x[3] + np.pi
            flip = np.diag([1.0, -1.0, 1.0, 1.0])
            p = flip @ p @ flip
        x[3] = np.mod(x[3], 2 * np.pi)
        self.state, self.cov = x, 0.5 * (p + p.T)
        return float(x[2])


def kalman_tracker_frequency(accel_norm_mps2: np.ndarray, sample_rate_hz: float,
                             init_freq_hz: float | None = None,
                             settings: SinusoidTrackerSettings | None = None) -> np.ndarray:
    """Batch run of :class:`SinusoidTrackerKF` (initial F from the periodogram of the first 2 s
    unless given); frequency (Hz) at every sample."""
    x = np.asarray(accel_norm_mps2, dtype=float)
    n0 = min(x.size, int(2 * sample_rate_hz))
    if init_freq_hz is None:
        init_freq_hz = periodogram_frequency(x[:n0], sample_rate_hz)
        if not np.isfinite(init_freq_hz):
            init_freq_hz = 1.8
    kf = SinusoidTrackerKF(sample_rate_hz, init_freq_hz, float(np.mean(x[:n0])),
                           float(np.std(x[:n0]) * np.sqrt(2)), settings)
    return np.array([kf.update(v) for v in x])
