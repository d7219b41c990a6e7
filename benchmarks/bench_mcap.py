"""MCAP write and bulk read of one hour of 100 Hz IMU data (DESIGN.md budget: read <= 1 s).

Run: ``python benchmarks/bench_mcap.py [--hours H] [--repeat N] [--peer] [--recording FILE]
[--json OUT]``. With ``--peer`` also measures, in the same run and on the same file,
mcap-ros2-support's per-message decoder for the ratio. With ``--recording`` also times what a
replay does first on that (multi-topic) recording: ``open_recording`` + ``load`` + decoding every
message-list topic (the ``/gnss/raw``, ``/gps/quality``, ... that the stages read). Figures are
per hour of recording.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from benchlib import add_json_arg, figure, write_json

from recorders import messages as m
from recorders.mcap_io import Recording, RecordingWriter


def _stats(xs):
    return f"median {statistics.median(xs):.3f} s, min {min(xs):.3f}, max {max(xs):.3f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--peer", action="store_true", help="also time mcap_ros2 per-message decode")
    ap.add_argument("--recording", type=Path, default=None,
                    help="also time open + load + every message topic of this recording")
    add_json_arg(ap)
    args = ap.parse_args()
    n = int(args.hours * 3600 * 100)
    rng = np.random.default_rng(0)
    cols = {"stamp_ns": 1_700_000_000_000_000_000 + np.arange(n, dtype=np.int64) * 10_000_000,
            "accel_mps2": rng.normal(size=(n, 3)), "gyro_radps": rng.normal(size=(n, 3))}
    with tempfile.TemporaryDirectory() as tmp:
        # the reader's numba kernels are loaded once per process (compiled on the very first
        # run, then from numba's cache; a replay pays this with its estimators anyway): timed
        # on its own so that the figures are per hour of recording
        tiny = Path(tmp) / "tiny.mcap"
        with RecordingWriter(tiny, flush_interval_s=None) as w:
            w.write_columns("/imu", m.Imu, {k: v[:10] for k, v in cols.items()})
        t0 = time.perf_counter()
        Recording(tiny).read_columns("/imu")
        once = time.perf_counter() - t0
        print(f"one-time per process (reader kernels loaded, tiny file read): {once:.3f} s")
        path = Path(tmp) / "imu.mcap"
        writes, reads = [], []
        for _ in range(args.repeat):
            path.unlink(missing_ok=True)
            t0 = time.perf_counter()
            with RecordingWriter(path, flush_interval_s=None) as w:
                w.write_columns("/imu", m.Imu, cols)
            writes.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            got = Recording(path).read_columns("/imu")
            reads.append(time.perf_counter() - t0)
            assert len(got["stamp_ns"]) == n
        size_mb = os.path.getsize(path) / 1e6
        print(f"{n} IMU samples ({args.hours:g} h at 100 Hz), file {size_mb:.1f} MB")
        print(f"write: {_stats(writes)}  ({n / statistics.median(writes) / 1e3:.0f} k msg/s)")
        print(f"bulk read: {_stats(reads)}  (budget <= 1 s per hour) "
              f"{'OK' if statistics.median(reads) <= args.hours else 'OVER BUDGET'}")
        peers = {}
        if args.peer:
            from mcap_ros2.reader import read_ros2_messages

            t0 = time.perf_counter()
            count = sum(1 for _ in read_ros2_messages(str(path), topics=["/imu"]))
            peer = time.perf_counter() - t0
            peers["mcap-ros2-support read_ros2_messages (per message)"] = peer / args.hours
            print(f"mcap_ros2 per-message decode: {peer:.2f} s for {count} messages "
                  f"-> navscope bulk read is {peer / statistics.median(reads):.0f}x faster")
    h = args.hours
    figs = [figure("mcap_bulk_read_s_per_h", "s", [r / h for r in reads], peers),
            figure("mcap_write_s_per_h", "s", [w / h for w in writes]),
            figure("mcap_reader_first_use_s", "s", [once])]
    if args.recording is not None:
        figs.append(figure("mcap_load_recording_s_per_h", "s",
                           _time_recording(args.recording, args.repeat)))
    write_json(args.json, __file__, figs)


def _time_recording(path: Path, repeat: int) -> list[float]:
    """Seconds per hour of recording for open + load + decoding every message-list topic."""
    from navscope.source import load, open_recording

    per_h, n = [], 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        block = load(open_recording(path))
        n = sum(len(block.messages[t]) for t in list(block.messages))
        wall = time.perf_counter() - t0
        hours = max(max((c["stamp_ns"][-1] - c["stamp_ns"][0] for c in block.columns.values()
                         if len(c["stamp_ns"])), default=0) / 3.6e12, 1e-9)
        per_h.append(wall / hours)
    print(f"{path.name}: open + load + {n} messages decoded: "
          f"{_stats(per_h).replace(' s', ' s/h', 1)}")
    return per_h


if __name__ == "__main__":
    main()
