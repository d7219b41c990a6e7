"""Receiver performance analysis stage ``receiver`` (thesis §2.3): each fix stream (``gps``,
``gps2``) against the reference ``/truth/state`` (simulation truth or an imported RTK solution).

Metrics per stream under ``/metrics/receiver/<stream>/``: ``rms_2d_m``, ``bias_2d_m``,
``sigma_2d_m``, ``rms_3d_m``, ``bias_3d_m``, ``sigma_3d_m``, ``p95_2d_m``, ``max_2d_m``,
``rms_vertical_m``, ``ttff_s`` (recording start to the first valid fix), ``availability`` (valid
fix epochs / expected epochs at ``rate_hz``, valid = status ok and ≥ 4 satellites when the
quality topic gives the count), ``path_distance_rms_m`` / ``path_distance_p95_m`` (distance to
the reference path). Series: ``/receiver/<stream>/error_2d_m``, ``/receiver/<stream>/error_up_m``,
``/receiver/<stream>/path_distance_m``; a markdown table ``/receiver/table`` (TextDocument).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import rerun as rr

from estimators.receiver_analysis import (
    accuracy_stats,
    distance_to_path_m,
    epoch_availability,
    interpolate_reference,
    ne_errors_m,
    ttff_s,
)
from navscope.pipeline import Block
from navscope.stages.basic import to_enu


@dataclass
class ReceiverSettings:
    enabled: bool = field(default=True, metadata={
        "doc": "receiver performance analysis of /gps and /gps2 against /truth/state"})
    rate_hz: float = field(default=1.0, metadata={"doc": "expected fix rate for availability"})
    min_satellites: int = field(default=4, metadata={"doc": "validity rule: satellites used"})
    max_reference_gap_s: float = field(default=2.0, metadata={
        "doc": "largest reference gap bridged by interpolation (s)"})
    score_start_s: float = field(default=0.0, metadata={
        "doc": "accuracy scored from this time after the recording start (s)"})


def _sat_counts(block: Block, stream: str, t_ns) -> np.ndarray | None:
    quality = block.messages.get(f"/{stream}/quality")
    if not quality:
        return None
    qt = np.array([q.stamp_ns for q in quality], np.int64)
    qn = np.array([q.num_sats_used for q in quality], float)
    idx = np.clip(np.searchsorted(qt, t_ns), 0, len(qt) - 1)
    prev = np.clip(idx - 1, 0, len(qt) - 1)
    best = np.where(np.abs(qt[prev] - t_ns) < np.abs(qt[idx] - t_ns), prev, idx)
    return np.where(np.abs(qt[best] - t_ns) <= 5e8, qn[best], np.nan)


class ReceiverStage:
    """Receiver performance (RMS, bias2D, σ2D, 3-D, TTFF, availability, distance to the
    reference path) per fix stream against the reference, as metrics and a table."""

    name = "receiver"
    Settings = ReceiverSettings

    def __init__(self, settings: ReceiverSettings):
        self.settings = settings
        self.metrics: dict[str, dict] = {}

    def wants(self, block: Block) -> bool:
        return block.has("/truth/state") and (block.has("/gps/fix") or block.has("/gps2/fix"))

    def process(self, block: Block, sink) -> None:
        s = self.settings
        truth = block.columns["/truth/state"]
        ok_t = np.isfinite(truth["lat_deg"])
        tt = truth["stamp_ns"][ok_t]
        ref = np.column_stack([truth["lat_deg"][ok_t], truth["lon_deg"][ok_t],
                               truth["height_m"][ok_t]])
        if len(tt) < 2:
            return
        t0 = block.start_ns
        path_en = to_enu(block, ref[:, 0], ref[:, 1], ref[:, 2])[:, :2]
        for stream in ("gps", "gps2"):
            fix = block.columns.get(f"/{stream}/fix")
            if fix is None or not len(fix["stamp_ns"]):
                continue
            t = fix["stamp_ns"]
            valid = (fix["status"] >= 0) & np.isfinite(fix["lat_deg"])
            nsat = _sat_counts(block, stream, t)
            if nsat is not None:
                valid &= ~(nsat < s.min_satellites)
            m: dict = {
                "ttff_s": ttff_s(0.0, (t - t0) * 1e-9, valid),
                "availability": epoch_availability((t - t0) * 1e-9, 0.0,
                                                   (max(int(t[-1]), int(tt[-1])) - t0) * 1e-9,
                                                   s.rate_hz, valid),
            }
            scored = valid & ((t - t0) * 1e-9 >= s.score_start_s)
            r = interpolate_reference((tt - t0) * 1e-9, ref, (t[scored] - t0) * 1e-9,
                                      s.max_reference_gap_s)
            dn, de = ne_errors_m(fix["lat_deg"][scored], fix["lon_deg"][scored], r[:, 0], r[:, 1])
            du = fix["height_m"][scored] - r[:, 2]
            stats = accuracy_stats(dn, de, du)
            m.update({k: v for k, v in stats.as_dict().items()
                      if k not in ("mean_n_m", "mean_e_m", "mean_u_m")})
            m["n"] = float(stats.n)
            ts = t[scored]
            fin = np.isfinite(dn) & np.isfinite(de)
            sink.scalars(f"/receiver/{stream}/error_2d_m", ts[fin], np.hypot(dn, de)[fin])
            finu = np.isfinite(du)
            sink.scalars(f"/receiver/{stream}/error_up_m", ts[finu], du[finu])
            en = to_enu(block, fix["lat_deg"][scored], fix["lon_deg"][scored],
                        fix["height_m"][scored])[:, :2]
            dist = distance_to_path_m(en, path_en)
            okd = np.isfinite(dist)
            sink.scalars(f"/receiver/{stream}/path_distance_m", ts[okd], dist[okd])
            if okd.any():
                m["path_distance_rms_m"] = float(np.sqrt(np.mean(dist[okd] ** 2)))
                m["path_distance_p95_m"] = float(np.percentile(dist[okd], 95))
            self.metrics[stream] = m
        if self.metrics:
            sink.static("/receiver/table", rr.TextDocument(self.table(),
                                                           media_type="text/markdown"))

    def table(self) -> str:
        """Markdown table of the metrics, one column per stream."""
        keys = ["rms_2d_m", "bias_2d_m", "sigma_2d_m", "rms_3d_m", "bias_3d_m", "sigma_3d_m",
                "p95_2d_m", "max_2d_m", "rms_vertical_m", "ttff_s", "availability",
                "path_distance_rms_m", "n"]
        streams = sorted(self.metrics)
        lines = ["| metric | " + " | ".join(streams) + " |",
                 "|---|" + "---|" * len(streams)]
        for k in keys:
            vals = [self.metrics[st].get(k, np.nan) for st in streams]
            lines.append(f"| {k} | " + " | ".join(f"{v:.3g}" for v in vals) + " |")
        return "\n".join(lines)

    def finish(self, sink) -> None:
        for stream, m in self.metrics.items():
            for key, value in m.items():
                if np.isfinite(value):
                    sink.metric(f"/metrics/receiver/{stream}/{key}", value)
