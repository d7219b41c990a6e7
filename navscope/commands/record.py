"""``navscope record``: record an Xsens MTi, GPS receivers and a barometer to MCAP.

``navscope record --mti PORT [--gps PORT] [--gps2 PORT] [--baro PORT] -o OUT.mcap
[--duration S] [--force] [--baud [NAME=]N]...``

Stops on Ctrl-C / SIGTERM (or after ``--duration``) with the file finalised; an absent or wrong
port is one line and exit 2; an existing output is kept unless ``--force``; a write error (disk
full) stops the recording with what was written kept readable (exit 1). See
:mod:`navscope.recorder`.
"""

from __future__ import annotations

import re
import signal
import threading

from navscope.errors import UserError
from navscope.recorder import RecorderError, RecordingSession
from recorders.devices import BaroDevice, GpsDevice, MtiDevice
from recorders.xsens import BAUD_CODES

DEVICE_FLAGS = ("mti", "gps", "gps2", "baro")


def register(sub) -> None:
    p = sub.add_parser("record", help="record devices on serial ports to an MCAP file")
    p.add_argument("--mti", metavar="PORT", help="Xsens MTi (MT binary protocol)")
    p.add_argument("--gps", metavar="PORT", help="GPS receiver, NMEA and/or u-blox UBX")
    p.add_argument("--gps2", metavar="PORT", help="second GPS receiver (/gps2, /gnss2 topics)")
    p.add_argument("--baro", metavar="PORT", help="barometer, line protocol (P=...,T=...)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--baud", action="append", default=[], metavar="[NAME=]N",
                   help="baud rate of a device (mti=921600, gps=9600, baro=115200 by default); "
                        "a bare N applies to every device; repeatable")
    p.add_argument("--mti-rate", type=int, default=100, metavar="HZ",
                   help="MTi output rate requested in its configuration (default 100)")
    p.add_argument("--mti-no-config", action="store_true",
                   help="record the MTi as it is configured (no configuration exchange)")
    p.add_argument("--baro-pattern", metavar="REGEX",
                   help="regular expression of a barometer line with a named group 'p' "
                        "(pressure) and optionally 't' (temperature degC)")
    p.add_argument("--baro-scale", type=float, default=1.0, metavar="K",
                   help="multiply the barometer's pressure by K to get Pa (100 for hPa)")
    p.set_defaults(func=run)


def parse_bauds(values: list[str]) -> dict[str, int]:
    """``["mti=921600", "115200"]`` -> {"mti": 921600, "*": 115200}."""
    out: dict[str, int] = {}
    for v in values:
        name, _, num = v.rpartition("=")
        name = name or "*"
        if name != "*" and name not in DEVICE_FLAGS:
            raise UserError(f"--baud {v}: unknown device {name!r} (one of "
                            f"{', '.join(DEVICE_FLAGS)})")
        try:
            baud = int(float(num))
        except ValueError:
            raise UserError(f"--baud {v}: not a number") from None
        if baud <= 0:
            raise UserError(f"--baud {v}: must be positive")
        out[name] = baud
    return out


def build_devices(args) -> list[tuple[object, str]]:
    bauds = parse_bauds(args.baud)

    def baud(name):
        return bauds.get(name, bauds.get("*"))

    devices = []
    if args.mti:
        b = baud("mti")
        if b is not None and b not in BAUD_CODES:
            raise UserError(f"--baud mti={b}: not a baud rate of Xsens devices")
        if args.mti_rate <= 0:
            raise UserError("--mti-rate must be positive")
        devices.append((MtiDevice("mti", b, rate_hz=args.mti_rate,
                                  configure=not args.mti_no_config,
                                  baro_topic="/imu/baro" if args.baro else "/baro"), args.mti))
    if args.gps:
        devices.append((GpsDevice("gps", baud("gps")), args.gps))
    if args.gps2:
        devices.append((GpsDevice("gps2", baud("gps2"), "/gps2", "/gnss2"), args.gps2))
    if args.baro:
        kw = {"pressure_scale_to_Pa": args.baro_scale}
        if args.baro_pattern:
            kw["pattern"] = args.baro_pattern
        try:
            devices.append((BaroDevice("baro", baud("baro"), **kw), args.baro))
        except (re.error, ValueError) as exc:
            raise UserError(f"--baro-pattern: {exc}") from None
    if not devices:
        raise UserError("nothing to record: give at least one of --mti, --gps, --gps2, --baro")
    if args.duration is not None and args.duration <= 0:
        raise UserError("--duration must be positive")
    return devices


def run(args) -> int:
    session = RecordingSession(args.output, build_devices(args), force=args.force,
                               duration_s=args.duration)
    try:
        session.open()
    except RecorderError as exc:
        raise UserError(str(exc)) from None
    previous = {}
    if threading.current_thread() is threading.main_thread():
        def handler(signum, frame):
            session.stop(signal.Signals(signum).name)
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, handler)
    try:
        summary = session.run()
    finally:
        for sig, h in previous.items():
            signal.signal(sig, h)
    print("\n".join(summary.lines()))
    return 1 if session.write_error else 0
