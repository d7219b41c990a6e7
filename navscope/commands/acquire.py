"""``navscope acquire``: GPS L1 C/A acquisition of a raw IF file (table, JSON, Rerun .rrd).

Defaults (DESIGN.md CLI contract): ``--format cf32 --sample-rate 4e6 --if-freq 0``,
``--coherent-ms 1 --noncoherent 1``, Doppler centre 0 ± 10 kHz in steps of ``1/(2·Tp)``,
``--pfa 1e-3`` = false-alarm probability of one PRN's whole search grid (as gnss-sdr).
Code phase in samples from the first sample used (after ``--offset-ms``) and in chips; Doppler
positive when the received carrier is above nominal.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
import uuid
from pathlib import Path

import numpy as np

from estimators.acquisition.search import (
    AcquisitionConfig,
    SearchWindow,
    acquire,
    default_doppler_step_hz,
)
from estimators.gnss.ca_code import CA_CHIP_RATE_HZ
from navscope.errors import UserError
from recorders.iffile import FORMATS, file_samples, read_if_file

REFINE_MS = 10  # extra data (ms) read after the dwell for fine Doppler when the file has it


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
    return value


def _integer(text: str) -> int:
    value = _number(text)
    if not float(value).is_integer():
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
    return int(value)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "acquire", help="GPS L1 C/A acquisition of a raw IF file",
        description=__doc__.splitlines()[0])
    p.add_argument("input", metavar="IN", help="raw IF sample file")
    p.add_argument("--sample-rate", type=_number, default=4e6, metavar="HZ",
                   help="sample rate in Hz (default 4e6)")
    p.add_argument("--if-freq", type=_number, default=0.0, metavar="HZ",
                   help="intermediate frequency in Hz (default 0 = baseband)")
    p.add_argument("--format", choices=FORMATS, default="cf32",
                   help="cf32 complex float32, ci8 int8 I/Q, i8 real int8 (also 2-bit values "
                        "one per byte), i2 packed 2-bit MSB first (default cf32)")
    p.add_argument("--offset-ms", type=_number, default=0.0, metavar="MS",
                   help="skip this many ms at the start of the file")
    p.add_argument("--prn", type=_integer, nargs="+", metavar="N",
                   help="PRNs to search (default 1..32)")
    p.add_argument("--coherent-ms", type=_integer, default=1, metavar="T",
                   help="coherent integration Tp in ms, 1..20 (default 1)")
    p.add_argument("--noncoherent", type=_integer, default=1, metavar="M",
                   help="non-coherent sums (default 1)")
    p.add_argument("--doppler-center", type=_number, default=0.0, metavar="HZ",
                   help="centre of the Doppler search in Hz (default 0)")
    p.add_argument("--doppler-span", type=_number, default=10_000.0, metavar="HZ",
                   help="half-width of the Doppler search in Hz (default 10000)")
    p.add_argument("--doppler-step", type=_number, default=None, metavar="HZ",
                   help="Doppler bin width in Hz (default 1/(2·Tp))")
    p.add_argument("--pfa", type=_number, default=1e-3, metavar="P",
                   help="false-alarm probability of one PRN's whole grid (default 1e-3)")
    p.add_argument("--bit-aware", action="store_true",
                   help="search the navigation-bit alignment of the coherent blocks")
    p.add_argument("--save", metavar="OUT.rrd", help="write the search matrices to a Rerun file")
    p.add_argument("--json", metavar="OUT.json", help="write the results as JSON")
    p.set_defaults(func=run)


def _validate(args) -> None:
    if args.sample_rate < CA_CHIP_RATE_HZ:
        raise UserError(f"--sample-rate {args.sample_rate:g} Hz is below the C/A chip rate")
    if abs(args.if_freq) >= args.sample_rate:
        raise UserError("--if-freq must be smaller than the sample rate")
    if not 1 <= args.coherent_ms <= 20:
        raise UserError("--coherent-ms must be 1..20 (navigation bits last 20 ms)")
    if args.noncoherent < 1:
        raise UserError("--noncoherent must be at least 1")
    if args.doppler_span < 0:
        raise UserError("--doppler-span is a half-width and must be >= 0")
    if args.doppler_step is not None and args.doppler_step <= 0:
        raise UserError("--doppler-step must be positive")
    if not 0 < args.pfa < 1:
        raise UserError("--pfa must be in (0, 1)")
    if args.offset_ms < 0:
        raise UserError("--offset-ms must be >= 0")
    if args.prn:
        bad = [p for p in args.prn if not 1 <= p <= 32]
        if bad:
            raise UserError(f"--prn must be 1..32 (got {bad[0]})")
        if len(set(args.prn)) != len(args.prn):
            raise UserError("--prn lists a PRN twice")


def _fmt(value, spec: str, width: int) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-".rjust(width)
    return format(value, spec).rjust(width)


def print_table(results, out=None) -> None:
    """The one-screen summary: one line per PRN."""
    out = out or sys.stdout
    print(" PRN  det  code phase (samples / chips)   Doppler Hz    metric  threshold  C/N0 dB-Hz",
          file=out)
    for r in results:
        det = "yes" if r.detected else ("xc" if r.cross_correlation_of else "no")
        print(f"  {r.prn:2d}  {det:>3}  {r.code_phase_samples:10d} / {r.code_phase_chips:8.2f}"
              f"      {r.doppler_hz:10.1f}  {r.metric:8.1f}  {r.threshold:9.1f}"
              f"  {_fmt(r.cn0_dbhz if r.detected else None, '.1f', 10)}", file=out)


def run(args) -> int:
    _validate(args)
    path = Path(args.input)
    if not path.is_file():
        raise UserError(f"no such IF file: {path}")
    fs = float(args.sample_rate)
    tp = int(args.coherent_ms)
    m = int(args.noncoherent)
    need_ms = tp * m + ((tp - 1) if args.bit_aware else 0)
    total = file_samples(path, args.format)
    avail_ms = total / fs * 1e3 - args.offset_ms
    if avail_ms < need_ms - 1e-9:
        raise UserError(
            f"{path.name} has {max(avail_ms, 0):.3f} ms after --offset-ms {args.offset_ms:g} at "
            f"{fs / 1e6:g} MHz ({args.format}); {need_ms} ms needed ({m} × {tp} ms)")
    read_ms = min(avail_ms, max(need_ms, REFINE_MS))
    try:
        block = read_if_file(path, args.format, fs, args.offset_ms, read_ms)
    except (ValueError, OSError) as exc:
        raise UserError(str(exc)) from None
    prns = args.prn or list(range(1, 33))
    step = args.doppler_step or default_doppler_step_hz(tp)
    if args.doppler_span / step > 20_000:
        raise UserError("Doppler grid too large (more than 40 000 bins): check --doppler-step")
    cfg = AcquisitionConfig(
        coherent_ms=tp, noncoherent=m, pfa=args.pfa, bit_aware=args.bit_aware,
        window=SearchWindow(args.doppler_center, args.doppler_span, step), refine_ms=REFINE_MS)
    t0 = time.perf_counter()
    try:
        results = acquire(block.samples, fs, prns, args.if_freq, cfg)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    elapsed = time.perf_counter() - t0
    print_table(results)
    found = [r.prn for r in results if r.detected]
    print(f"{len(found)} of {len(results)} PRNs detected"
          f"{' (' + ', '.join(map(str, found)) + ')' if found else ''}; "
          f"{m} × {tp} ms from {block.start_s * 1e3:g} ms, Pfa {args.pfa:g} per PRN grid, "
          f"{elapsed * 1e3:.0f} ms")
    if args.json:
        try:
            Path(args.json).write_text(json.dumps([r.as_dict() for r in results], indent=2))
        except OSError as exc:
            raise UserError(f"cannot write {args.json}: {exc.strerror or exc}") from None
    if args.save:
        _save_rrd(args, results, block, path)
    return 0


def _save_rrd(args, results, block, path: Path) -> None:
    import rerun as rr

    from navscope.acquisition_log import acquisition_blueprint, log_acquisition

    key = json.dumps({"file": path.name, "size": path.stat().st_size,
                      "args": {k: v for k, v in vars(args).items()
                               if k not in ("func", "save", "json")}},
                     sort_keys=True, default=str)
    rid = str(uuid.UUID(hashlib.sha256(key.encode()).hexdigest()[:32]))
    rec = rr.RecordingStream("navscope", recording_id=rid)
    rec.set_log_time_enabled(False)
    detected_first = sorted(results, key=lambda r: (not r.detected, r.prn))
    bp = acquisition_blueprint([r.prn for r in detected_first])
    try:
        rec.save(args.save, default_blueprint=bp)
    except Exception as exc:  # noqa: BLE001 - report as one line
        raise UserError(f"cannot write {args.save}: {exc}") from None
    # a raw file has no time of its own: the Unix epoch + time of the first sample used
    t_ns = int(round(block.first_sample * 1e9 / block.sample_rate_hz))
    log_acquisition(rec, results, t_ns)
    rec.disconnect()
