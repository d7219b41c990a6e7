"""``navscope replay [IN.mcap]``: run a recording through every estimator whose inputs are present
and log everything to Rerun (file, spawned viewer or web viewer), optionally checked headless."""

from __future__ import annotations

import atexit
import sys
import tempfile
import time
from pathlib import Path

from navscope import blueprints, config, datasets, stages
from navscope.checks import check_file
from navscope.errors import UserError
from navscope.pipeline import Pipeline, default_workers
from navscope.sink import LocalWebViewer, RerunSink, ViewerError
from navscope.source import Drop, load, open_recording


def register(sub) -> None:
    p = sub.add_parser("replay", help="replay a recording through the estimators into Rerun")
    p.add_argument("input", nargs="?", metavar="IN.mcap",
                   help="recording (default: the embedded datasets/default.mcap)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--save", metavar="OUT.rrd", help="write a Rerun file")
    out.add_argument("--spawn", action="store_true", help="open a Rerun viewer")
    out.add_argument("--serve", action="store_true", help="serve a web viewer on localhost")
    p.add_argument("--headless", action="store_true", help="no viewer (for checks and CI)")
    p.add_argument("--check", metavar="CHECKS.toml", help="evaluate checks on the result")
    p.add_argument("--blueprint", default="overview", choices=blueprints.NAMES)
    p.add_argument("--drop", action="append", default=[], metavar="PATTERN[@START:END]",
                   help="remove topics matching a glob, optionally within a time window (s)")
    p.add_argument("--config", metavar="FILE.toml", help="estimator settings")
    p.add_argument("--set", action="append", default=[], metavar="section.key=value")
    p.add_argument("--web-port", type=int, default=9090,
                   help="web viewer port for --serve (localhost only)")
    p.set_defaults(func=run)



def replay(input_path, sink: RerunSink, drops=(), overrides=None) -> dict:
    """Run the pipeline on a recording into ``sink``; returns a summary."""
    rec = open_recording(input_path)
    block = load(rec, list(drops))
    if not block.topics():
        detail = f" ({len(rec.damage)} damaged regions)" if rec.damage else ""
        raise UserError(f"nothing readable in {input_path}{detail}", exit_code=1)
    pipeline = Pipeline(stages.ALL, overrides or {})
    pipeline.run([block], sink, default_workers())
    return {"topics": block.topics(), "stages": pipeline.ran, "damage": rec.damage,
            "skipped": block.skipped, "entities": sorted(sink.entities)}


def run(args) -> int:
    t_start = time.monotonic()
    input_path = Path(args.input) if args.input else datasets.default_recording()
    drops = [Drop.parse(d) for d in args.drop]
    overrides = config.load_overrides(args.config, args.set)
    if args.check and not Path(args.check).is_file():
        raise UserError(f"no such checks file: {args.check}")
    sink = RerunSink(recording_id=f"navscope-replay-{input_path.stem}")
    save_path = args.save
    tmp = viewer = None
    if save_path is None and (args.check or args.headless):
        tmp = tempfile.TemporaryDirectory(prefix="navscope-")
        save_path = str(Path(tmp.name) / "replay.rrd")
    if save_path:
        sink.save(save_path)
    elif args.serve:
        try:
            viewer = LocalWebViewer(args.web_port).start()
        except ViewerError as exc:
            raise UserError(str(exc)) from None
        atexit.register(viewer.stop)  # also when the replay fails
        sink.tee(grpc_url=viewer.grpc_url)
        print(f"web viewer (127.0.0.1 only): {viewer.url}")
    else:
        sink.spawn()
    try:
        summary = replay(input_path, sink, drops, overrides)
        sink.send_blueprint(blueprints.get(args.blueprint, sink.entities))
    finally:
        sink.close()
    for d in summary["damage"]:
        print(f"navscope: warning: {input_path}: skipped damaged data: {d}", file=sys.stderr)
    for s in summary["skipped"]:
        print(f"navscope: warning: topic not decoded: {s}", file=sys.stderr)
    print(f"replayed {input_path} in {time.monotonic() - t_start:.1f} s: "
          f"{len(summary['topics'])} topics, stages: {', '.join(summary['stages'])}; "
          f"{len(summary['entities'])} entities"
          + (f" -> {args.save}" if args.save else ""))
    code = 0
    if args.check:
        code = check_file(save_path, args.check)
    if args.serve and not args.headless:
        print("serving; press Ctrl-C to stop")
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    if tmp:
        tmp.cleanup()
    return code
