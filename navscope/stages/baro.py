"""Barometric altimetry stage ``baro`` (thesis §4.1): ``/baro`` pressure -> heights.

Standard-atmosphere altitude, 5 s moving average, vertical speed, floor changes and, when the
recording has receiver fixes (``/gps/fix``, ellipsoidal heights), the absolute calibration and
weather-drift bias filter of :mod:`estimators.baro` (first ``calibration_window_s`` of fixes with
a vertical σ ≤ ``max_gps_sigma_m``, from the fix covariance; then gated updates every
``update_interval_s``). Without fixes the heights are differential (relative to the first
sample).

Logged: ``/baro/height_m`` (raw, filtered), ``/baro/altitude_std_m`` (standard atmosphere,
uncalibrated), ``/baro/bias_m`` (value, sigma), ``/baro/vertical_speed_mps``, floor changes as
``/events`` lines "baro: floor change +1 (+3.9 m) ...", metrics ``/metrics/baro/...`` against
``/truth/state`` (height RMS / p95 / max, floor changes detected and true).
``block.products["baro"]``: ``stamp_ns``, ``height_m`` (filtered), ``calibrated``,
``vertical_speed_mps``, ``floor_changes_ns`` ((start, end) of each floor change; the PNS's
stair speed model reads them).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators.baro import BaroBiasConfig, baro_heights
from estimators.receiver_analysis import interpolate_reference
from navscope.pipeline import Block


@dataclass
class BaroStageSettings:
    enabled: bool = field(default=True, metadata={"doc": "barometric heights from /baro"})
    window_s: float = field(default=5.0, metadata={"doc": "moving-average window (s)"})
    calibration_window_s: float = field(default=60.0, metadata={
        "doc": "initial calibration: first seconds of good /gps/fix heights (median offset)"})
    max_gps_sigma_m: float = field(default=10.0, metadata={
        "doc": "fixes with a larger vertical 1-sigma are not used (m)"})
    default_gps_sigma_m: float = field(default=4.0, metadata={
        "doc": "vertical 1-sigma of fixes without a covariance (m)"})
    recalibrate: bool = field(default=True, metadata={
        "doc": "keep estimating the weather drift from good fixes after the calibration"})
    drift_m_per_sqrt_h: float = field(default=4.0, metadata={
        "doc": "weather random walk of the bias (m/sqrt(h)), about 0.5 hPa/sqrt(h)"})
    update_interval_s: float = field(default=30.0, metadata={
        "doc": "at most one bias update per interval (GPS error correlation time, s)"})
    speed_threshold_mps: float = field(default=0.15, metadata={
        "doc": "floor change: |vertical speed| above this (m/s)"})
    min_floor_change_m: float = field(default=2.0, metadata={
        "doc": "floor change: smallest height change reported (m)"})
    floor_height_m: float = field(default=3.5, metadata={"doc": "height of one floor (m)"})
    score_start_s: float = field(default=0.0, metadata={
        "doc": "scoring starts this long after the recording start (s)"})


def _floor_changes(t_ns, floor, min_dwell_s: float = 3.0) -> int:
    """Number of changes of the reference floor index, ignoring visits shorter than
    ``min_dwell_s`` (the index flickers at half-floor heights on the stairs)."""
    f = np.asarray(floor)
    edges = np.flatnonzero(np.diff(f)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [len(f)]])
    dwell = (np.asarray(t_ns)[ends - 1] - np.asarray(t_ns)[starts]) * 1e-9
    kept = [f[a] for a, d in zip(starts, dwell, strict=True) if d >= min_dwell_s]
    return int(sum(1 for a, b in zip(kept, kept[1:], strict=False) if a != b))


class BaroStage:
    """Barometric height (calibrated against GPS fixes when present), vertical speed and
    floor changes under ``/baro/...``."""

    name = "baro"
    Settings = BaroStageSettings

    def __init__(self, settings: BaroStageSettings):
        self.settings = settings
        self.metrics: dict = {}

    def wants(self, block: Block) -> bool:
        return block.has("/baro")

    def process(self, block: Block, sink) -> None:
        s = self.settings
        baro = block.columns["/baro"]
        t_ns = baro["stamp_ns"]
        t0 = int(t_ns[0])
        ts = (t_ns - t0) * 1e-9
        gps_t = gps_h = gps_s = None
        fix = block.columns.get("/gps/fix")
        if fix is not None and len(fix["stamp_ns"]):
            ok = (fix["status"] >= 0) & np.isfinite(fix["height_m"])
            gps_t = (fix["stamp_ns"][ok] - t0) * 1e-9
            gps_h = fix["height_m"][ok]
            cov = fix["covariance_enu_m2"][ok]
            var_u = cov[:, 8] if cov.ndim == 2 and cov.shape[1] == 9 else np.zeros(len(gps_h))
            gps_s = np.where(var_u > 0, np.sqrt(np.abs(var_u)), s.default_gps_sigma_m)
        cfg = BaroBiasConfig(calibration_window_s=s.calibration_window_s,
                             max_gps_sigma_m=s.max_gps_sigma_m, recalibrate=s.recalibrate,
                             drift_m_per_sqrt_h=s.drift_m_per_sqrt_h,
                             update_interval_s=s.update_interval_s)
        res = baro_heights(ts, baro["pressure_Pa"], gps_t, gps_h, gps_s, s.window_s, cfg,
                           floor_kwargs={"speed_threshold_mps": s.speed_threshold_mps,
                                         "min_change_m": s.min_floor_change_m,
                                         "floor_height_m": s.floor_height_m})
        calibrated = np.isfinite(res.height_m).any()
        if calibrated:
            h_raw, h_f = res.height_m, res.height_filtered_m
        else:  # differential heights about the first filtered sample
            ref = res.altitude_filtered_m[np.isfinite(res.altitude_filtered_m)][0]
            h_raw, h_f = res.altitude_m - ref, res.altitude_filtered_m - ref
        sink.scalars("/baro/height_m", t_ns, np.column_stack([h_raw, h_f]), ["raw", "filtered"])
        sink.scalars("/baro/altitude_std_m", t_ns, res.altitude_m)
        sink.scalars("/baro/vertical_speed_mps", t_ns, res.vertical_speed_mps)
        if calibrated:
            sink.scalars("/baro/bias_m", t_ns, np.column_stack([res.bias_m, res.bias_sigma_m]),
                         ["bias", "sigma"])
        events = block.products.get("events")
        if events is not None:
            if calibrated and np.isfinite(res.calibrated_at_s):
                events.add(t0 + int(res.calibrated_at_s * 1e9),
                           f"baro: calibrated against GPS heights (bias "
                           f"{res.bias_filter.bias_m:+.1f} m)")
            for fc in res.floor_changes:
                events.add(t0 + int(fc.start_s * 1e9),
                           f"baro: floor change {fc.floors:+d} ({fc.height_change_m:+.1f} m in "
                           f"{fc.end_s - fc.start_s:.0f} s)")
        block.products["baro"] = {"stamp_ns": t_ns, "height_m": h_f, "calibrated": calibrated,
                                  "vertical_speed_mps": res.vertical_speed_mps,
                                  "floor_changes_ns": [(t0 + int(fc.start_s * 1e9),
                                                        t0 + int(fc.end_s * 1e9))
                                                       for fc in res.floor_changes]}
        self.metrics = {"floor_changes_detected": float(len(res.floor_changes))}
        if block.has("/truth/state"):
            self._score(block, t_ns, h_f, calibrated, res.floor_changes)

    def _score(self, block, t_ns, h_f, calibrated, changes) -> None:
        """Height errors against ``/truth/state`` (the only truth read of this stage)."""
        truth = block.columns["/truth/state"]
        t0 = int(truth["stamp_ns"][0])
        href = interpolate_reference((truth["stamp_ns"] - t0) * 1e-9, truth["height_m"],
                                     (t_ns - t0) * 1e-9, 1.0)
        floor = truth.get("floor")
        if floor is not None and len(floor):
            self.metrics["floor_changes_true"] = float(_floor_changes(truth["stamp_ns"], floor))
        if not calibrated:
            return
        keep = (t_ns - block.start_ns) * 1e-9 >= self.settings.score_start_s
        err = np.abs(h_f - href)[keep]
        err = err[np.isfinite(err)]
        if err.size:
            self.metrics.update(height_rms_m=float(np.sqrt(np.mean(err**2))),
                                height_p95_m=float(np.percentile(err, 95)),
                                height_max_m=float(err.max()))

    def finish(self, sink) -> None:
        for key, value in self.metrics.items():
            if np.isfinite(value):
                sink.metric(f"/metrics/baro/{key}", value)
