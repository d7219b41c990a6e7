"""Issue-10 acceptance figures of the pedestrian GPS/PNS hybrid on seeded indoor-walk runs (and
walk_0827 when present).

    python benchmarks/report_hybrid.py [--seeds 1 2 3] [--duration S] [--workdir DIR]
                                       [--only streams ablation] [--real]

Sections: ``streams`` (per stream, AGPS-like ``/gps`` and HSGPS-like ``/gps2``, per seed: the
hybrid, GPS-only and PNS-only 2-D p95/max, the hybrid's distance to the reference path, outlier
recall, good-fix rejection, NEES-in-95 %-bounds fraction), ``ablation`` (each GPS rule switched
off in turn through its ``hybrid.rule_*`` setting, plus the reported-accuracy rule in place of
HDOP and the thesis's white fix-error model; means over the seeds), ``real`` with ``--real``
(walk_0827 NAV-PVT fixes with one 60 s outage in the middle, 2-D error against the RTK reference
inside and outside the outage; skipped when ../shared is absent).

Every figure comes from the replay pipeline (the same stages as ``navscope replay``) on
``navscope simulate`` / ``navscope import`` recordings with a sink that only keeps the metrics;
the upstream stages run once per recording, the hybrid stage once per setting. Scoring reads
truth, the estimators never do. Nothing is tuned to the output.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchlib import REAL_WALK, MetricSink, real_walk_outage  # noqa: E402

from navscope import config, stages  # noqa: E402
from navscope.cli import main as cli  # noqa: E402
from navscope.pipeline import Events, Pipeline  # noqa: E402
from navscope.source import Drop, load, open_recording  # noqa: E402
from navscope.stages.basic import to_enu  # noqa: E402
from navscope.stages.hybrid import HybridStage, HybridStageSettings  # noqa: E402

# the barometer stays on: the PNS's stair speed model reads its floor changes
FAST = ["spp.enabled=false", "receiver.enabled=false", "attitude.peers=false",
        "attitude.single_gyro=false", "aiding.enabled=false"]
STREAMS = {"gps": "AGPS-like /gps", "gps2": "HSGPS-like /gps2"}
TARGETS = {"gps": (5.0, 10.0), "gps2": (8.0, 15.0)}  # p95, max (m)
ABLATION = [("all rules (default)", {}),
            ("no HDOP rule", {"rule_hdop": False}),
            ("no C/N0 rule", {"rule_cn0": False}),
            ("no motion rule", {"rule_motion": False}),
            ("no NIS gate", {"rule_nis": False}),
            ("no coefficient check", {"rule_coefficients": False}),
            ("no rules at all", {"rule_hdop": False, "rule_cn0": False, "rule_motion": False,
                                 "rule_nis": False, "rule_coefficients": False}),
            ("accuracy < 10 m instead of HDOP", {"rule_hdop": False, "rule_accuracy": True}),
            ("white fix errors (thesis model)", {"gps_error_model": "white"}),
            ("white, R × 2 (the previous tuning)", {"gps_error_model": "white", "r_scale": 2.0})]





def simulate(workdir: Path, seed: int, duration=None) -> Path:
    path = workdir / f"indoor-walk_{seed}_{duration or 'full'}.mcap"
    if not path.exists():
        args = ["simulate", "indoor-walk", "-o", str(path), "--seed", str(seed)]
        if duration:
            args += ["--duration", str(duration)]
        cli(args)
    return path


def upstream(mcap: Path, drops=(), sets=()):
    """The recording through every stage but the hybrid (run once per recording)."""
    block = load(open_recording(mcap), [Drop.parse(d) for d in drops])
    pipe = Pipeline(stages.ALL, config.load_overrides(None, [*FAST, *sets,
                                                             "hybrid.enabled=false"]))
    pipe.run([block], MetricSink())
    return block


def hybrid(block, **settings) -> dict[str, float]:
    """The hybrid stage alone on an upstream block with ``hybrid.<key>=value`` settings."""
    block.products["events"] = Events()
    st = dataclasses.replace(HybridStageSettings(), **settings)
    sink = MetricSink()
    stage = HybridStage(st)
    if stage.wants(block):
        stage.process(block, sink)
    return {k.removeprefix("/metrics/hybrid/"): v for k, v in sink.metrics.items()
            if k.startswith("/metrics/hybrid/")}


def _f(x, fmt=".1f"):
    return "—" if x is None or not np.isfinite(x) else format(x, fmt)


def cmd(mcap, sets):
    s = " ".join(f"--set hybrid.{k}={str(v).lower() if isinstance(v, bool) else v}"
                 for k, v in sets.items())
    return f"navscope replay {mcap.name} {' '.join('--set ' + x for x in FAST)} {s}".strip()


def section_streams(blocks, mcaps):
    for gps, label in STREAMS.items():
        p95_t, max_t = TARGETS[gps]
        print(f"\n## {label} — targets: hybrid p95 ≤ {p95_t:g} m, max ≤ {max_t:g} m, recall ≥ 0.9, "
              "good-fix rejection ≤ 0.1, NEES in bounds ≥ 0.9")
        print("| seed | hybrid p95 / max (m) | to path p95 / max (m) | GPS-only p95 / max (m) | "
              "PNS-only p95 / max (m) | outliers | recall | good-fix rej. | NEES in bounds | "
              "accepted |\n|---|---|---|---|---|---|---|---|---|---|")
        rows = []
        for seed, block in blocks.items():
            m = hybrid(block, gps=gps)
            rows.append(m)
            print(f"| {seed} | {_f(m.get('p95_2d_m'))} / {_f(m.get('max_2d_m'))} | "
                  f"{_f(m.get('path_p95_m'))} / {_f(m.get('path_max_m'))} | "
                  f"{_f(m.get('gps_p95_2d_m'))} / {_f(m.get('gps_max_2d_m'))} | "
                  f"{_f(m.get('pns_p95_2d_m'))} / {_f(m.get('pns_max_2d_m'))} | "
                  f"{_f(m.get('outliers'), '.0f')} | {_f(m.get('outlier_rejection_recall'), '.3f')}"
                  f" | {_f(m.get('good_fix_rejection_rate'), '.3f')} | "
                  f"{_f(m.get('nees_in_bounds_fraction'), '.3f')} | "
                  f"{_f(m.get('fixes_accepted_fraction'), '.3f')} |")

        def agg(k, fn, rows=rows):
            v = [r.get(k, np.nan) for r in rows]
            return fn(v) if v else np.nan

        print(f"| mean | {_f(agg('p95_2d_m', np.mean))} / {_f(agg('max_2d_m', np.mean))} | "
              f"{_f(agg('path_p95_m', np.mean))} / {_f(agg('path_max_m', np.mean))} | "
              f"{_f(agg('gps_p95_2d_m', np.mean))} / {_f(agg('gps_max_2d_m', np.mean))} | "
              f"{_f(agg('pns_p95_2d_m', np.mean))} / {_f(agg('pns_max_2d_m', np.mean))} | | "
              f"{_f(agg('outlier_rejection_recall', np.mean), '.3f')} | "
              f"{_f(agg('good_fix_rejection_rate', np.mean), '.3f')} | "
              f"{_f(agg('nees_in_bounds_fraction', np.mean), '.3f')} | |")
        worst_p95, worst_max = agg("p95_2d_m", np.max), agg("max_2d_m", np.max)
        ok = worst_p95 <= p95_t and worst_max <= max_t
        print(f"- worst seed: p95 {_f(worst_p95)} m, max {_f(worst_max)} m → "
              f"{'meets' if ok else 'MISSES'} the accuracy targets; reproduce seed {seed}: "
              f"`navscope simulate indoor-walk --seed {seed} -o {mcaps[seed].name}` then "
              f"`{cmd(mcaps[seed], {'gps': gps})}`")


def section_ablation(blocks, mcaps):
    for gps, label in STREAMS.items():
        print(f"\n## rule ablation, {label} (means over seeds {', '.join(map(str, blocks))}; "
              "max = worst seed)")
        print("| configuration | settings | p95 (m) | max (m) | recall | good-fix rej. | "
              "NEES in bounds | accepted |\n|---|---|---|---|---|---|---|---|")
        for name, sets in ABLATION:
            ms = [hybrid(b, gps=gps, **sets) for b in blocks.values()]

            def mean(k, ms=ms):
                return float(np.nanmean([m.get(k, np.nan) for m in ms]))

            worst = float(np.nanmax([m.get("max_2d_m", np.nan) for m in ms]))
            s = ", ".join(f"`{k}={str(v).lower() if isinstance(v, bool) else v}`"
                          for k, v in sets.items()) or "—"
            print(f"| {name} | {s} | {_f(mean('p95_2d_m'))} | {_f(worst)} | "
                  f"{_f(mean('outlier_rejection_recall'), '.3f')} | "
                  f"{_f(mean('good_fix_rejection_rate'), '.3f')} | "
                  f"{_f(mean('nees_in_bounds_fraction'), '.3f')} | "
                  f"{_f(mean('fixes_accepted_fraction'), '.3f')} |")


def _errors_2d(block, t_ns, north, east):
    truth = block.columns["/truth/state"]
    ok = np.isfinite(truth["lat_deg"])
    enu = to_enu(block, truth["lat_deg"][ok], truth["lon_deg"][ok], truth["height_m"][ok])
    tt = np.asarray(truth["stamp_ns"], np.int64)[ok]
    inside = (t_ns >= tt[0]) & (t_ns <= tt[-1])
    err = np.hypot(north - np.interp(t_ns, tt, enu[:, 1]), east - np.interp(t_ns, tt, enu[:, 0]))
    return np.where(inside, err, np.nan)


def section_real(workdir: Path):
    real = real_walk_outage(workdir)
    if real is None:
        print(f"\n## real walk_0827: skipped ({REAL_WALK} not present)")
        return
    mcap, drops, t0, t1, first = real
    rec = load(open_recording(mcap))
    tf = np.asarray(rec.columns["/gps/fix"]["stamp_ns"], np.int64) / 1e9
    print(f"\n## real walk_0827 ({tf[-1] - tf[0]:.0f} s of NAV-PVT fixes at "
          f"{1 / np.median(np.diff(tf)):.0f} Hz, RTK reference /truth/state), outage "
          f"{t0}–{t1} s")
    # the PNS stage's automatic mode detects device moves on this walk and switches to its
    # unconstrained walking direction; the constrained mode (a PNS setting) is shown too
    for sets in ((), ("pns.mode=constrained",)):
        real_run(mcap, drops, sets, t0, t1, first)


def real_run(mcap, drops, sets, t0, t1, first):
    block = upstream(mcap, drops, sets)
    m = hybrid(block)
    print(f"\n### PNS {block.products.get('pns', {}).get('mode')} walking direction  "
          f"[`navscope replay {mcap.name} " + " ".join(f"--drop '{d}'" for d in drops) + " "
          + " ".join("--set " + x for x in [*FAST, *sets]) + "`]")
    hyb = block.products.get("hybrid")
    if hyb is None:
        print("- the hybrid did not run (no PNS track)")
        return
    t_ns = hyb["t_ns"]
    ts = (t_ns - block.start_ns) / 1e9
    e_h = _errors_2d(block, t_ns, hyb["north_m"], hyb["east_m"])
    pns = block.products["pns"]["pos_ned_m"]
    e_p = _errors_2d(block, t_ns, pns[:, 0], pns[:, 1])
    out = (ts >= t0) & (ts < t1)
    for name, sel in (("inside the outage", out), ("outside (after the first fix)",
                                                   ~out & (ts >= first))):
        for src, e in (("hybrid", e_h), ("PNS-only", e_p)):
            v = e[sel & np.isfinite(e)]
            if v.size:
                print(f"- {src} {name}: p95 {np.percentile(v, 95):.2f} m, max {v.max():.2f} m, "
                      f"RMS {np.sqrt(np.mean(v**2)):.2f} m")
    after = (ts >= t1) & np.isfinite(e_h)
    during = out & np.isfinite(e_h)
    if after.any() and during.any():
        k = np.flatnonzero(after)
        above = ts[k][e_h[k] >= 1.0]
        settle = (above[-1] - t1) if above.size else 0.0
        print(f"- hybrid error at the end of the outage {e_h[np.flatnonzero(during)[-1]]:.2f} m; "
              f"below 1 m for good {settle:.1f} s after it; GPS-only p95 vs RTK "
              f"{_f(m.get('gps_p95_2d_m'), '.3f')} m; fixes accepted "
              f"{_f(m.get('fixes_accepted_fraction'), '.3f')}; NEES in bounds "
              f"{_f(m.get('nees_in_bounds_fraction'), '.3f')}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--duration", type=float, default=None, help="scenario length (s)")
    ap.add_argument("--workdir", default=None, help="where recordings are cached")
    ap.add_argument("--only", nargs="*", choices=["streams", "ablation"])
    ap.add_argument("--real", action="store_true", help="also the real walk_0827 section")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="navscope-hybrid-") as tmp:
        work = Path(args.workdir or tmp)
        work.mkdir(parents=True, exist_ok=True)
        sections = args.only if args.only is not None else ["streams", "ablation"]
        if sections:
            mcaps = {s: simulate(work, s, args.duration) for s in args.seeds}
            blocks = {s: upstream(p) for s, p in mcaps.items()}
            print(f"# pedestrian hybrid, indoor-walk {args.duration or 600:g} s, seeds "
                  f"{', '.join(map(str, args.seeds))}")
            if "streams" in sections:
                section_streams(blocks, mcaps)
            if "ablation" in sections:
                section_ablation(blocks, mcaps)
        if args.real:
            section_real(work)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
