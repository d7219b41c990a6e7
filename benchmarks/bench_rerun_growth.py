"""Resident memory of the Rerun SDK alone under live-view-like logging (not a timed test).

The live view sends many small ``send_columns`` batches (one per entity every 0.2 s window) to a
``FileSink``. This script does only that — no navscope code — to separate the SDK's own memory
growth from navscope's: ``--windows`` windows of ``--entities`` 100 Hz scalar series (20 rows
each), RSS sampled every 1 000 windows after a 2 000-window warm-up. Upstream report of the
same growth with a file sink: https://github.com/rerun-io/rerun/issues/12623.

    python benchmarks/bench_rerun_growth.py [--windows 12000] [--entities 6] [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import tempfile

import numpy as np
import rerun as rr
from benchlib import add_json_arg, figure, write_json

WARMUP = 2000


def rss_mib() -> float:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:")) / 1024.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=12000)
    ap.add_argument("--entities", type=int, default=6)
    add_json_arg(ap)
    args = ap.parse_args(argv)
    if args.windows <= WARMUP or args.entities < 1:
        ap.error(f"--windows must exceed {WARMUP} and --entities be >= 1")
    with tempfile.TemporaryDirectory() as d:
        rec = rr.RecordingStream("navscope-bench", recording_id="growth")
        rec.set_log_time_enabled(False)
        rec.save(os.path.join(d, "growth.rrd"))
        rng = np.random.default_rng(0)
        t0, rows, samples = 1_700_000_000_000_000_000, 20, []
        for i in range(args.windows + 1):
            t = (t0 + (i * rows + np.arange(rows)) * 10_000_000).astype("datetime64[ns]")
            for e in range(args.entities):
                rec.send_columns(f"/series/e{e}", indexes=[rr.TimeColumn("time", timestamp=t)],
                                 columns=rr.Scalars.columns(scalars=rng.random((rows, 3))))
            if i >= WARMUP and (i - WARMUP) % 1000 == 0:
                samples.append((i, rss_mib()))
                print(f"window {i}: RSS {samples[-1][1]:.1f} MiB", flush=True)
        rec.flush()
        rec.disconnect()
    (i0, r0), (i1, r1) = samples[0], samples[-1]
    per_k = (r1 - r0) / ((i1 - i0) / 1000.0)
    hours = (i1 - i0) * 0.2 / 3600.0
    print(f"Rerun SDK alone: {r1 - r0:+.1f} MiB over {i1 - i0} windows of {args.entities} "
          f"entities ({per_k:+.2f} MiB per 1000 windows, {(r1 - r0) / hours:+.0f} MiB per hour of "
          "0.2 s windows)")
    write_json(args.json, __file__, [
        figure("rerun_sdk_rss_growth_MiB_per_1000_windows", "MiB", per_k)],
        [f"{args.entities} entities x 20 rows per window, FileSink, rerun {rr.__version__}"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
