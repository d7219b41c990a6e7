"""``navscope simulate SCENARIO -o OUT.mcap [--seed N] [--duration S] [--set k=v]...``."""

from __future__ import annotations

import time
from pathlib import Path

from navscope import config
from navscope.errors import UserError
from navscope.scenarios import NAMES, PLANS, Scenario


def register(sub) -> None:
    p = sub.add_parser("simulate", help="write a simulated recording with ground truth")
    p.add_argument("scenario", metavar="SCENARIO", help=f"one of: {', '.join(NAMES)}")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, metavar="S", help="seconds (default per scenario)")
    p.add_argument("--set", action="append", default=[], metavar="section.key=value")
    p.add_argument("--config", metavar="FILE.toml", help="scenario settings")
    p.add_argument("--force", action="store_true", help="overwrite OUT.mcap")
    p.set_defaults(func=run)


def run(args) -> int:
    if args.scenario not in PLANS:
        raise UserError(f"unknown scenario {args.scenario!r} (choose from {', '.join(NAMES)})")
    out = Path(args.output)
    if out.exists() and not args.force:
        raise UserError(f"{out} exists (use --force to overwrite)")
    if not out.parent.exists():
        raise UserError(f"output directory does not exist: {out.parent}")
    t0 = time.monotonic()
    overrides = config.load_overrides(args.config, args.set)
    scenario = Scenario(args.scenario, args.seed, args.duration, overrides)
    counts = scenario.write(out, overwrite=True)
    print(f"simulated {args.scenario} (seed {args.seed}, {scenario.s['duration_s']:.0f} s) "
          f"-> {out} ({out.stat().st_size / 1e6:.1f} MB) in {time.monotonic() - t0:.1f} s")
    for topic, n in sorted(counts.items()):
        print(f"  {topic:<22} {n}")
    return 0
