"""Importers of foreign logs into one navscope MCAP recording (``navscope import``).

One module per format (see ``docs/importers.md``):

========== ===================================================================================
format     module / topics
========== ===================================================================================
ubx        :mod:`.ubx` — u-blox UBX (+NMEA/RTCM3): /gps/fix, /gps/velocity, /gps/quality,
           /gnss/raw, /gnss/ephemeris, /gps/nmea
nmea       :mod:`.nmea` — NMEA 0183: /gps/fix, /gps/velocity, /gps/quality, /gps/nmea
rinex      :mod:`.rinex_obs` — RINEX 2/3 obs -> /gnss/raw; nav -> /gnss/ephemeris
mtmanager  :mod:`.mtmanager` — MT Manager text exports: /imu, /imu/mag, /imu/temperature, /baro
mtb        :mod:`.mtmanager` — Xsens ``.mtb`` binary logs: the same topics
csv-imu    :mod:`.csv_imu` — CSV IMU logs (header or ``--columns``, presets): /imu, /imu/mag
rtklib-pos :mod:`.rtklib_pos` — RTKLIB ``.pos`` reference: /truth/state, /truth/events
raw        :mod:`.raw` — anything else: /device/<name>/raw
========== ===================================================================================

:func:`import_sources` takes files and directories, detects formats (:mod:`.detect`) unless
``options.format`` is given, aligns times (every importer stamps UTC; RTKLIB time-tag files map
host ticks to GPST) and returns a :class:`Collected` ready to :meth:`~Collected.write`.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

from recorders.importers.base import Collected, ImporterError, ImportOptions, SourceSummary
from recorders.importers.csv_imu import PRESETS as CSV_PRESETS
from recorders.importers.csv_imu import import_csv_imu
from recorders.importers.detect import (
    RTKLIBEXPLORER_GEOID_HEIGHT_M,
    Detection,
    detect_file,
    plan_directory,
)
from recorders.importers.mtmanager import MtImporter
from recorders.importers.nmea import import_nmea
from recorders.importers.raw import import_raw
from recorders.importers.rinex_obs import import_rinex
from recorders.importers.rtklib_pos import import_pos
from recorders.importers.ubx import import_ubx

FORMATS = {
    "ubx": "u-blox UBX log (mixed NMEA/RTCM3 allowed)",
    "nmea": "NMEA 0183 log",
    "rinex": "RINEX 2/3 observation or navigation file (gzip/bzip2/zip ok)",
    "mtmanager": "Xsens MT Manager text export",
    "mtb": "Xsens .mtb binary log",
    "csv-imu": "CSV IMU log (header, --columns or --preset)",
    "rtklib-pos": "RTKLIB .pos solution (the reference, /truth/state)",
    "raw": "keep the bytes on /device/<name>/raw",
}
PRESETS = {**{k: v.description for k, v in CSV_PRESETS.items()},
           "rtklibexplorer": "rtklibexplorer/GNSS_IMU datasets: rtklib-imu CSV + .tag, .pos "
                             f"heights above MSL (geoid height {RTKLIBEXPLORER_GEOID_HEIGHT_M} m)"}

__all__ = ["FORMATS", "PRESETS", "Collected", "ImportOptions", "ImporterError", "SourceSummary",
           "detect_file", "import_sources", "plan_directory"]


def _check_readable(path: Path) -> None:
    if not path.exists():
        raise ImporterError(f"no such file or directory: {path}")
    if not os.access(path, os.R_OK):
        raise ImporterError(f"cannot read {path}: permission denied")


def import_sources(sources: list[str | Path], options: ImportOptions | None = None,
                   progress: Callable[[int, int, Path], None] | None = None) -> Collected:
    """Import files and directories into one :class:`Collected` (raises ImporterError)."""
    opts = options or ImportOptions()
    if opts.format is not None and opts.format not in FORMATS:
        raise ImporterError(f"unknown format {opts.format!r} (one of {', '.join(FORMATS)})")
    if opts.preset is not None and opts.preset not in PRESETS:
        raise ImporterError(f"unknown preset {opts.preset!r} (one of {', '.join(PRESETS)})")
    out = Collected()
    todo: list[tuple[Detection, bool]] = []  # (detection, from a directory)
    dataset_preset = opts.preset if opts.preset == "rtklibexplorer" else None
    if not sources:
        raise ImporterError("nothing to import: give files or directories")
    for src in sources:
        path = Path(src)
        _check_readable(path)
        if path.is_dir():
            plan = plan_directory(path)
            if opts.format is not None:
                todo += [(Detection(d.path, opts.format, d.preset), True) for d in plan.files]
            else:
                todo += [(d, True) for d in plan.files]
            out.notes += [f"skipped {s}" for s in plan.skipped]
            dataset_preset = dataset_preset or plan.preset
            if not plan.files:
                raise ImporterError(f"nothing to import in {path}"
                                    + (f" ({len(plan.skipped)} files skipped)"
                                       if plan.skipped else " (empty directory)"))
        else:
            if opts.format is not None:
                todo.append((Detection(path, opts.format, None, "--format"), False))
            else:
                d = detect_file(path)
                if d.format == "timetag":
                    raise ImporterError(f"{path} is an RTKLIB time-tag file: import its log "
                                        f"{path.name[:-4]} (the tag is used automatically)")
                todo.append((d, False))
    if dataset_preset == "rtklibexplorer" and opts.geoid_height_m is None:
        opts = _with(opts, geoid_height_m=RTKLIBEXPLORER_GEOID_HEIGHT_M)
        out.notes.append(f"preset rtklibexplorer: .pos heights above MSL, geoid height "
                         f"{RTKLIBEXPLORER_GEOID_HEIGHT_M} m")
    mt = MtImporter(out, opts)
    exports = [d.path for d, _ in todo if d.format == "mtmanager"]
    order = sorted(range(len(todo)), key=lambda i: todo[i][0].format == "raw")  # raw last
    for k, i in enumerate(order):
        det, in_dir = todo[i]
        if progress is not None:
            progress(k, len(todo), det.path)
        out.begin(det.path, det.format)
        try:
            _import_one(det, out, opts, mt, exports)
        except ImporterError as exc:
            if not in_dir:
                raise
            out.note(f"{det.path.name}: not imported: {exc}")
        except (OSError, UnicodeDecodeError) as exc:
            if not in_dir:
                raise ImporterError(f"cannot read {det.path}: {exc}") from None
            out.note(f"{det.path.name}: not imported: {exc}")
    if progress is not None:
        progress(len(todo), len(todo), Path(""))
    if out.total() == 0:
        raise ImporterError("nothing imported: " + "; ".join(out.notes[-3:] or ["no data"]))
    return out


def _with(opts: ImportOptions, **changes) -> ImportOptions:
    from dataclasses import replace

    return replace(opts, **changes)


def _import_one(det: Detection, out: Collected, opts: ImportOptions, mt: MtImporter,
                exports: list[Path]) -> None:
    fmt, path = det.format, det.path
    if fmt == "ubx":
        import_ubx(path, out, opts)
    elif fmt == "nmea":
        import_nmea(path, out, opts)
    elif fmt == "rinex":
        import_rinex(path, out, opts)
    elif fmt == "mtmanager":
        mt.export(path, exports)
    elif fmt == "mtb":
        mt.mtb(path)
    elif fmt == "csv-imu":
        preset = opts.preset if opts.preset in CSV_PRESETS else det.preset
        import_csv_imu(path, out, opts, preset=None if opts.columns else preset)
    elif fmt == "rtklib-pos":
        import_pos(path, out, opts)
    if fmt != "raw" and not out.sources[-1].counts:
        span = out.time_range_ns()
        import_raw(path, out, opts, f"{fmt}: nothing navscope stores was decoded",
                   start_ns=span[0] if span else None)
        return
    if fmt == "raw":
        span = out.time_range_ns()
        import_raw(path, out, opts, det.reason or "kept as raw bytes",
                   start_ns=span[0] if span else None)
        return
    if opts.keep_raw:
        span = out.time_range_ns()
        import_raw(path, out, opts, "--keep-raw", start_ns=span[0] if span else None)
