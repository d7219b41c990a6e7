"""``navscope import SOURCE... -o OUT.mcap``: foreign logs (UBX, NMEA, RINEX, MT Manager, .mtb,
CSV IMU, RTKLIB .pos) into one recording on a UTC time base; a directory is detected and
combined. Formats, presets and time alignment: docs/importers.md."""

from __future__ import annotations

import datetime as dt
import sys
import time
from pathlib import Path

from navscope.errors import UserError
from navscope.progress import Progress
from recorders.importers import FORMATS, PRESETS, ImporterError, ImportOptions, import_sources


def register(sub) -> None:
    p = sub.add_parser("import", help="import foreign logs (UBX, NMEA, RINEX, MT Manager, CSV "
                                      "IMU, RTKLIB .pos) into one MCAP recording")
    p.add_argument("sources", nargs="+", metavar="SOURCE", help="files or directories")
    p.add_argument("-o", "--output", required=True, metavar="OUT.mcap")
    p.add_argument("--format", metavar="NAME",
                   help="read every file as NAME: " + ", ".join(FORMATS))
    p.add_argument("--preset", metavar="NAME", help="layout preset: " + ", ".join(PRESETS))
    p.add_argument("--columns", metavar="SPEC",
                   help="CSV column mapping for header-less files, e.g. "
                        "ax:g,ay:g,az:g,gx:deg/s,gy:deg/s,gz:deg/s,t:ms")
    p.add_argument("--geoid-height", type=float, metavar="M",
                   help="geoid height N (m) of .pos files with heights above MSL: "
                        "ellipsoidal = value + N (rtklibexplorer preset: -21.387)")
    p.add_argument("--start", metavar="UTC",
                   help="UTC start (ISO 8601) for sources with only relative time")
    p.add_argument("--date", metavar="YYYY-MM-DD", help="UTC date of NMEA logs without RMC/ZDA")
    p.add_argument("--keep-raw", action="store_true",
                   help="also keep every decoded file's bytes on /device/<name>/raw")
    p.add_argument("--force", action="store_true", help="overwrite an existing output")
    p.set_defaults(func=run)


def _parse_start(text: str | None) -> int | None:
    if text is None:
        return None
    try:
        t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise UserError(f"--start must be an ISO 8601 UTC time, got {text!r}") from None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return round(t.timestamp() * 1e6) * 1000


def _parse_date(text: str | None) -> dt.date | None:
    if text is None:
        return None
    try:
        return dt.date.fromisoformat(text)
    except ValueError:
        raise UserError(f"--date must be YYYY-MM-DD, got {text!r}") from None


def _utc(ns: int) -> str:
    return dt.datetime.fromtimestamp(ns / 1e9, dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]


def summary_lines(collected, out_path: Path) -> list[str]:
    """The end-of-import table: per topic count, first/last UTC, sources."""
    lines = []
    for note in collected.notes:
        lines.append(f"  note: {note}")
    counts = collected.counts()
    sources = collected.topic_sources()
    lines.append(f"{'topic':<26} {'count':>8}  {'first (UTC)':<23}  {'last (UTC)':<23}  source")
    for topic, n in counts.items():
        lo, hi = collected.time_range_ns(topic)
        src = ", ".join(p.name for p in sources[topic])
        lines.append(f"{topic:<26} {n:>8}  {_utc(lo):<23}  {_utc(hi):<23}  {src}")
    lo, hi = collected.time_range_ns()
    lines.append(f"{sum(counts.values())} messages, {len(counts)} topics, "
                 f"{(hi - lo) / 1e9:.1f} s -> {out_path}")
    return lines


def run(args) -> int:
    t0 = time.monotonic()
    out_path = Path(args.output)
    if out_path.exists() and not args.force:
        raise UserError(f"{out_path} exists (use --force to overwrite)")
    if out_path.is_dir():
        raise UserError(f"{out_path} is a directory")
    if not out_path.parent.exists():
        raise UserError(f"output directory does not exist: {out_path.parent}")
    opts = ImportOptions(format=args.format, preset=args.preset, columns=args.columns,
                         geoid_height_m=args.geoid_height, start_utc_ns=_parse_start(args.start),
                         date=_parse_date(args.date), keep_raw=args.keep_raw)
    bar = Progress("import")

    def progress(done: int, total: int, path: Path) -> None:
        bar.total = total
        bar.update(done, path.name)

    try:
        collected = import_sources(args.sources, opts, progress)
        bar.done()
        collected.write(out_path, overwrite=args.force)
    except ImporterError as exc:
        raise UserError(str(exc)) from None
    except OSError as exc:
        raise UserError(f"cannot write {out_path}: {exc.strerror or exc}") from None
    print("\n".join(summary_lines(collected, out_path)))
    print(f"imported {len(collected.sources)} files in {time.monotonic() - t0:.1f} s",
          file=sys.stderr)
    return 0
