"""End-to-end replay through the command line only: ``navscope simulate`` writes the recording,
``navscope replay IN.mcap --headless --save OUT.rrd`` runs every estimator and writes the
``.rrd``; each command is its own process (DESIGN.md budget: one hour in <= 10 s, >= 360x real
time, peak memory <= 1 GB, memory flat in recording length).

* end to end: one hour of ``pocket-walk`` and of ``urban-drive`` -- wall time of the replay
  process (interpreter start and imports included), x real time, peak RSS;
* memory vs recording length: ``pocket-walk`` of 1, 2 and 4 h, peak RSS of each replay and
  the 4 h / 1 h ratio (flat = 1); the 1 h point is the first end-to-end replay (same file).

Peak RSS is the child's ``ru_maxrss`` read by a one-child wrapper process
(``resource.getrusage(RUSAGE_CHILDREN)``), so every figure is of that replay alone. The replays
run warm, as a user's second run does: bytecode caching on (``PYTHONDONTWRITEBYTECODE`` is
dropped; the ``.pyc`` files go to a temporary ``PYTHONPYCACHEPREFIX``) and one unmeasured replay
first, which also loads the compiled-kernel cache. Recordings
go to a temporary directory (4 h of pocket-walk is ~430 MB) and are deleted after use.

    python benchmarks/bench_replay.py [--e2e-hours 1] [--memory-hours 1 2 4] [--repeats 1]
                                      [--tmp DIR] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchlib import add_json_arg, figure, write_json


def warm_env(tmp: Path) -> dict:
    """The environment of a user's warm run: bytecode cached (in ``tmp``, not the checkout)."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(tmp / "pycache")
    return env


def measured(cmd: list[str], env: dict | None = None) -> dict:
    """Run ``cmd`` in a one-child wrapper: wall s, peak RSS MB, exit code and output tail."""
    wrapper = ("import json, resource, subprocess, sys, time\n"
               "t0 = time.perf_counter()\n"
               "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
               "wall = time.perf_counter() - t0\n"
               "rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss\n"
               "print(json.dumps({'wall_s': wall, 'peak_rss_MB': rss * 1024 / 1e6, "
               "'rc': p.returncode, 'out': (p.stdout + p.stderr)[-1500:]}))\n")
    proc = subprocess.run([sys.executable, "-c", wrapper, *cmd], capture_output=True, text=True,
                          check=True, env=env)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def navscope(*args: str) -> list[str]:
    return [sys.executable, "-m", "navscope.cli", *args]


def simulate(scenario: str, hours: float, out: Path, seed: int) -> float:
    t0 = time.perf_counter()
    r = measured(navscope("simulate", scenario, "-o", str(out), "--seed", str(seed),
                          "--duration", f"{hours * 3600:g}", "--force"))
    if r["rc"] != 0:
        raise SystemExit(f"bench_replay: simulate {scenario} failed: {r['out'].strip()}")
    return time.perf_counter() - t0


def replay(mcap: Path, rrd: Path, env: dict | None = None) -> dict:
    r = measured(navscope("replay", str(mcap), "--headless", "--save", str(rrd)), env)
    if r["rc"] != 0:
        raise SystemExit(f"bench_replay: replay of {mcap.name} failed: {r['out'].strip()}")
    r["rrd_MB"] = rrd.stat().st_size / 1e6 if rrd.exists() else 0.0
    r["mcap_MB"] = mcap.stat().st_size / 1e6
    rrd.unlink(missing_ok=True)
    return r


