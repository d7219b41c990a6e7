"""Issue-10 live figures: the causal hybrid of ``navscope record --estimators`` (``live_hybrid``
stage) beside the replay's batch hybrid, on seeded pedestrian scenarios (and walk_0827).

    python benchmarks/report_live_hybrid.py [--scenarios indoor-walk pocket-walk handheld-walk]
                                            [--seeds 0 1 2 3 4] [--workdir DIR] [--real]

Per scenario and seed: live and batch 2-D p95 / max against truth, the live alignment latency
(first estimate − first fix) and the live stage's cost per IMU sample (its wall time in the
pipeline over the samples it read: the share of a core it needs live). ``--real``: walk_0827's
NAV-PVT fixes with the 60 s outage of ``report_hybrid.py --real``, 2-D error against the RTK
reference inside and outside the outage.

The figures come from the replay pipeline (``navscope replay --set live_hybrid.enabled=true``
runs the same stage on one block as the live view does on its windows, with the same result:
tests/test_stage_live_hybrid.py) with a sink that keeps the metrics and the error series.
Scoring reads truth, the estimators never do.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchlib import REAL_WALK, MetricSink, quiet_cli, real_walk_outage  # noqa: E402

from navscope import config, stages  # noqa: E402
from navscope.pipeline import Pipeline  # noqa: E402
from navscope.source import Drop, load, open_recording  # noqa: E402

FAST = ["spp.enabled=false", "receiver.enabled=false", "attitude.peers=false",
        "attitude.single_gyro=false", "baro.enabled=false", "aiding.enabled=false",
        "acquisition.enabled=false", "live_hybrid.enabled=true"]
ERRORS = ("/errors/hybrid_live_2d_m", "/errors/hybrid_2d_m")


class ErrorSink(MetricSink):
    """Keeps the metrics and the 2-D error series of both hybrids."""

    def __init__(self):
        super().__init__()
        self.errors: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def scalars(self, entity, t_ns, values, names=None):
        if entity in ERRORS:
            self.errors[entity] = (np.asarray(t_ns, np.int64), np.asarray(values, float))


class Timed:
    """A stage wrapper adding up the wall time of its ``process`` and ``finish``."""

    def __init__(self, stage):
        self.stage, self.name, self.seconds = stage, stage.name, 0.0
        self.after = getattr(stage, "after", ())

    def wants(self, block):
        return self.stage.wants(block)

    def process(self, block, sink):
        t0 = time.perf_counter()
        self.stage.process(block, sink)
        self.seconds += time.perf_counter() - t0

    def finish(self, sink):
        t0 = time.perf_counter()
        self.stage.finish(sink)
        self.seconds += time.perf_counter() - t0


def run(mcap: Path, drops=(), sets=()):
    block = load(open_recording(mcap), [Drop.parse(d) for d in drops])
    pipe = Pipeline(stages.ALL, config.load_overrides(None, [*FAST, *sets]))
    pipe.stages = [Timed(s) if s.name == "live_hybrid" else s for s in pipe.stages]
    sink = ErrorSink()
    pipe.run([block], sink)
    timed = next(s for s in pipe.stages if s.name == "live_hybrid")
    n_imu = len(block.columns["/imu"]["stamp_ns"])
    return sink, timed.seconds / n_imu * 1e6, block.start_ns


def _f(x, fmt=".1f"):
    return "—" if x is None or not np.isfinite(x) else format(x, fmt)


def section_sims(work: Path, scenarios, seeds):
    for scenario in scenarios:
        print(f"\n## {scenario} (default duration), seeds {', '.join(map(str, seeds))}")
        print("| seed | live p95 / max (m) | batch p95 / max (m) | alignment latency (s) | "
              "live cost (µs / IMU sample) |\n|---|---|---|---|---|")
        rows = []
        for seed in seeds:
            mcap = work / f"{scenario}_{seed}.mcap"
            if not mcap.exists():
                quiet_cli(["simulate", scenario, "-o", str(mcap), "--seed", str(seed)])
            sink, us, _ = run(mcap)
            m = sink.metrics
            row = [m.get(f"/metrics/hybrid_live/{k}", np.nan) for k in ("p95_2d_m", "max_2d_m")]
            row += [m.get(f"/metrics/hybrid/{k}", np.nan) for k in ("p95_2d_m", "max_2d_m")]
            row += [m.get("/metrics/hybrid_live/alignment_latency_s", np.nan), us]
            rows.append(row)
            print(f"| {seed} | {_f(row[0])} / {_f(row[1])} | {_f(row[2])} / {_f(row[3])} | "
                  f"{_f(row[4], '.2f')} | {_f(row[5], '.0f')} |")
        a = np.array(rows)
        print(f"| mean | {_f(a[:, 0].mean())} / {_f(a[:, 1].mean())} | {_f(a[:, 2].mean())} / "
              f"{_f(a[:, 3].mean())} | | {_f(a[:, 5].mean(), '.0f')} |")
        print(f"| worst | {_f(a[:, 0].max())} / {_f(a[:, 1].max())} | {_f(a[:, 2].max())} / "
              f"{_f(a[:, 3].max())} | {_f(np.abs(a[:, 4]).max(), '.2f')} | |")
        print(f"- reproduce a seed: `navscope simulate {scenario} --seed N -o s.mcap`, then "
              "`navscope replay s.mcap --save s.rrd --set live_hybrid.enabled=true`; the "
              "metrics are `/metrics/hybrid_live/...` beside `/metrics/hybrid/...`")


def section_real(work: Path):
    real = real_walk_outage(work)
    if real is None:
        print(f"\n## real walk_0827: skipped ({REAL_WALK} not present)")
        return
    mcap, drops, t0, t1, _first = real
    print(f"\n## real walk_0827 (no magnetometer: gyro-only heading), outage {t0}–{t1} s  "
          f"[`navscope replay {mcap.name} " + " ".join(f"--drop '{d}'" for d in drops)
          + " --set live_hybrid.enabled=true`]")
    sink, us, start_ns = run(mcap, drops)
    for entity, label in zip(ERRORS, ("live", "batch"), strict=True):
        if entity not in sink.errors:
            print(f"- {label}: no track")
            continue
        t_ns, err = sink.errors[entity]
        ts = (t_ns - start_ns) / 1e9
        inside = (ts >= t0) & (ts < t1)
        for name, sel in (("inside the outage", inside), ("outside", ~inside)):
            v = err[sel & np.isfinite(err)]
            print(f"- {label} {name}: p95 {np.percentile(v, 95):.2f} m, max {v.max():.2f} m")
    print(f"- live cost {us:.0f} µs per IMU sample")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="*", default=["indoor-walk", "pocket-walk",
                                                        "handheld-walk"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--workdir", default=None, help="where recordings are cached")
    ap.add_argument("--real", action="store_true", help="also the real walk_0827 section")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="navscope-live-") as tmp:
        work = Path(args.workdir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        print("# live (causal) vs batch pedestrian hybrid")
        section_sims(work, args.scenarios, args.seeds)
        if args.real:
            section_real(work)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
