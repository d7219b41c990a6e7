"""``navscope sweep SPEC.toml [--scheduler ADDRESS] [--workers N] [--out DIR]``: run a grid of
scenarios/recordings/functions × seeds × settings and gather every metric (docs/sweeps.md)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from navscope.errors import UserError
from navscope.progress import Progress


def register(sub) -> None:
    p = sub.add_parser("sweep", help="Monte-Carlo sweep over scenarios, seeds and settings")
    p.add_argument("spec", metavar="SPEC.toml")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="Dask scheduler (tcp://host:8786); default: a local process pool")
    p.add_argument("--workers", type=int, metavar="N",
                   help="process-pool workers (default: one per core)")
    p.add_argument("--out", metavar="DIR",
                   help="output directory or fsspec URL (default: the spec's 'out', else "
                        "sweeps/<name> next to the spec)")
    p.add_argument("--seeds", type=int, metavar="N", help="use the first N seeds of every case")
    p.add_argument("--duration", type=float, metavar="S",
                   help="override every scenario's duration (s)")
    p.set_defaults(func=run)


def run(args) -> int:
    from navscope.sweep import load_spec, sweep
    from navscope.sweep.backends import make_backend

    if args.workers is not None and args.workers < 1:
        raise UserError("--workers must be >= 1")
    if args.seeds is not None and args.seeds < 1:
        raise UserError("--seeds must be >= 1")
    if args.duration is not None and args.duration <= 0:
        raise UserError("--duration must be positive")
    t0 = time.monotonic()
    spec = load_spec(args.spec, args.seeds, args.duration)
    out = args.out or spec.out or str(Path(args.spec).resolve().parent / "sweeps" / spec.name)
    backend = make_backend(args.scheduler, args.workers)
    progress = Progress(f"sweep {spec.name}", len(spec.points))
    print(f"sweep {spec.name}: {len(spec.points)} points on {backend.describe()} -> {out}")
    done = [0]

    def on_row(row):
        done[0] += 1
        progress.update(done[0], f"{row['case']} seed {row['seed']}: {row['status']}")

    try:
        result = sweep(spec, out, backend, on_row)
    finally:
        backend.close()
    progress.done()
    rows, stats = result["rows"], result["stats"]
    failed = [r for r in rows if r["status"] != "ok"]
    targeted = [s for s in stats if s.target is not None]
    bad = [s for s in targeted if s.verdict != "PASS"]
    print(f"{len(rows)} points ({result['run'].computed} computed, {len(failed)} failed) in "
          f"{time.monotonic() - t0:.1f} s; targets: {len(targeted) - len(bad)}/{len(targeted)} "
          "met")
    for s in bad[:20]:
        print(f"  {s.verdict:<7} {s.configuration}: {s.metric} "
              f"{'p95' if s.target.upper else 'p5'} {s.p95:.4g} "
              f"(target {s.target.op} {s.target.value:g}, worst seed {s.worst_seed})")
    if len(bad) > 20:
        print(f"  ... {len(bad) - 20} more in the report")
    for r in failed[:10]:
        print(f"  point {r['point']} ({r['case']}, seed {r['seed']}) failed: {r['error']}",
              file=sys.stderr)
    for name, path in result["paths"].items():
        print(f"  {name:<16} {path}")
    return 0 if not failed and not bad else 1
