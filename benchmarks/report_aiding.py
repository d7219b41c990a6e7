"""Sensor-aided acquisition report (issue 9): seeded pocket-walk and urban-drive through the
``aiding`` stage, user-Doppler bins per Tp (thesis Tables 5.1/5.2).

Run: ``python benchmarks/report_aiding.py [--seed N] [--duration S] [--out DIR] [--real]``.
Prints: pocket-walk p95 user-Doppler error (mean-motion and instantaneous references),
availability, bins; the same with gyro-only device heading (``pns.heading_source=gyro``);
two-satellite p95 / availability; urban-drive two-satellite p95 / availability with the
geometry criterion on (with and without the LO/IMU hold of rejected epochs) and off; bins per
Tp with and without sensors. ``--real``: the real walk
``../shared/data/rtklibexplorer-gnss-imu/walk_0827`` (imported with ``navscope import``; skipped
when absent): each GPS satellite's Doppler predicted from ephemeris at the fix position, the
IMU-derived user motion (PNS speed along the walking direction) and the receiver clock drift of
the first fix, against the measured RXM-RAWX Doppler — the 95 % error, overall and per
satellite, and with the clock drift re-estimated per epoch (the user-Doppler part alone).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from benchlib import REAL_WALK, MetricSink, real_walk_mcap

from estimators.aiding import user_doppler as ud
from navscope.cli import main as cli
from navscope.pipeline import Pipeline
from navscope.source import load, open_recording
from navscope.stages.aiding import AidingStage, _gps_l1
from navscope.stages.attitude import AttitudeStage
from navscope.stages.pns import PnsStage
from navscope.stages.spp import SppStage

STAGES = [SppStage, AttitudeStage, PnsStage, AidingStage]  # run order of navscope.stages.ALL

KEYS = ["user_doppler_err_p95_hz", "user_doppler_err_inst_p95_hz", "user_doppler_err_max_hz",
        "availability", "bins_unaided", "bins_motion", "bins_aided", "two_sat_err_p95_hz",
        "two_sat_err_p99_hz", "two_sat_err_max_hz",
        "two_sat_availability", "two_sat_pair_availability", "two_sat_held_fraction",
        "two_sat_held_err_p95_hz", "two_sat_held_speed_err_p95_mps",
        "two_sat_speed_err_p95_mps", "two_sat_lo_err_p95_hz"]


def _number(text: str):
    """``text`` as an int or float when it is one (the settings are typed), else unchanged."""
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def run(rec: Path, out: Path, extra=()) -> dict:
    overrides: dict = {}
    for e in extra:
        key, value = e.split("=", 1)
        sec, field = key.split(".")
        overrides.setdefault(sec, {})[field] = {"true": True, "false": False}.get(
            value, _number(value))
    sink = MetricSink()
    Pipeline(STAGES, overrides).run([load(open_recording(rec))], sink)
    return {k: sink.metrics[f"/metrics/aiding/{k}"] for k in KEYS
            if f"/metrics/aiding/{k}" in sink.metrics}


class _Keep:
    """Pipeline stage that keeps the block (its products) after the others ran."""

    name = "keep"

    class Settings:
        pass

    block = None

    def wants(self, block):
        return True

    def process(self, block, sink):
        _Keep.block = block

    def finish(self, sink):
        pass


def real_walk(out: Path) -> None:
    """Sensor-predicted vs measured Doppler on the real walk (module docstring)."""
    import numpy as np

    rec = real_walk_mcap(out)
    if rec is None:
        print(f"## real walk: {REAL_WALK} absent, skipped")
        return
    pipe = Pipeline(STAGES, {})
    pipe.stages.append(_Keep())
    pipe.run([load(open_recording(rec))], MetricSink())
    b = _Keep.block
    spp = b.products.get("spp")
    res = b.products.get("aiding")
    if spp is None or res is None or not spp.valid.any():
        print("## real walk: no fix or no aiding epoch")
        return
    i0 = int(np.flatnonzero(spp.valid & np.isfinite(spp.clock_drift_mps))[0])
    lo = -float(spp.clock_drift_mps[i0]) * ud.HZ_PER_MPS
    raw = {int(r.stamp_ns): r for r in b.messages["/gnss/raw"]}
    ok_fix = np.flatnonzero(spp.valid & np.isfinite(spp.clock_drift_mps))
    t_fix = np.asarray(spp.stamp_ns, np.int64)[ok_fix]
    lo_fix = -np.asarray(spp.clock_drift_mps, float)[ok_fix] * ud.HZ_PER_MPS
    err, err_ep, err_prev, per = [], [], [], {}
    for e in res["epochs"]:
        if e is None or not np.isfinite(e["pred"]).all():
            continue
        r = raw[e["t_ns"]]
        gps = _gps_l1(r)
        dop = dict(zip(np.asarray(r.prn)[gps].tolist(), np.asarray(r.doppler_hz, float)[gps],
                       strict=True))
        meas = np.array([dop[int(p)] for p in e["prn"]])
        d = meas - (e["f_sat"] + e["pred"] + lo)
        ok = np.isfinite(d)
        err.extend(d[ok])
        j = int(np.searchsorted(t_fix, e["t_ns"])) - 1  # the latest fix strictly before
        if j >= 0:
            err_prev.extend(d[ok] + lo - lo_fix[j])
        if ok.sum() >= 2:
            err_ep.extend(d[ok] - np.median(d[ok]))
        for p, v in zip(e["prn"][ok], d[ok], strict=True):
            per.setdefault(int(p), []).append(v)
    err = np.abs(np.array(err))
    print(f"## real walk {REAL_WALK.name}: {len(err)} satellite-epochs, LO from the first fix "
          f"{lo:+.1f} Hz")
    print(f"  Doppler error p95 {np.percentile(err, 95):8.2f} Hz  (median {np.median(err):.2f})")
    print(f"  receiver clock Doppler over the walk {lo_fix.min():+.1f} .. {lo_fix.max():+.1f} Hz")
    if err_prev:
        print(f"  with the drift of the previous fix (warm start) p95 "
              f"{np.percentile(np.abs(err_prev), 95):8.2f} Hz")
    if err_ep:
        print(f"  with the clock drift per epoch (user part) p95 "
              f"{np.percentile(np.abs(err_ep), 95):8.2f} Hz")
    for p, v in sorted(per.items()):
        print(f"  PRN {p:02d}: {len(v):4d} epochs, p95 {np.percentile(np.abs(v), 95):8.2f} Hz")


def show(title, res):
    print(f"## {title}")
    for k, v in res.items():
        print(f"  {k:32s} {v:10.3f}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=None, help="s (default: scenario's)")
    ap.add_argument("--out", default="/tmp/report_aiding")
    ap.add_argument("--real", action="store_true", help="only the real walk (walk_0827)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    if a.real:
        real_walk(out)
        return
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
    show("urban-drive, criterion on, no LO/IMU hold (the pair alone)",
         run(drive, out / "drive_nohold.rrd", ["aiding.lo_hold=false",
                                               "aiding.imu_hold_max_s=0"]))
    show("urban-drive, geometry criterion off",
         run(drive, out / "drive_off.rrd", ["aiding.geometry_criterion=false"]))
    show("urban-drive, two strongest satellites, criterion on",
         run(drive, out / "drive_strong.rrd", ["aiding.two_sat_pair=strongest"]))
    show("urban-drive, two strongest satellites, criterion off (Figs. 5.20/5.21)",
         run(drive, out / "drive_strong_off.rrd", ["aiding.two_sat_pair=strongest",
                                                   "aiding.geometry_criterion=false"]))
    print("## user-Doppler bins per Tp (Tables 5.1/5.2)")
    p95 = r.get("user_doppler_err_p95_hz", float("nan"))
    print(f"  {'Tp ms':>6} {'±250 Hz':>8} {'±14 Hz':>7} {'±p95 ' + format(p95, '.1f'):>9}")
    for tp in (1, 2, 5, 10, 20, 50, 100):
        print(f"  {tp:6d} {int(ud.doppler_bins_count(250.0, tp / 1e3)):8d} "
              f"{int(ud.doppler_bins_count(14.0, tp / 1e3)):7d} "
              f"{int(ud.doppler_bins_count(p95, tp / 1e3)):9d}")


if __name__ == "__main__":
    main()
