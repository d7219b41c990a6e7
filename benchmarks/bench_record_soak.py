"""Soak benchmark of ``navscope record`` (not a timed test).

Simulated MTi at 1 kHz (MTData2: counter, sample time, acceleration, rate of turn, magnetic
field at 100 Hz, temperature and pressure at 50 Hz, status), a GPS sending NMEA + UBX NAV-PVT at
1 Hz and a barometer at 50 Hz, all on pseudo-terminals; ``navscope record`` runs as a separate
process for ``--minutes`` (default 10). Reported: messages lost (the simulators' ``sent`` logs
against the recording: must be 0), the recorder's RSS over time (sampled from /proc every
``--sample-s`` seconds), its CPU use (user+system time / wall time), and dropped bytes.
``--estimators`` (implies ``--live``): ``record --estimators``, the replay's estimators over
the finished recording into the live ``.rrd`` at the stop; reported: how long the stop took
(recording finalised, estimators run, ``.rrd`` closed) and the recorder's peak RSS (VmHWM).

    /tmp/venv/bin/python benchmarks/bench_record_soak.py --minutes 2 [--json OUT]
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time

import numpy as np
from benchlib import add_json_arg, figure, write_json

from recorders.mcap_io import Recording
from recorders.simdevices import SimBaro, SimGps, SimMti


def _peak_rss(pid: int) -> float:
    """Peak RSS (VmHWM, MiB) of a running process so far."""
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:")) / 1024.0


def _proc_stats(pid: int) -> tuple[float, float]:
    """(RSS MiB, user+system CPU seconds) of a process."""
    with open(f"/proc/{pid}/status") as f:
        rss_kib = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    tick = os.sysconf("SC_CLK_TCK")
    return rss_kib / 1024.0, (int(fields[11]) + int(fields[12])) / tick


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--sample-s", type=float, default=10.0)
    ap.add_argument("--rate", type=int, default=1000, help="MTi rate Hz")
    ap.add_argument("--live", action="store_true",
                    help="with the live view on (record --save live.rrd): also the latency from "
                         "the serial read to the Rerun log")
    ap.add_argument("--estimators", action="store_true",
                    help="record --estimators (implies --live): the estimators run over the "
                         "recording at the stop; the stop time and peak RSS are reported")
    add_json_arg(ap)
    args = ap.parse_args(argv)
    args.live = args.live or args.estimators
    duration = args.minutes * 60.0
    with tempfile.TemporaryDirectory() as d:
        mti = SimMti(os.path.join(d, "mti"), rate_hz=args.rate, clock_ppm=30.0).start()
        gps = SimGps(os.path.join(d, "gps"), protocol="mixed").start()
        baro = SimBaro(os.path.join(d, "baro"), rate_hz=50).start()
        out = os.path.join(d, "soak.mcap")
        cmd = [sys.executable, "-m", "navscope.cli", "record", "--mti", mti.link_path,
               "--mti-rate", str(args.rate), "--gps", gps.link_path, "--baro", baro.link_path,
               "-o", out, "--duration", str(duration + 3)]
        if args.live:
            cmd += ["--save", os.path.join(d, "live.rrd")]
        if args.estimators:
            cmd += ["--estimators"]
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for s in (mti, gps, baro):
            if not s.wait_connected(60):
                proc.kill()
                print(proc.communicate())
                return 1
        t0 = time.monotonic()
        samples = []
        _, cpu0 = _proc_stats(proc.pid)
        while time.monotonic() - t0 < duration:
            time.sleep(min(args.sample_s, max(0.0, duration - (time.monotonic() - t0))))
            rss, cpu = _proc_stats(proc.pid)
            samples.append((time.monotonic() - t0, rss, cpu))
            print(f"  t={samples[-1][0]:7.1f} s  RSS {rss:7.1f} MiB  CPU {cpu - cpu0:7.1f} s  "
                  f"mti sent {len(mti.sent)}", flush=True)
        for s in (mti, gps, baro):
            s.stop()
        t_stop, peak = time.monotonic(), _peak_rss(proc.pid)
        while proc.poll() is None and time.monotonic() - t_stop < 1800:
            try:
                peak = max(peak, _peak_rss(proc.pid))
            except (OSError, StopIteration):
                break  # exited between the poll and the read
            time.sleep(0.2)
        stdout, stderr = proc.communicate(timeout=120)
        stop_s = time.monotonic() - t_stop
        rec = Recording(out)
        imu = rec.read_columns("/imu")
        fixes = rec.read_columns("/gps/fix")
        pressure = rec.read_columns("/baro")["pressure_Pa"]
        lost_imu = len(mti.sent) - len(imu["stamp_ns"])
        lost_fix = len(gps.sent) - len(fixes["stamp_ns"])
        lost_baro = len(baro.sent) - len(pressure)
        acc, _ = mti.expected_imu(mti.sent)
        values_ok = acc.shape == imu["accel_mps2"].shape and bool(
            np.allclose(acc, imu["accel_mps2"], atol=1e-6))
        t = np.array([s[0] for s in samples])
        rss = np.array([s[1] for s in samples])
        cpu = np.array([s[2] for s in samples]) - cpu0
        half = len(rss) // 2
        print(stdout.strip())
        print(f"duration {duration:.0f} s, MTi {args.rate} Hz: sent {len(mti.sent)} IMU samples, "
              f"{len(gps.sent)} GPS epochs, {len(baro.sent)} baro lines")
        print(f"lost: imu {lost_imu}, gps {lost_fix}, baro {lost_baro}; values identical: "
              f"{values_ok}; IMU strictly increasing stamps: "
              f"{bool(np.all(np.diff(imu['stamp_ns']) > 0))}")
        print(f"recorder RSS MiB: first {rss[0]:.1f}, max {rss.max():.1f}, last {rss[-1]:.1f}; "
              f"second-half growth {rss[-1] - rss[half]:+.1f} MiB")
        print(f"recorder CPU: {cpu[-1] / t[-1] * 100:.1f} % of one core on average "
              f"({cpu[-1]:.1f} s over {t[-1]:.0f} s)")
        print(f"file {os.path.getsize(out) / 1e6:.1f} MB, finalised {rec.finished}")
        print(f"stop to exit {stop_s:.1f} s"
              + (" (recording finalised, estimators run, .rrd closed)" if args.estimators
                 else "") + f"; recorder peak RSS {peak:.0f} MiB")
        if proc.returncode != 0:
            print(f"record exited {proc.returncode}: {stderr.strip()[-500:]}")
        figures = [
            figure("record_soak_lost_messages", "messages", lost_imu + lost_fix + lost_baro),
            figure("record_soak_rss_growth_second_half_MiB", "MiB", rss[-1] - rss[half]),
            figure("record_soak_cpu_pct_of_core", "%", cpu[-1] / t[-1] * 100),
            figure("record_soak_stop_s", "s", stop_s),
            figure("record_soak_peak_rss_MiB", "MiB", peak),
        ]
        m = re.search(r"latency \(serial read to logged\): p50 (\d+) ms, p99 (\d+) ms", stdout)
        if m:
            figures += [figure("record_soak_live_latency_p50_ms", "ms", float(m[1])),
                        figure("record_soak_live_latency_p99_ms", "ms", float(m[2]))]
        write_json(args.json, __file__, figures,
                   [f"{duration:.0f} s (DESIGN.md budget is over 30 minutes), MTi {args.rate} Hz, "
                    f"live view {'on' if args.live else 'off'}, estimators at the stop "
                    f"{'on' if args.estimators else 'off'}; values identical: {values_ok}"])
        ok = lost_imu == lost_fix == lost_baro == 0 and values_ok and proc.returncode == 0
        return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
