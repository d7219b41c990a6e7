"""Aided vs unaided GPS acquisition on the ``acquisition`` scenario (issue 9, thesis §5).

The seeded scenario (1 min pocket walk, 2 s of 4 Msps complex int8 IF at 30 s, the 45/22 dB-Hz
cross-correlation pair on the same Doppler) replayed through attitude → PNS → SPP → aiding →
acquisition. The acquisition stage searches the first 819 ms of IF (Tp = 20 ms bit-aware,
M = 40, code-Doppler realignment, cancellation of the signals ≥ 35 dB-Hz) twice on the same
engine: unaided (satellite Doppler at the previous fix ± its error, LO ± its uncertainty, user
± 250 Hz) and aided (the aiding stage's user-Doppler prediction ± 6 Hz). Warm start: the LO is
the clock drift of the latest fix before the IF (± 5 Hz); cold start: unknown (1 ppm, ±1.58 kHz).
Reports cells, CPU and wall time of both searches and their detections.

Run: ``python benchmarks/bench_aided_acquisition.py [--seed N] [--repeats N] [--cold-prns LIST]
[--json OUT]`` (cold start on ``--cold-prns`` only — default the 22 dB-Hz satellite, its 45 dB-Hz
partner and a visible satellite without signal —, its grids being 6–7× larger).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from benchlib import add_json_arg, figure, write_json

sys.path.insert(0, str(Path(__file__).parent))
from report_aiding import MetricSink  # noqa: E402

from navscope.cli import main as cli  # noqa: E402
from navscope.pipeline import Pipeline  # noqa: E402
from navscope.source import load, open_recording  # noqa: E402
from navscope.stages.acquisition import AcquisitionStage  # noqa: E402
from navscope.stages.aiding import AidingStage  # noqa: E402
from navscope.stages.attitude import AttitudeStage  # noqa: E402
from navscope.stages.pns import PnsStage  # noqa: E402
from navscope.stages.spp import SppStage  # noqa: E402


def run(block, start: str, prns=None) -> dict:
    acq = {"aided_start": start, "max_blocks": 1}
    if prns:
        acq["prns"] = [int(p) for p in prns]
    sink = MetricSink()
    Pipeline([AttitudeStage, PnsStage, SppStage, AidingStage, AcquisitionStage],
             {"acquisition": acq}).run([block], sink)
    return {k.removeprefix("/metrics/aiding/"): v for k, v in sink.metrics.items()
            if k.startswith("/metrics/aiding/")}


def show(title: str, m: dict, tif) -> None:
    print(f"## {title}")
    if "cells_unaided" not in m:
        print("  no comparison (no aiding epoch or IF window)")
        return
    for tag in ("unaided", "aided"):
        print(f"  {tag:8s} cells {int(m[f'cells_{tag}']):9d}  CPU {m[f'search_cpu_ms_{tag}']:8.0f}"
              f" ms  wall {m[f'search_ms_{tag}']:8.0f} ms  detected {int(m[f'detected_{tag}'])}")
    print(f"  cells {m['cell_reduction_factor']:.1f}x fewer, computation "
          f"{m['time_reduction_factor']:.1f}x less CPU ({m['time_reduction_factor_wall']:.1f}x "
          f"wall); detection agreement {m['detection_agreement']:.2f}")
    if "target_detection_agreement" in m:  # scored against /truth/if (docs/aiding.md)
        print(f"  target PRN {int(m['target_prn']):02d} ({m['target_cn0_dbhz']:.0f} dB-Hz) "
              f"agreement {m['target_detection_agreement']:.0f}; correct unaided "
              f"{int(m['correct_unaided'])}, aided {int(m['correct_aided'])}; disagreements "
              f"with the aided search right {int(m['disagreements_aided_right'])}, wrong "
              f"{int(m['disagreements_aided_wrong'])}")
    for p, c in sorted(zip(tif.prn, tif.cn0_dbhz, strict=True), key=lambda x: -x[1]):
        key = f"prn{int(p):02d}/detected_"
        if key + "aided" in m:
            thr = f"prn{int(p):02d}/threshold_"
            print(f"  PRN {int(p):02d} {c:4.0f} dB-Hz: unaided {int(m[key + 'unaided'])}, "
                  f"aided {int(m[key + 'aided'])}; threshold unaided "
                  f"{m.get(thr + 'unaided', float('nan')):.1f}, aided "
                  f"{m.get(thr + 'aided', float('nan')):.1f}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=1, help="warm-start runs (timing median)")
    ap.add_argument("--cold-prns", default="auto",
                    help="comma-separated PRNs of the cold-start run, 'auto' or 'none'")
    ap.add_argument("--out", default="/tmp/bench_aided_acquisition")
    add_json_arg(ap)
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    rec = out / f"acquisition_s{a.seed}.mcap"
    if not rec.exists():  # same seed ⇒ byte-identical file: reuse it
        cli(["simulate", "acquisition", "-o", str(rec), "--seed", str(a.seed)])
    block = load(open_recording(rec))
    tif = block.messages["/truth/if"][0]  # names the satellites in the printout only
    warm = [run(block, "warm") for _ in range(max(1, a.repeats))]
    show("warm start (LO from the previous fix), all visible satellites", warm[-1], tif)
    cold = None
    if a.cold_prns != "none":
        if a.cold_prns == "auto":
            weak = int(tif.prn[abs(tif.cn0_dbhz - 22.0).argmin()])
            strong = int(tif.prn[tif.cn0_dbhz.argmax()])
            raw = [r for r in block.messages["/gnss/raw"] if r.stamp_ns <= tif.stamp_ns][-1]
            absent = min({int(p) for p in raw.prn} - {int(p) for p in tif.prn})
            prns = sorted({weak, strong, absent})
        else:
            prns = [int(p) for p in a.cold_prns.split(",")]
        cold = run(block, "cold", prns)
        show(f"cold start (LO unknown, 1 ppm), PRNs {prns}", cold, tif)
    figs = [figure("aided_acquisition_cpu_ms", "ms",
                   [m["search_cpu_ms_aided"] for m in warm],
                   {"unaided search (same engine)": [m["search_cpu_ms_unaided"] for m in warm]}),
            figure("aided_acquisition_cell_reduction", "x", warm[-1]["cell_reduction_factor"],
                   budget=(8.0, ">=", "issue 9: >= 8x fewer cells, warm start")),
            figure("aided_acquisition_time_reduction", "x",
                   [m["time_reduction_factor"] for m in warm],
                   budget=(5.0, ">=", "issue 9: >= 5x less computation, warm start"))]
    notes = [f"detection agreement {warm[-1]['detection_agreement']:.2f} (warm)"]
    if cold:
        figs.append(figure("aided_acquisition_cold_cell_reduction", "x",
                           cold["cell_reduction_factor"]))
        notes.append(f"cold start: {cold['cell_reduction_factor']:.2f}x fewer cells, "
                     f"{cold['time_reduction_factor']:.2f}x less CPU")
    write_json(a.json, __file__, figs, notes)


if __name__ == "__main__":
    main()
