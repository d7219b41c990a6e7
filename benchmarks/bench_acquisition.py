"""Acquisition benchmarks: warm 32 PRN × 41 bin × 1 ms grid at 4 Msps, the Fig. 2.21 Monte Carlo,
PocketSDR detections, and gnss-sdr when installed. Run: python benchmarks/bench_acquisition.py"""

from __future__ import annotations

import shutil
import time
from pathlib import Path

import numpy as np

from estimators.acquisition import montecarlo
from estimators.acquisition.search import (
    AcquisitionConfig,
    ParallelCodeSearch,
    acquire,
    doppler_bins_hz,
)
from estimators.gnss.if_signal import SatelliteSignal, synthesize_if

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _timed(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return np.median(ts) * 1e3, min(ts) * 1e3, max(ts) * 1e3


def bench_grid(repeats: int = 30) -> None:
    fs = 4e6
    x = synthesize_if([SatelliteSignal(prn=1, cn0_dbhz=45, code_phase_samples=524,
                                       doppler_hz=1680)], fs, 4000, np.random.default_rng(0))
    eng = ParallelCodeSearch(fs, 1)
    bins = {p: doppler_bins_hz(0, 10_000, 500) for p in range(1, 33)}
    eng.search_grids(x, bins, 1)
    med, lo, hi = _timed(lambda: eng.search_grids(x, bins, 1), repeats)
    print(f"grids 32 PRN x 41 bins x 1 ms @ 4 Msps: median {med:.1f} ms, min {lo:.1f}, "
          f"max {hi:.1f} (target <= 25 ms)")
    cfg = AcquisitionConfig()
    med, lo, hi = _timed(lambda: acquire(x, fs, config=cfg, engine=eng), repeats)
    print(f"full acquire (grids + thresholds + refinement + xcorr): median {med:.1f} ms, "
          f"min {lo:.1f}, max {hi:.1f}; per PRN {med / 32:.2f} ms")
    for tp in (1, 10, 20):
        e = ParallelCodeSearch(2.046e6, tp, prns=[1])
        xx = synthesize_if([], 2.046e6, tp * 2046, np.random.default_rng(1))
        b = {1: doppler_bins_hz(0, 5000, 1 / (2 * tp * 1e-3))}
        e.search_grids(xx, b, 1)
        med, _, _ = _timed(lambda e=e, xx=xx, b=b: e.search_grids(xx, b, 1), 5)
        print(f"  one PRN dwell Tp={tp} ms, ±5 kHz, 2.046 Msps: {med:.1f} ms processing")


def bench_montecarlo(trials: int = 10_000) -> None:
    t0 = time.perf_counter()
    rng = np.random.default_rng(2021)
    print("Fig. 2.21 required signal duration (semi-analytic, Pfa 1e-5 per grid, "
          "2046 code bins x (±5 kHz / 1/(2Tp)) Doppler bins), mean s:")
    for tp in (1, 10, 20):
        n_cells = 2046 * len(doppler_bins_hz(0, 5000, 1 / (2 * tp * 1e-3)))
        th = montecarlo.thresholds_per_dwell(1e-5, n_cells, int(60 / (tp * 1e-3)))
        row = []
        for cn0 in range(17, 31):
            d = montecarlo.required_duration_semi_analytic(cn0, tp, n_cells, rng, trials,
                                                           thresholds=th)
            row.append(montecarlo.duration_statistics(d).mean_s)
        print(f"  Tp={tp:2d} ms: " + " ".join(f"{v:6.2f}" for v in row))
    print(f"Monte Carlo 14 C/N0 x 3 Tp x {trials} trials: {time.perf_counter() - t0:.1f} s "
          "(target <= 60 s)")


def bench_pocketsdr() -> None:
    path = SHARED / "pocketsdr" / "L1_20211125_004000_12MHz_I.bin"
    if not path.exists():
        print("PocketSDR capture absent: skipped")
        return
    x = np.fromfile(path, dtype=np.int8, count=12_000 * 20).astype(np.float32)
    res = acquire(x, 12e6, if_freq_hz=3e6, config=AcquisitionConfig(noncoherent=10))
    print("PocketSDR L1 12 MHz, 10 x 1 ms: " + ", ".join(
        f"PRN {r.prn} ({r.doppler_hz:.0f} Hz, {r.cn0_dbhz:.1f} dB-Hz)" for r in res if r.detected))
    if shutil.which("gnss-sdr") is None:
        print("gnss-sdr not installed: comparison skipped")
    else:
        print("gnss-sdr installed: run it with an Acquisition_1C config on the same file "
              "(not automated here)")


if __name__ == "__main__":
    bench_grid()
    bench_pocketsdr()
    bench_montecarlo()
