"""Sensor-aided acquisition report (issue 9): seeded pocket-walk and urban-drive through the
``aiding`` stage, user-Doppler bins per Tp (thesis Tables 5.1/5.2).

Run: ``python benchmarks/report_aiding.py [--seed N] [--duration S] [--out DIR]``.
Prints: pocket-walk p95 user-Doppler error (mean-motion and instantaneous references),
availability, bins; the same with gyro-only device heading (``pns.heading_source=gyro``);
two-satellite p95 / availability; urban-drive two-satellite p95 / availability with the
geometry criterion on and off; bins per Tp with and without sensors.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from estimators.aiding import user_doppler as ud
from navscope.cli import main as cli
from navscope.pipeline import Pipeline
from navscope.source import load, open_recording
from navscope.stages.aiding import AidingStage
from navscope.stages.attitude import AttitudeStage
from navscope.stages.pns import PnsStage

KEYS = ["user_doppler_err_p95_hz", "user_doppler_err_inst_p95_hz", "user_doppler_err_max_hz",
        "availability", "bins_unaided", "bins_motion", "bins_aided", "two_sat_err_p95_hz",
        "two_sat_availability", "two_sat_speed_err_p95_mps", "two_sat_lo_err_p95_hz"]


class _Null:
    """Accepts any attribute and call (stands in for ``sink.rec``)."""

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return self

    def __call__(self, *args, **kwargs):
        return self


class MetricSink:
    """Keeps the static metrics, drops every other call (the full .rrd reader is too heavy for
    a 780 s recording on a small machine; ``navscope replay --save`` logs the same values)."""

    def __init__(self):
        self.metrics: dict[str, float] = {}
        self.rec = _Null()
        self.entities: set[str] = set()

    def metric(self, path, value):
        self.metrics[path] = float(value)

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return lambda *args, **kwargs: None


def run(rec: Path, out: Path, extra=()) -> dict:
    overrides: dict = {}
    for e in extra:
        key, value = e.split("=", 1)
        sec, field = key.split(".")
        overrides.setdefault(sec, {})[field] = {"true": True, "false": False}.get(value, value)
    sink = MetricSink()
    Pipeline([AttitudeStage, PnsStage, AidingStage], overrides).run(
        [load(open_recording(rec))], sink)
    return {k: sink.metrics[f"/metrics/aiding/{k}"] for k in KEYS
            if f"/metrics/aiding/{k}" in sink.metrics}


def show(title, res):
    print(f"## {title}")
    for k, v in res.items():
        print(f"  {k:32s} {v:10.3f}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=None, help="s (default: scenario's)")
    ap.add_argument("--out", default="/tmp/report_aiding")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    dur = [] if a.duration is None else ["--duration", str(a.duration)]
    tag = f"s{a.seed}" + ("" if a.duration is None else f"_{a.duration:g}s")
    walk = out / f"pocket-walk_{tag}.mcap"
    if not walk.exists():  # same seed and duration ⇒ byte-identical file: reuse it
        cli(["simulate", "pocket-walk", "-o", str(walk), "--seed", str(a.seed), *dur])
    r = run(walk, out / "walk.rrd")
    show("pocket-walk, attitude filter", r)
    show("pocket-walk, gyro-only device heading",
         run(walk, out / "walk_gyro.rrd", ["pns.heading_source=gyro"]))
    show("pocket-walk, two strongest satellites",
         run(walk, out / "walk_strong.rrd", ["aiding.two_sat_pair=strongest"]))
    drive = out / f"urban-drive_{tag}.mcap"
    if not drive.exists():
        cli(["simulate", "urban-drive", "-o", str(drive), "--seed", str(a.seed), *dur])
    show("urban-drive, geometry criterion on", run(drive, out / "drive.rrd"))
    show("urban-drive, geometry criterion off",
         run(drive, out / "drive_off.rrd", ["aiding.geometry_criterion=false"]))
    print("## user-Doppler bins per Tp (Tables 5.1/5.2)")
    p95 = r.get("user_doppler_err_p95_hz", float("nan"))
    print(f"  {'Tp ms':>6} {'±250 Hz':>8} {'±14 Hz':>7} {'±p95 ' + format(p95, '.1f'):>9}")
    for tp in (1, 2, 5, 10, 20, 50, 100):
        print(f"  {tp:6d} {int(ud.doppler_bins_count(250.0, tp / 1e3)):8d} "
              f"{int(ud.doppler_bins_count(14.0, tp / 1e3)):7d} "
              f"{int(ud.doppler_bins_count(p95, tp / 1e3)):9d}")


if __name__ == "__main__":
    main()
