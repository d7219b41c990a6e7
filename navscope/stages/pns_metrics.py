"""PNS scoring against the reference (``/truth/state`` and the ``step`` lines of
``/truth/events``): only this stage reads truth, the ``pns`` stage never does.

Scoring window: from the last GPS fix (detected from ``/gps/fix`` in the data, i.e. after any
``--drop``) to the end when GPS stops at least ``min_outage_s`` before the end — "errors scored
after GPS is removed" — otherwise from ``score_start_s`` (the initial alignment) to the end.

Metrics (static, one value each, ``/metrics/pns/...``):

- ``distance_error_pct``: PNS distance (∫ speed dt) vs true horizontal distance over
  [``score_start_s``, end], signed %; ``distance_error_no_gps_pct`` over the scoring window;
- ``max_2d_error_m``, ``final_2d_error_m``, ``p95_2d_error_m``, ``rms_2d_error_m`` over the
  scoring window; ``max_2d_error_pct_distance`` and ``final_2d_error_pct_distance`` in % of the
  true distance walked over the whole recording; ``distance_walked_m``, ``gps_end_s`` (s from the
  start, NaN when GPS covers the whole recording) and ``scored_s``;
- ``step_count_error_pct`` (signed) and ``step_count_error`` (detected − true) against the
  ``step`` truth events, ``steps_true``;
- ``walking_direction_error_mean_deg`` / ``walking_direction_error_rms_deg``: |wrapped
  estimate − truth| while both are walking, after ``score_start_s``;
- with the unconstrained mode, the same 2-D figures of ``pns_constrained`` under
  ``/metrics/pns/constrained_*``.

Series: ``/errors/pns_2d_m`` (and ``/errors/pns_constrained_2d_m``) at ``log_rate_hz``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from estimators import frames as fr
from navscope.pipeline import Block
from navscope.stages.basic import to_enu


@dataclass
class PnsMetricsSettings:
    enabled: bool = field(default=True, metadata={"doc": "score the PNS against the reference"})
    score_start_s: float = field(default=10.0, metadata={
        "doc": "scoring starts this many s after the recording start (initial alignment)"})
    min_outage_s: float = field(default=10.0, metadata={
        "doc": "score after the last GPS fix only if GPS stops at least this long before the end"})
    log_rate_hz: float = field(default=10.0, metadata={"doc": "rate of /errors/pns_2d_m"})


def last_gps_fix_ns(block: Block) -> int | None:
    fix = block.columns.get("/gps/fix")
    if fix is None or not len(fix["stamp_ns"]):
        return None
    ok = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"])
    return int(fix["stamp_ns"][ok].max()) if ok.any() else None


class PnsMetricsStage:
    """PNS accuracy against truth: ``/metrics/pns/...`` and ``/errors/pns_2d_m``."""

    name = "pns_metrics"
    after = ("pns",)  # stages whose products it reads
    Settings = PnsMetricsSettings

    def __init__(self, settings: PnsMetricsSettings):
        self.settings = settings

    def wants(self, block: Block) -> bool:
        return block.has("/truth/state") and "pns" in block.products

    def process(self, block: Block, sink) -> None:
        s = self.settings
        pns = block.products["pns"]
        truth = block.columns["/truth/state"]
        t_ns = np.asarray(pns["t_ns"], np.int64)
        t0 = block.start_ns
        tt = np.asarray(truth["stamp_ns"], np.int64)
        ok = np.isfinite(truth["lat_deg"])
        t_end = int(t_ns[-1])
        score0 = t0 + int(s.score_start_s * 1e9)
        # steps
        true_steps = [e.stamp_ns for e in block.messages.get("/truth/events", [])
                      if e.text == "step"]
        if true_steps:
            n_true = len(true_steps)
            n_det = len(pns["step_times_ns"])
            sink.metric("/metrics/pns/steps_true", n_true)
            sink.metric("/metrics/pns/step_count_error", n_det - n_true)
            sink.metric("/metrics/pns/step_count_error_pct", 100.0 * (n_det - n_true) / n_true)
        if not ok.any():
            return
        enu = to_enu(block, truth["lat_deg"][ok], truth["lon_deg"][ok], truth["height_m"][ok])
        tt_ok = tt[ok]
        step_true = np.hypot(np.diff(enu[:, 0]), np.diff(enu[:, 1]))
        walked = float(step_true.sum())
        sink.metric("/metrics/pns/distance_walked_m", walked)
        last_fix = last_gps_fix_ns(block)
        gps_removed = last_fix is not None and (t_end - last_fix) / 1e9 >= s.min_outage_s
        win0 = max(last_fix, score0) if gps_removed else score0
        if last_fix is None:
            win0 = score0
        sink.metric("/metrics/pns/gps_end_s", (last_fix - t0) / 1e9 if gps_removed
                    else float("nan"))
        sink.metric("/metrics/pns/scored_s", (t_end - win0) / 1e9)
        cum_true = np.concatenate([[0.0], np.cumsum(step_true)])

        def true_distance(a_ns, b_ns):
            return float(np.interp(b_ns, tt_ok, cum_true) - np.interp(a_ns, tt_ok, cum_true))

        speed = pns.get("speed_mps")
        if speed is not None:
            t_s = (t_ns - t0) / 1e9
            cum = np.concatenate([[0.0], np.cumsum(speed[:-1] * np.diff(t_s))])
            for name, a_ns in (("distance_error_pct", score0), ("distance_error_no_gps_pct",
                                                                  win0)):
                d_true = true_distance(a_ns, t_end)
                d_pns = float(np.interp(t_end, t_ns, cum) - np.interp(a_ns, t_ns, cum))
                if d_true > 1.0:
                    sink.metric(f"/metrics/pns/{name}", 100.0 * (d_pns - d_true) / d_true)
        dec = max(1, int(round(1e9 / np.median(np.diff(t_ns)) / s.log_rate_hz)))
        for source, key, prefix in (("pns", "pos_ned_m", ""),
                                    ("pns_constrained", "constrained_pos_ned_m", "constrained_")):
            pos = pns.get(key)
            if pos is None:
                continue
            east_t = np.interp(t_ns, tt_ok, enu[:, 0])
            north_t = np.interp(t_ns, tt_ok, enu[:, 1])
            err = np.hypot(pos[:, 0] - north_t, pos[:, 1] - east_t)
            sel = t_ns >= win0
            sink.scalars(f"/errors/{source}_2d_m", t_ns[::dec], err[::dec])
            e = err[sel & np.isfinite(err)]
            if not e.size:
                continue
            sink.metric(f"/metrics/pns/{prefix}max_2d_error_m", float(e.max()))
            sink.metric(f"/metrics/pns/{prefix}final_2d_error_m", float(e[-1]))
            sink.metric(f"/metrics/pns/{prefix}p95_2d_error_m", float(np.percentile(e, 95)))
            sink.metric(f"/metrics/pns/{prefix}rms_2d_error_m", float(np.sqrt(np.mean(e * e))))
            if walked > 1.0:
                sink.metric(f"/metrics/pns/{prefix}max_2d_error_pct_distance",
                            100.0 * float(e.max()) / walked)
                sink.metric(f"/metrics/pns/{prefix}final_2d_error_pct_distance",
                            100.0 * float(e[-1]) / walked)
        wh = pns.get("walking_heading_deg")
        truth_wh = truth["walking_heading_deg"]
        if wh is not None and np.isfinite(truth_wh).any():
            tw = np.interp(t_ns, tt, np.arange(tt.size)).round().astype(int)
            ref = truth_wh[np.clip(tw, 0, tt.size - 1)]
            d = np.abs(fr.wrap_deg(np.asarray(wh) - ref))
            sel = (t_ns >= score0) & np.asarray(pns["walking"], bool) & np.isfinite(d)
            if sel.any():
                sink.metric("/metrics/pns/walking_direction_error_mean_deg", float(d[sel].mean()))
                sink.metric("/metrics/pns/walking_direction_error_rms_deg",
                            float(np.sqrt(np.mean(d[sel] ** 2))))

    def finish(self, sink) -> None:
        pass
