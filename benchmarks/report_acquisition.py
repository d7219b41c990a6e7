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
    rng = np.random.default_rng(seed)
    step = 1 / (2 * tp * 1e-3)
    per_ms = int(round(fs * 1e-3))
    cfg = AcquisitionConfig(coherent_ms=tp, noncoherent=m, pfa=1e-3, refine=False,
                            window=SearchWindow(0.0, halfwidth, step), xcorr_protection=False)
    eng = ParallelCodeSearch(fs, tp, prns=[5])
    cell = ok = 0
    chip_errs, dop_errs = [], []
    t_search = 0.0
    n_cells = 0
    for _ in range(trials):
        k = int(rng.integers(0, per_ms))
        fd = float(step * rng.integers(-int(halfwidth // step), int(halfwidth // step) + 1))
        sat = SatelliteSignal(prn=5, cn0_dbhz=cn0, code_phase_samples=k, doppler_hz=fd,
                              carrier_phase_rad=rng.uniform(0, 6.3), data=False,
                              code_doppler=False)
        x = synthesize_if([sat], fs, tp * m * per_ms, rng)
        t0 = time.perf_counter()
        r = acquire(x, fs, [5], config=cfg, engine=eng)[0]
        t_search += time.perf_counter() - t0
        n_cells = r.n_cells
        d = int(np.argmin(np.abs(r.doppler_bins_hz - fd)))
        cell += r.grid[d, k] > r.threshold
        lag = ((r.code_phase_samples - k + per_ms // 2) % per_ms) - per_ms // 2
        chip = abs(lag) * 1.023e6 / fs
        good = r.detected and chip <= 0.5 and abs(r.doppler_hz - fd) <= step / 2
        ok += good
        if r.detected:
            chip_errs.append(chip)
            dop_errs.append(abs(r.doppler_hz - fd))
    eng.close()
    theory = float(detection.detection_probability(cn0, tp * 1e-3, m, 1e-3, n_cells))
    return {"theory": theory, "cell": cell / trials, "acq": ok / trials, "cells": n_cells,
            "chip_p95": float(np.percentile(chip_errs, 95)) if chip_errs else float("nan"),
            "dop_max": float(np.max(dop_errs)) if dop_errs else float("nan"),
            "step": step, "search_ms": t_search / trials * 1e3}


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
