"""Doppler-aided vs unaided acquisition at the engine level (issue 9, engine part).

A 22 dB-Hz satellite (simulated IF, 2.046 Msps, navigation data on), Tp = 20 ms bit-aware,
M = 20. Unaided: the satellite Doppler is predicted (residual ±10 Hz) but the user Doppler is
unknown over ±250 Hz (vehicle/unknown motion) → window centre ± 260 Hz. Aided: the user Doppler
predicted to ±15 Hz (pedestrian) → ± 25 Hz. Same IF, same engine; reports cells searched,
computation time (median of repeats) and the detection result of both.

Run: ``python benchmarks/bench_aided_acquisition.py [--repeats N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from estimators.acquisition.search import (
    AcquisitionConfig,
    ParallelCodeSearch,
    SearchWindow,
    acquire,
)
from estimators.gnss.if_signal import SatelliteSignal, synthesize_if

FS = 2.046e6
PRN = 14
TRUE_DOPPLER_HZ = -1837.0  # satellite + user + LO
PREDICTED_HZ = -1830.0  # prediction used as the window centre (7 Hz error)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    tp, m = 20, 20
    sat = SatelliteSignal(prn=PRN, cn0_dbhz=22.0, code_phase_samples=1234.0,
                          doppler_hz=TRUE_DOPPLER_HZ, bit_offset_ms=7)
    x = synthesize_if([sat], FS, (m + 1) * tp * 2046, np.random.default_rng(22))
    eng = ParallelCodeSearch(FS, tp, prns=[PRN])
    rows = {}
    for name, hw in (("unaided (±250 Hz user + ±10 Hz satellite)", 260.0),
                     ("aided (±15 Hz user + ±10 Hz satellite)", 25.0)):
        cfg = AcquisitionConfig(coherent_ms=tp, noncoherent=m, bit_aware=True,
                                window=SearchWindow(PREDICTED_HZ, hw, 25.0))
        r = acquire(x, FS, [PRN], config=cfg, engine=eng)[0]  # warm
        ts, cs = [], []
        for _ in range(args.repeats):
            c0, t0 = time.process_time(), time.perf_counter()
            r = acquire(x, FS, [PRN], config=cfg, engine=eng)[0]
            ts.append(time.perf_counter() - t0)
            cs.append(time.process_time() - c0)
        rows[name] = (r, float(np.median(ts)) * 1e3, float(np.median(cs)) * 1e3)
        print(f"{name}: {r.doppler_bins_hz.size} bins, {r.n_cells} cells (× bit offsets), "
              f"{rows[name][1]:.0f} ms wall / {rows[name][2]:.0f} ms CPU; detected {r.detected}, "
              f"code {r.code_phase_samples} samples, Doppler {r.doppler_hz:.1f} Hz, metric "
              f"{r.metric:.1f} / threshold {r.threshold:.1f}, C/N0 {r.cn0_dbhz:.1f} dB-Hz")
    (ru, tu, cu), (ra, ta, ca) = rows.values()
    same = (ru.detected == ra.detected and ru.code_phase_samples == ra.code_phase_samples)
    print(f"cells {ru.n_cells / ra.n_cells:.1f}x fewer, computation {tu / ta:.1f}x less wall "
          f"({cu / ca:.1f}x CPU); same detection result: {same}")
    eng.close()


if __name__ == "__main__":
    main()
