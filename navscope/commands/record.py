"""``navscope record``: record an Xsens MTi, GPS receivers and a barometer to MCAP.

``navscope record --mti PORT [--gps PORT] [--gps2 PORT] [--baro PORT] -o OUT.mcap
[--duration S] [--force] [--baud [NAME=]N]... [--view | --serve] [--save LIVE.rrd]
[--blueprint NAME] [--estimators]``

Stops on Ctrl-C / SIGTERM (or after ``--duration``) with the file finalised; an absent or wrong
port is one line and exit 2; an existing output is kept unless ``--force``; a write error (disk
full) stops the recording with what was written kept readable (exit 1). See
:mod:`navscope.recorder`. ``--view``/``--serve``/``--save`` show the recording live
(:mod:`navscope.live`); ``--serve`` listens on 127.0.0.1 only and prints the URL to open;
it keeps serving after the recording stops until Ctrl-C (or SIGTERM, which also ends a
recording without the serving step).
"""

from __future__ import annotations

import re
import signal
import sys
import threading
from pathlib import Path

from navscope import blueprints, config
from navscope.errors import UserError
from navscope.live import LiveTarget, LiveView
from navscope.recorder import RecorderError, RecordingSession
from navscope.sink import ViewerError
from recorders.devices import BaroDevice, GpsDevice, MtiDevice
from recorders.xsens import BAUD_CODES

DEVICE_FLAGS = ("mti", "gps", "gps2", "baro")


def register(sub) -> None:
    p = sub.add_parser("record", help="record devices on serial ports to an MCAP file")
    p.add_argument("--mti", metavar="PORT", help="Xsens MTi (MT binary protocol)")
    p.add_argument("--gps", metavar="PORT", help="GPS receiver, NMEA and/or u-blox UBX")
    p.add_argument("--gps2", metavar="PORT", help="second GPS receiver (/gps2, /gnss2 topics)")
    p.add_argument("--baro", metavar="PORT", help="barometer, line protocol (P=...,T=...)")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap",
                   help="the recording to write")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.add_argument("--baud", action="append", default=[], metavar="[NAME=]N",
                   help="baud rate of a device (mti=921600, gps=9600, baro=115200 by default); "
                        "a bare N applies to every device; repeatable")
    p.add_argument("--mti-rate", type=int, default=100, metavar="HZ",
                   help="MTi output rate requested in its configuration")
    p.add_argument("--mti-no-config", action="store_true",
                   help="record the MTi as it is configured (no configuration exchange)")
    p.add_argument("--baro-pattern", metavar="REGEX",
                   help="regular expression of a barometer line with a named group 'p' "
                        "(pressure) and optionally 't' (temperature degC)")
    p.add_argument("--baro-scale", type=float, default=1.0, metavar="K",
                   help="multiply the barometer's pressure by K to get Pa (100 for hPa)")
    live = p.add_argument_group("live view (the same entities and blueprints as a replay)")
    viewer = live.add_mutually_exclusive_group()
    viewer.add_argument("--view", action="store_true", help="show the recording in a Rerun viewer")
    viewer.add_argument("--serve", action="store_true",
                        help="serve a web viewer on 127.0.0.1 only and print its URL")
    live.add_argument("--save", metavar="LIVE.rrd",
                      help="write the live view to a Rerun file (alone: no viewer needed)")
    live.add_argument("--blueprint", default="overview", choices=blueprints.NAMES, metavar="NAME",
                      help="layout sent to the viewer at the start")
    live.add_argument("--estimators", action="store_true",
                      help="the causal hybrid (/map/hybrid_live) while recording; when it ends, "
                           "the replay's estimators on it into the live view (the live .rrd "
                           "then equals a replay with live_hybrid.enabled=true)")
    live.add_argument("--config", metavar="FILE.toml", help="stage settings, as for replay")
    live.add_argument("--set", action="append", default=[], metavar="section.key=value",
                      help="stage setting, as for replay; repeatable")
    live.add_argument("--web-port", type=int, default=9090, metavar="PORT",
                      help="web viewer port of --serve")
    live.add_argument("--grpc-port", type=int, default=9876, metavar="PORT",
                      help="Rerun gRPC port of --serve (its server) or --view (the viewer's)")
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


def build_live(args) -> tuple[LiveTarget | None, dict]:
    """The live-view target of the options (None without --view/--serve/--save), checked."""
    live_opts = args.estimators or args.config or args.set
    if not (args.view or args.serve or args.save):
        if live_opts:
            raise UserError("--estimators, --config and --set need a live view: give --view, "
                            "--serve or --save LIVE.rrd")
        return None, {}
    overrides = config.load_overrides(args.config, args.set)
    if args.save:
        save = Path(args.save)
        if save.resolve() == Path(args.output).resolve():
            raise UserError("--save must differ from the output recording")
        if save.is_dir():
            raise UserError(f"--save {save}: is a directory")
        if save.exists() and not args.force:
            raise UserError(f"{save} exists (use --force to overwrite)")
        if not save.parent.is_dir():
            raise UserError(f"--save: directory {save.parent} does not exist")
    return LiveTarget(view=args.view, serve=args.serve, save_path=args.save,
                      web_port=args.web_port, grpc_port=args.grpc_port), overrides


def run(args) -> int:
    devices = build_devices(args)
    target, overrides = build_live(args)
    # settings checked before any port is opened; the sink comes once the viewer is up
    live = LiveView(None, overrides, estimators=args.estimators) if target else None
    session = RecordingSession(args.output, devices, force=args.force,
                               duration_s=args.duration, live=live)
    try:
        session.open()
    except RecorderError as exc:
        raise UserError(str(exc)) from None
    try:
        if live is not None:
            try:
                url = target.start_viewer()
                live.sink = target.open_sink(f"navscope-record-{Path(args.output).stem}",
                                             args.blueprint)
            except BaseException as exc:  # any viewer failure (or Ctrl-C): no file left
                session.abort()
                target.stop()
                if not isinstance(exc, Exception):
                    raise
                detail = str(exc) if isinstance(exc, ViewerError) else \
                    f"cannot start the live view: {exc}"
                raise UserError(detail) from None
            if url:
                print(f"live web viewer (this machine only): {url}", flush=True)
            live.start()
        signals = []  # names of SIGINT/SIGTERM received, in order
        previous = {}
        if threading.current_thread() is threading.main_thread():
            def handler(signum, frame):
                signals.append(signal.Signals(signum).name)
                session.stop(signals[-1])
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous[sig] = signal.signal(sig, handler)
        try:
            summary = session.run()
            n_signals = len(signals)  # those that ended the recording
            print("\n".join(summary.lines()), flush=True)
            if live is not None:
                try:
                    live.finish(args.output if summary.finalised else None)
                except Exception as exc:  # noqa: BLE001 - the recording is safe: one line
                    live.estimator_error = str(exc)
                finally:
                    live.sink.close()
                print("\n".join(live.lines()), flush=True)
            if (target is not None and target.web is not None and "SIGTERM" not in signals
                    and len(signals) == n_signals):
                # the data (and the estimators) stay in the browser until the user is done
                print("serving the live view; press Ctrl-C to stop", flush=True)
                target.serve_until(lambda: len(signals) > n_signals)
        finally:
            for sig, h in previous.items():
                signal.signal(sig, h)
    finally:
        if target is not None:
            target.stop()
    if live is not None and (live.error or live.estimator_error):
        print(f"navscope record: WARN: live view: {live.error or live.estimator_error}",
              file=sys.stderr)
    return 1 if session.write_error else 0