def _label(hours: float) -> str:
    return f"{hours:g}h".replace(".", "p")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--e2e-hours", type=float, default=1.0)
    ap.add_argument("--memory-hours", type=float, nargs="+", default=[1.0, 2.0, 4.0])
    ap.add_argument("--repeats", type=int, default=3, help="replays of each 1 h recording")
    ap.add_argument("--scenarios", nargs="+", default=["pocket-walk", "urban-drive"])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--tmp", default=None, help="directory for the recordings (default /tmp)")
    add_json_arg(ap)
    args = ap.parse_args(argv)
    if args.e2e_hours <= 0 or any(h <= 0 for h in args.memory_hours) or args.repeats < 1:
        print("bench_replay: durations must be positive and --repeats >= 1", file=sys.stderr)
        return 2
    figs, notes = [], []
    e2e = _label(args.e2e_hours)
    with tempfile.TemporaryDirectory(prefix="navscope_bench_replay_", dir=args.tmp) as tmp:
        tmpd = Path(tmp)
        rrd = tmpd / "out.rrd"
        env = warm_env(tmpd)
        reuse = {}  # (scenario, hours) -> first replay, reused by the memory series
        for scenario in args.scenarios:
            mcap = tmpd / f"{scenario}.mcap"
            sim_s = simulate(scenario, args.e2e_hours, mcap, args.seed)
            replay(mcap, rrd, env)  # warm-up, not measured
            runs = [replay(mcap, rrd, env) for _ in range(args.repeats)]
            reuse[(scenario, args.e2e_hours)] = runs[0]
            size = mcap.stat().st_size / 1e6
            mcap.unlink()
            walls = [r["wall_s"] for r in runs]
            rss = [r["peak_rss_MB"] for r in runs]
            real_s = args.e2e_hours * 3600.0
            key = f"replay_{scenario.replace('-', '_')}_{e2e}"
            figs += [figure(f"{key}_s", "s", walls),
                     figure(f"{key}_x_realtime", "x", [real_s / w for w in walls]),
                     figure(f"{key}_peak_rss_MB", "MB", rss)]
            med = sorted(walls)[len(walls) // 2]
            print(f"{scenario} {args.e2e_hours:g} h ({size:.0f} MB MCAP, simulated in "
                  f"{sim_s:.0f} s): replay + .rrd ({runs[-1]['rrd_MB']:.0f} MB) median "
                  f"{med:.1f} s, {min(walls):.1f}-{max(walls):.1f} s wall ({real_s / med:.0f}x "
                  f"real time), peak RSS {max(rss):.0f} MB (budget: 10 s, 360x, 1000 MB)",
                  flush=True)
        peaks = {}
        for hours in args.memory_hours:
            r = reuse.get(("pocket-walk", hours))
            if r is None:
                mcap = tmpd / f"pocket-walk-{_label(hours)}.mcap"
                simulate("pocket-walk", hours, mcap, args.seed)
                size = mcap.stat().st_size / 1e6
                r = replay(mcap, rrd, env)
                mcap.unlink()
            else:
                size = r["mcap_MB"]
            peaks[hours] = r["peak_rss_MB"]
            figs.append(figure(f"replay_memory_pocket_walk_{_label(hours)}_peak_rss_MB", "MB",
                               r["peak_rss_MB"]))
            print(f"memory: pocket-walk {hours:g} h ({size:.0f} MB MCAP): peak RSS "
                  f"{r['peak_rss_MB']:.0f} MB, replay {r['wall_s']:.1f} s", flush=True)
        lo, hi = min(peaks), max(peaks)
        if hi > lo:
            ratio = peaks[hi] / peaks[lo]
            name = ("replay_memory_growth_4h_vs_1h" if (lo, hi) == (1.0, 4.0)
                    else f"replay_memory_growth_{_label(hi)}_vs_{_label(lo)}")
            figs.append(figure(name, "x", ratio, budget=(1.2, "<=", "DESIGN.md: memory flat in "
                                                         "recording length (<= 1.2x)")))
            flat = "flat" if ratio <= 1.2 else "NOT flat: grows with the recording"
            print(f"memory {hi:g} h / {lo:g} h: {ratio:.2f}x ({flat})")
            notes.append(f"peak RSS by hours: {json.dumps(peaks)}")
    notes.append("wall = the replay process from start to exit (imports included); peak RSS = "
                 "its ru_maxrss")
    write_json(args.json, __file__, figs, notes)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
