"""Shared helpers of the benchmark scripts: figures as machine-readable records and the
performance budget of DESIGN.md ("Performance budget").

Every ``bench_*.py`` accepts ``--json OUT``; it writes ``{"script", "args", "figures": [...]}``
where each figure is ``{name, unit, median, min, max, runs, budget, met, peers}``:

* ``budget``: ``{"value", "op", "source"}`` (``op`` is ``<=`` or ``>=``; ``source`` quotes the
  DESIGN.md line or the issue target) or ``None``;
* ``peers``: ``[{"name", "median", "ratio"}]`` measured in the same run on the same data, with
  ``ratio = peer median / navscope median`` (> 1: navscope is faster / smaller).
"""

from __future__ import annotations

import json
import platform
import statistics
import sys
from pathlib import Path

# figure name -> (budget value, op, source); DESIGN.md "Performance budget" unless marked
BUDGETS: dict[str, tuple[float, str, str]] = {
    "attitude_batch_us_per_sample": (
        5.0, "<=", "DESIGN.md: drift-free attitude filter, warm, batch mode <= 5 us per sample"),
    "attitude_stream_us_per_sample": (
        50.0, "<=", "DESIGN.md: drift-free attitude filter, streaming mode <= 50 us per sample"),
    "replay_pocket_walk_1h_s": (
        10.0, "<=", "DESIGN.md: end-to-end replay of one hour with every estimator and the "
                    ".rrd written <= 10 s"),
    "replay_urban_drive_1h_s": (
        10.0, "<=", "DESIGN.md: end-to-end replay of one hour with every estimator and the "
                    ".rrd written <= 10 s"),
    "replay_pocket_walk_1h_x_realtime": (360.0, ">=", "DESIGN.md: >= 360x real time"),
    "replay_urban_drive_1h_x_realtime": (360.0, ">=", "DESIGN.md: >= 360x real time"),
    "replay_pocket_walk_1h_peak_rss_MB": (1000.0, "<=", "DESIGN.md: peak memory <= 1 GB"),
    "replay_urban_drive_1h_peak_rss_MB": (1000.0, "<=", "DESIGN.md: peak memory <= 1 GB"),
    "replay_memory_growth_4h_vs_1h": (
        1.2, "<=", "DESIGN.md: memory flat in recording length (taken as peak RSS at 4 h "
                   "<= 1.2 x peak RSS at 1 h)"),
    "mcap_bulk_read_s_per_h": (1.0, "<=", "DESIGN.md: MCAP decode of one hour of 100 Hz IMU "
                                          "<= 1 s"),
    "acquisition_grid_ms": (25.0, "<=", "DESIGN.md: acquisition <= 25 ms wall for 32 PRN x "
                                        "41 bins x 1 ms at 4 Msps, warm"),
    "record_soak_lost_messages": (0.0, "<=", "DESIGN.md: three devices with a 1 kHz IMU, no "
                                             "message lost over 30 minutes"),
    "simulate_pocket_walk_s_per_h": (60.0, "<=", "issue 3 target: simulate one hour <= 60 s"),
    "pns_features_and_batch_s_per_h": (2.0, "<=", "issue 6 target: features + PNS <= 2 s per "
                                                  "hour"),
    "vehicle_ins_tight_ekf_cpu_s_per_h": (5.0, "<=", "issue 7 target: INS + tight EKF <= 5 s "
                                                     "per hour"),
    "montecarlo_fig2_21_s": (60.0, "<=", "issue 8 target: Fig. 2.21 Monte Carlo <= 60 s"),
}


