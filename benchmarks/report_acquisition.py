"""Issue 8 acceptance on simulated IF: measured vs theoretical Pd, false-alarm rate, code/Doppler
accuracy, the cross-correlation case, with timings.

For each C/N0, the configuration (Tp, M) the theory recommends (Pd ≥ 0.9 at Pfa 1e-3 of one PRN's
grid) is run over seeded trials (``estimators.gnss.if_signal.synthesize_if``, random whole-sample
code phase, random Doppler bin centre and carrier phase); a trial succeeds when the PRN is
detected with the code phase within ±0.5 chip and the Doppler within half a bin. Run:
``python benchmarks/report_acquisition.py [--trials N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from estimators.acquisition import detection
from estimators.acquisition.montecarlo import detection_trials
from estimators.acquisition.search import (
    AcquisitionConfig,
    ParallelCodeSearch,
    SearchWindow,
    acquire,
)
from estimators.gnss.if_signal import SatelliteSignal, synthesize_if

# (C/N0 dB-Hz, Tp ms, M, Doppler half-width Hz, sample rate Hz)
CASES = [
    (45.0, 1, 1, 2000.0, 2.046e6),
    (30.0, 1, 100, 1000.0, 1.023e6),
    (30.0, 10, 10, 100.0, 1.023e6),
    (22.0, 20, 13, 50.0, 1.023e6),
    (22.0, 20, 20, 50.0, 1.023e6),
]


def run_case(cn0, tp, m, halfwidth, fs, trials, seed):
    r = detection_trials(cn0, tp, m, halfwidth, fs, trials, np.random.default_rng(seed))
    theory = float(detection.detection_probability(cn0, tp * 1e-3, m, 1e-3, r.n_cells))
    return {"theory": theory, "cell": r.cell_pd, "acq": r.success_rate, "cells": r.n_cells,
            "chip_p95": float(np.percentile(r.chip_errors, 95)) if r.chip_errors.size
            else float("nan"),
            "dop_max": float(np.max(r.doppler_errors_hz)) if r.doppler_errors_hz.size
            else float("nan"),
            "step": 1 / (2 * tp * 1e-3), "search_ms": r.search_s * 1e3}


def false_alarms(trials, design=0.1, seed=99):
    fs = 2.046e6
    rng = np.random.default_rng(seed)
    eng = ParallelCodeSearch(fs, 1, prns=[12])
    out = {}
    for model in ("chi2", "fitted"):
        cfg = AcquisitionConfig(pfa=design, refine=False, window=SearchWindow(0, 1000, 500),
                                noise_model=model, xcorr_protection=False)
        hits = sum(acquire(synthesize_if([], fs, 2046, rng), fs, [12], config=cfg,
                           engine=eng)[0].detected for _ in range(trials))
        out[model] = hits / trials
    eng.close()
    return out


def cross_correlation(seed=4):
    fs = 2.046e6
    strong = SatelliteSignal(prn=1, cn0_dbhz=58.0, code_phase_samples=700, doppler_hz=1000.0,
                             data=False)
    x = synthesize_if([strong], fs, 10 * 2046, np.random.default_rng(seed))
    win = SearchWindow(1000.0, 1000.0, 500.0)
    res = {}
    for name, cfg in (("unprotected (chi2)", AcquisitionConfig(
            noncoherent=10, window=win, noise_model="chi2", xcorr_protection=False)),
            ("protected (chi2)", AcquisitionConfig(noncoherent=10, window=win,
                                                   noise_model="chi2")),
            ("default", AcquisitionConfig(noncoherent=10, window=win))):
        r = {a.prn: a for a in acquire(x, fs, [1, 2], config=cfg)}
        res[name] = (r[1].detected, r[2].detected, r[2].cross_correlation_of)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=400)
    args = ap.parse_args(argv)
    t_all = time.perf_counter()
    print(f"Pd at Pfa 1e-3 per PRN grid, {args.trials} seeded trials per row")
    print(" C/N0  Tp  M    cells  Pd theory  Pd cell  Pd acq  |diff|  code err p95 (chip)"
          "  max |dDoppler| / half bin  search ms")
    for i, (cn0, tp, m, hw, fs) in enumerate(CASES):
        r = run_case(cn0, tp, m, hw, fs, args.trials, 1000 + i)
        diff = max(abs(r["cell"] - r["theory"]), abs(r["acq"] - r["theory"]))
        print(f" {cn0:4.0f} {tp:3d} {m:3d} {r['cells']:8d}  {r['theory']:9.3f}  {r['cell']:7.3f}"
              f"  {r['acq']:6.3f}  {diff:6.3f}  {r['chip_p95']:19.2f}  "
              f"{r['dop_max']:10.1f} / {r['step'] / 2:5.1f}  {r['search_ms']:9.2f}"
              f"  {'ok' if diff <= 0.05 else 'OUT OF ±0.05'}")
    fa = false_alarms(args.trials * 2)
    print(f"false-alarm rate, design 0.1 per grid, {args.trials * 2} noise-only grids: "
          + ", ".join(f"{k} {v:.3f}" for k, v in fa.items()) + " (within x2: 0.05..0.2)")
    for name, (s, w, xc) in cross_correlation().items():
        print(f"cross-correlation (58 dB-Hz PRN 1, absent PRN 2) {name}: PRN 1 detected {s}, "
              f"PRN 2 detected {w}" + (f" (attributed to PRN {xc})" if xc else ""))
    print(f"total {time.perf_counter() - t_all:.1f} s")


if __name__ == "__main__":
    main()
