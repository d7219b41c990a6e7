"""Barometric altimetry (thesis §4.1, THESIS_NOTES §3.1).

Heights in metres, pressures in pascal, times in seconds, vertical speeds in m/s (up positive).

- Standard atmosphere (eq. 4.1, troposphere): ``z = (T0/γ)·[1 − (P/P0)^(γ·Ra/g0)]`` with
  P0 = 1013.25 hPa, T0 = 288.15 K, γ = 6.5 K/km, Ra = 287.1 J/(kg·K), g0 = 9.80665 m/s²
  (the simulator's own implementation, :mod:`estimators.sim.baro_model`, one model for both).
  1000 m ↔ 898.7 hPa, 5000 m ↔ 540.2 hPa.
- Differential use: :func:`differential_height_m`, the height change since a reference pressure
  (no calibration: the weather offset cancels over short times).
- Absolute use: the standard-atmosphere altitude plus a **bias** ``b`` (weather, geoid, sensor
  offset) so that ``h_ellipsoidal = z(P) + b``. :class:`BaroBiasFilter` calibrates ``b`` against
  GPS ellipsoidal heights: the *initial calibration* is the median of ``h_gps − z`` over the first
  ``calibration_window_s`` (60 s) of good fixes (vertical σ ≤ ``max_gps_sigma_m``, 10 m), its
  σ the spread of those differences divided by √(window / GPS error correlation time); after it
  the bias is a random-walk state (weather drift, ``drift_m_per_sqrt_h`` ≈ 0.5 hPa/h ≈ 4 m/√h)
  updated by good fixes at most once per ``update_interval_s`` (30 s, the GPS vertical error
  correlation time, so correlated errors are not counted as independent) with a χ² gate that
  rejects fixes inconsistent with the barometer (indoor/multipath fixes).
- Filtering: a centred (batch) or trailing (streaming) moving average over ``window_s``
  (5 s, Fig. 4.6); vertical speed = difference of the averaged height across one window.
- Floor changes: intervals where the |vertical speed| exceeds ``speed_threshold_mps``
  (0.15 m/s; stairs ≈ 0.4 m/s), gaps shorter than ``merge_gap_s`` merged (stair landings),
  kept when the height change reaches ``min_change_m`` (2 m); floors = round(Δh / floor height).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2 as _chi2

from estimators.sim.baro_model import standard_height_m, standard_pressure_pa

FLOOR_HEIGHT_M = 3.5  # thesis Fig. 4.6: one floor ≈ 3.5-4 m


def altitude_m_from_pressure(pressure_pa):
    """Standard-atmosphere altitude (m) of a static pressure (Pa), thesis eq. 4.1."""
    return standard_height_m(pressure_pa)


def pressure_pa_from_altitude(altitude_m):
    """Standard-atmosphere pressure (Pa) at an altitude (m), inverse of eq. 4.1."""
    return standard_pressure_pa(altitude_m)


def differential_height_m(pressure_pa, reference_pressure_pa):
    """Height (m) above the place where ``reference_pressure_pa`` was measured (differential
    use: ``z(P) − z(P_ref)``, independent of the sea-level pressure to first order)."""
    return altitude_m_from_pressure(pressure_pa) - altitude_m_from_pressure(reference_pressure_pa)


def moving_average(time_s, values, window_s: float = 5.0, causal: bool = False):
    """Moving average of ``values`` over a time window (s) on possibly irregular samples.

    Centred ``[t − W/2, t + W/2]`` (batch) or trailing ``[t − W, t]`` (``causal``, streaming).
    NaN samples are ignored; a window without samples gives NaN.
    """
    t = np.asarray(time_s, dtype=np.float64)
    x = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(x)
    csum = np.concatenate([[0.0], np.cumsum(np.where(ok, x, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(ok)])
    lo_t, hi_t = (t - window_s, t) if causal else (t - window_s / 2.0, t + window_s / 2.0)
    lo = np.searchsorted(t, lo_t, side="left")
    hi = np.searchsorted(t, hi_t, side="right")
    count = ccount[hi] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (csum[hi] - csum[lo]) / count, np.nan)


def vertical_speed_mps(time_s, height_m, window_s: float = 5.0, causal: bool = False):
    """Vertical speed (m/s, up) from a height series: the window average of the height over
    ``window_s`` differenced across one window, ``(h̄(t + W/2) − h̄(t − W/2)) / W`` (centred) or
    ``(h̄(t) − h̄(t − W)) / W`` (causal). Raw sample differences are far too noisy (§4.1)."""
    t = np.asarray(time_s, dtype=np.float64)
    h_avg = moving_average(t, height_m, window_s, causal)
    ok = np.isfinite(h_avg)
    if np.count_nonzero(ok) < 2:
        return np.full(t.shape, np.nan)

    def at(tq):
        out = np.interp(tq, t[ok], h_avg[ok])
        return np.where((tq < t[ok][0]) | (tq > t[ok][-1]), np.nan, out)

    if causal:
        return (h_avg - at(t - window_s)) / window_s
    return (at(t + window_s / 2.0) - at(t - window_s / 2.0)) / window_s


@dataclass(frozen=True)
class FloorChange:
    """A detected height change: time interval (s), height change (m, up positive) and the
    number of floors it amounts to (signed)."""

    start_s: float
    end_s: float
    height_change_m: float
    floors: int


def detect_floor_changes(time_s, height_m, vspeed_mps, speed_threshold_mps: float = 0.15,
                         min_change_m: float = 2.0, merge_gap_s: float = 5.0,
                         min_duration_s: float = 2.0,
                         floor_height_m: float = FLOOR_HEIGHT_M) -> list[FloorChange]:
    """Intervals of sustained vertical motion with their height change (see module docstring).

    ``height_m`` should be the filtered height and ``vspeed_mps`` the filtered vertical speed;
    the change is measured on ``height_m`` between the interval ends.
    """
    t = np.asarray(time_s, dtype=np.float64)
    h = np.asarray(height_m, dtype=np.float64)
    v = np.asarray(vspeed_mps, dtype=np.float64)
    moving = np.abs(np.nan_to_num(v)) > speed_threshold_mps
    if not moving.any():
        return []
    edges = np.diff(np.concatenate([[0], moving.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    merged: list[list[int]] = []
    for s, e in zip(starts, ends, strict=True):
        same_sign = merged and np.sign(v[s]) == np.sign(v[merged[-1][1]])
        if merged and same_sign and t[s] - t[merged[-1][1]] <= merge_gap_s:
            merged[-1][1] = e
        else:
            merged.append([s, e])
    out = []
    ok = np.isfinite(h)
    for s, e in merged:
        if t[e] - t[s] < min_duration_s:
            continue
        # heights just outside the motion interval (the averaged height lags by W/2 each side)
        i0 = max(0, np.searchsorted(t, t[s] - 1.0) - 1)
        i1 = min(len(t) - 1, np.searchsorted(t, t[e] + 1.0))
        h0 = h[i0] if ok[i0] else np.nan
        h1 = h[i1] if ok[i1] else np.nan
        dh = float(h1 - h0)
        if np.isfinite(dh) and abs(dh) >= min_change_m:
            out.append(FloorChange(float(t[s]), float(t[e]), dh,
                                   int(np.round(dh / floor_height_m)) or int(np.sign(dh))))
    return out


@dataclass
class BaroBiasConfig:
    """Calibration of the barometric bias against GPS ellipsoidal heights (module docstring)."""

    calibration_window_s: float = 60.0
    max_gps_sigma_m: float = 10.0
    gps_correlation_s: float = 30.0
    update_interval_s: float = 30.0
    drift_m_per_sqrt_h: float = 4.0  # ≈ 0.5 hPa/√h weather random walk near sea level
    recalibrate: bool = True  # False: calibrate once, then hold the bias
    gate_pfa: float = 1e-3
    min_calibration_fixes: int = 5


@dataclass
class BaroBiasFilter:
    """Scalar Kalman filter on the bias ``b`` (m) of ``h = z(P) + b`` (streaming object).

    ``update(t_s, baro_altitude_m, gps_height_m, gps_sigma_m)`` with each GPS fix (the
    standard-atmosphere altitude of the same instant); ``bias_at(t_s)`` -> (bias, σ) predicted
    to ``t_s``. Not calibrated (NaN) until the calibration window has enough good fixes.
    """

    config: BaroBiasConfig = field(default_factory=BaroBiasConfig)
    bias_m: float = np.nan
    var_m2: float = np.nan
    t_s: float = np.nan
    calibrated_at_s: float = np.nan
    accepted: int = 0
    rejected: int = 0
    _window: list = field(default_factory=list)
    _first_s: float = np.nan
    _last_update_s: float = -np.inf

    @property
    def calibrated(self) -> bool:
        return bool(np.isfinite(self.bias_m))

    def _q(self, dt_s: float) -> float:
        return self.config.drift_m_per_sqrt_h**2 * max(dt_s, 0.0) / 3600.0

    def bias_at(self, t_s: float) -> tuple[float, float]:
        if not self.calibrated:
            return np.nan, np.nan
        var = self.var_m2 + (self._q(t_s - self.t_s) if self.config.recalibrate else 0.0)
        return self.bias_m, float(np.sqrt(var))

    def update(self, t_s: float, baro_altitude_m: float, gps_height_m: float,
               gps_sigma_m: float) -> bool:
        """Use one GPS fix; returns whether it changed the bias (accepted)."""
        cfg = self.config
        d = gps_height_m - baro_altitude_m
        if not (np.isfinite(d) and np.isfinite(gps_sigma_m)) or gps_sigma_m > cfg.max_gps_sigma_m:
            return False
        if not self.calibrated:
            if not np.isfinite(self._first_s):
                self._first_s = t_s
            if t_s - self._first_s <= cfg.calibration_window_s:
                self._window.append((t_s, d, gps_sigma_m))
                return True
            if len(self._window) < cfg.min_calibration_fixes:
                self._window, self._first_s = [(t_s, d, gps_sigma_m)], t_s
                return True
            self._calibrate()
        if not cfg.recalibrate or t_s - self._last_update_s < cfg.update_interval_s:
            return False
        var_pred = self.var_m2 + self._q(t_s - self.t_s)
        innov = d - self.bias_m
        s = var_pred + gps_sigma_m**2
        if innov**2 / s > _chi2.ppf(1.0 - cfg.gate_pfa, 1):
            self.rejected += 1
            return False
        k = var_pred / s
        self.bias_m += k * innov
        self.var_m2 = (1.0 - k) * var_pred
        self.t_s = t_s
        self._last_update_s = t_s
        self.accepted += 1
        return True

    def _calibrate(self) -> None:
        cfg = self.config
        t, d, sig = (np.array(c) for c in zip(*self._window, strict=True))
        self.bias_m = float(np.median(d))
        span = max(t[-1] - t[0], 1.0)
        n_eff = max(1.0, span / cfg.gps_correlation_s)
        spread = 1.4826 * float(np.median(np.abs(d - self.bias_m)))
        sigma = max(spread, float(np.median(sig))) / np.sqrt(n_eff)
        self.var_m2 = sigma**2
        self.t_s = float(t[-1])
        self.calibrated_at_s = float(t[-1])
        self._last_update_s = float(t[-1])
        self._window = []

    def finish_calibration(self) -> None:
        """Calibrate from a window that ended early (the recording is shorter than it)."""
        if not self.calibrated and len(self._window) >= self.config.min_calibration_fixes:
            self._calibrate()


@dataclass
class BaroHeights:
    """Result of :func:`baro_heights` (arrays over the M barometer samples).

    ``altitude_m``: standard-atmosphere altitude; ``altitude_filtered_m``: its moving average;
    ``height_m``/``height_filtered_m``: calibrated ellipsoidal heights (NaN before the
    calibration); ``bias_m``/``bias_sigma_m``: the bias used at each sample; ``vertical_speed_mps``;
    ``floor_changes``; ``calibrated_at_s`` (time the initial calibration completed, NaN if never).
    """

    time_s: np.ndarray
    altitude_m: np.ndarray
    altitude_filtered_m: np.ndarray
    height_m: np.ndarray
    height_filtered_m: np.ndarray
    bias_m: np.ndarray
    bias_sigma_m: np.ndarray
    vertical_speed_mps: np.ndarray
    floor_changes: list
    calibrated_at_s: float
    bias_filter: BaroBiasFilter


def baro_heights(time_s, pressure_pa, gps_time_s=None, gps_height_m=None, gps_sigma_m=None,
                 window_s: float = 5.0, bias_config: BaroBiasConfig | None = None,
                 causal: bool = False, floor_kwargs: dict | None = None,
                 backfill: bool = True) -> BaroHeights:
    """Batch barometric processing: altitude, moving average, vertical speed, floor changes and,
    when GPS heights are given, calibrated ellipsoidal heights (bias filter fed in time order,
    each barometer sample using the bias known at its time; with ``backfill`` the samples
    before the initial calibration completed use it too, otherwise they stay NaN)."""
    t = np.asarray(time_s, dtype=np.float64)
    alt = altitude_m_from_pressure(pressure_pa)
    alt_f = moving_average(t, alt, window_s, causal)
    vs = vertical_speed_mps(t, alt, window_s, causal)
    floors = detect_floor_changes(t, alt_f, vs, **(floor_kwargs or {}))
    filt = BaroBiasFilter(bias_config or BaroBiasConfig())
    bias = np.full(t.shape, np.nan)
    bias_sig = np.full(t.shape, np.nan)
    if gps_time_s is not None and len(gps_time_s):
        gt = np.asarray(gps_time_s, dtype=np.float64)
        gh = np.asarray(gps_height_m, dtype=np.float64)
        gs = (np.full(gt.shape, 3.0) if gps_sigma_m is None
              else np.asarray(gps_sigma_m, dtype=np.float64))
        ok_f = np.isfinite(alt_f)
        baro_at_gps = (np.interp(gt, t[ok_f], alt_f[ok_f]) if ok_f.any()
                       else np.full(gt.shape, np.nan))
        baro_at_gps[(gt < t[0]) | (gt > t[-1])] = np.nan
        order = np.argsort(gt, kind="stable")
        # bias timeline: value after each GPS update, applied to the baro samples that follow
        events_t, events_b, events_s = [], [], []
        for i in order:
            filt.update(gt[i], baro_at_gps[i], gh[i], gs[i])
            if filt.calibrated:
                b, s = filt.bias_at(gt[i])
                events_t.append(gt[i])
                events_b.append(b)
                events_s.append(s)
        if not filt.calibrated:
            filt.finish_calibration()
            if filt.calibrated:
                events_t.append(filt.calibrated_at_s)
                events_b.append(filt.bias_m)
                events_s.append(np.sqrt(filt.var_m2))
        if events_t:
            et = np.asarray(events_t)
            k = np.searchsorted(et, t, side="right") - 1
            has = k >= 0
            bias[has] = np.asarray(events_b)[k[has]]
            q = filt.config.drift_m_per_sqrt_h**2 / 3600.0 if filt.config.recalibrate else 0.0
            dt = np.where(has, t - et[np.maximum(k, 0)], 0.0)
            bias_sig[has] = np.sqrt(np.asarray(events_s)[k[has]] ** 2 + q * dt[has])
            if backfill:  # samples of the calibration window use the initial calibration
                bias[~has] = events_b[0]
                bias_sig[~has] = events_s[0]
    return BaroHeights(t, alt, alt_f, alt + bias, alt_f + bias, bias, bias_sig, vs, floors,
                       filt.calibrated_at_s, filt)