def figure(name: str, unit: str, samples, peers: dict | None = None,
           budget: tuple[float, str, str] | None = None) -> dict:
    """A figure from repeated measurements ``samples`` (or one value) and peers measured in the
    same run (``{peer name: samples or value}``); the budget comes from :data:`BUDGETS`."""
    xs = [float(x) for x in (samples if isinstance(samples, list | tuple) else [samples])]
    med = statistics.median(xs)
    b = budget or BUDGETS.get(name)
    out = {"name": name, "unit": unit, "median": med, "min": min(xs), "max": max(xs),
           "runs": len(xs), "budget": None, "met": None, "peers": []}
    if b is not None:
        value, op, source = b
        out["budget"] = {"value": value, "op": op, "source": source}
        out["met"] = bool(med <= value if op == "<=" else med >= value)
    for peer, ps in (peers or {}).items():
        ps = [float(x) for x in (ps if isinstance(ps, list | tuple) else [ps])]
        pm = statistics.median(ps)
        out["peers"].append({"name": peer, "median": pm, "runs": len(ps),
                             "ratio": pm / med if med else None})
    return out


def write_json(path: str | None, script: str, figures: list[dict], notes: list[str] = ()) -> None:
    """Write the figures of one benchmark script to ``path`` (nothing when ``path`` is None)."""
    if not path:
        return
    doc = {"script": Path(script).name, "args": sys.argv[1:], "python": platform.python_version(),
           "figures": figures, "notes": list(notes)}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(doc, indent=2) + "\n")


def add_json_arg(parser) -> None:
    parser.add_argument("--json", metavar="OUT", help="write the figures as JSON to OUT")


class _Null:
    """Accepts any attribute and call (stands in for ``sink.rec``)."""

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return self

    def __call__(self, *args, **kwargs):
        return self


class MetricSink:
    """Stands in for :class:`navscope.sink.RerunSink` in the reports: keeps the static
    ``/metrics/...`` values and drops every other call (reading a long run's ``.rrd`` back is too
    heavy for a small machine; ``navscope replay --save`` logs the same values)."""

    def __init__(self):
        self.metrics: dict[str, float] = {}
        self.entities: set[str] = set()
        self.rec = _Null()

    def metric(self, path, value):
        self.metrics[path] = float(value)

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args, **kwargs: None


REAL_WALK = Path(__file__).resolve().parents[2] / "shared/data/rtklibexplorer-gnss-imu/walk_0827"


def quiet_cli(args: list[str]) -> None:
    """``navscope ARGS`` with its stdout (import and simulation tables) kept out of a report;
    a failure still raises."""
    import contextlib
    import io

    from navscope.cli import main as cli

    with contextlib.redirect_stdout(io.StringIO()):
        rc = cli(args)
    if rc:
        raise RuntimeError(f"navscope {' '.join(args)} failed (exit {rc})")


def real_walk_mcap(workdir: Path) -> Path | None:
    """walk_0827 imported into ``workdir`` (once, quietly) as ``walk_0827.mcap``; None without
    ``../shared``."""
    if not REAL_WALK.is_dir():
        return None
    mcap = Path(workdir) / "walk_0827.mcap"
    if not mcap.exists():
        quiet_cli(["import", str(REAL_WALK), "-o", str(mcap)])
    return mcap


def real_walk_outage(workdir: Path):
    """walk_0827 imported into ``workdir`` (once) with the issue-10 outage: 60 s of ``/gps`` cut
    in the middle of its fixes; NAV-PVT carries no HDOP, so ``/gps/quality`` (NaN HDOP, which
    the PNS reliability mask treats as bad) is dropped too and both stages use the fix's own
    covariance. Returns (mcap, drops, outage start s, end s, first fix s from the recording
    start), or None without ``../shared``."""
    import numpy as np

    from navscope.source import load, open_recording

    mcap = real_walk_mcap(workdir)
    if mcap is None:
        return None
    rec = load(open_recording(mcap))  # all topics: the drop windows count from its start
    tf = (np.asarray(rec.columns["/gps/fix"]["stamp_ns"], np.int64) - rec.start_ns) / 1e9
    mid = 0.5 * (tf[0] + tf[-1])
    t0, t1 = round(mid - 30.0), round(mid + 30.0)
    return mcap, [f"/gps/**@{t0}:{t1}", "/gps/quality"], t0, t1, float(tf[0])
