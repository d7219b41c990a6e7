"""What every importer shares: options, the collector of imported messages, time helpers.

An importer reads one foreign file and adds typed messages (``recorders.messages``) per topic to
a :class:`Collected`; :meth:`Collected.write` sorts every topic on device time (``stamp_ns``,
UTC ns) and writes one MCAP file. ``log_time`` is the host receive time when the source says it
(RTKLIB time-tag files), else the device stamp.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from estimators.gnss.time import GPS_EPOCH_UNIX_NS, NS_PER_S, leap_seconds_at_gps_ns
from recorders import cdr
from recorders.mcap_io import RecordingWriter


class ImporterError(ValueError):
    """A source cannot be imported (unreadable, wrong format, bad option): one-line message."""


@dataclass
class ImportOptions:
    """Options of ``navscope import`` (all optional).

    ``format``: force one format for every file (see :data:`recorders.importers.FORMATS`).
    ``preset``: a named layout (CSV IMU layouts, ``rtklibexplorer`` dataset conventions).
    ``columns``: CSV column mapping for header-less files, e.g.
    ``"ax:g,ay:g,az:g,gx:deg/s,gy:deg/s,gz:deg/s,t:ms"`` (see :mod:`recorders.importers.csv_imu`).
    ``geoid_height_m``: geoid height N (m above the WGS-84 ellipsoid) of RTKLIB ``.pos`` files
    whose heights are above mean sea level: ellipsoidal = value + N (None = heights are already
    ellipsoidal, RTKLIB's default, unless a preset says otherwise).
    ``start_utc_ns``: UTC start (ns) for sources with only relative time (CSV without a time-tag
    file, MT Manager exports without UTC); default the Unix epoch.
    ``date``: UTC date for NMEA logs without RMC/ZDA.
    ``keep_raw``: also store every decoded file's bytes on ``/device/<name>/raw``.
    """

    format: str | None = None
    preset: str | None = None
    columns: str | None = None
    geoid_height_m: float | None = None
    start_utc_ns: int | None = None
    date: object | None = None
    keep_raw: bool = False


@dataclass
class _Topic:
    cls: type
    messages: list = field(default_factory=list)
    columns: list[dict] = field(default_factory=list)
    log_ns: list = field(default_factory=list)  # host receive time per message
    log_cols: list = field(default_factory=list)  # host receive times per column block
    sources: set = field(default_factory=set)


@dataclass
class SourceSummary:
    """One imported file: its format, what it gave and notes (one line each)."""

    path: Path
    format: str
    counts: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


class Collected:
    """Messages of an import, per topic, plus one-line notes (what was skipped and why)."""

    def __init__(self):
        self._topics: dict[str, _Topic] = {}
        self.notes: list[str] = []
        self.sources: list[SourceSummary] = []
        self._current: SourceSummary | None = None

    # ---- per source
    def begin(self, path: Path, fmt: str) -> SourceSummary:
        self._current = SourceSummary(Path(path), fmt)
        self.sources.append(self._current)
        return self._current

    def note(self, text: str) -> None:
        """A one-line remark about the current source (shown by the CLI)."""
        if self._current is not None:
            self._current.notes.append(text)
        self.notes.append(text)

    def _topic(self, topic: str, cls: type) -> _Topic:
        t = self._topics.get(topic)
        if t is None:
            t = self._topics[topic] = _Topic(cls)
        elif t.cls is not cls:
            raise ImporterError(f"topic {topic} would mix {t.cls.__name__} and {cls.__name__}")
        if self._current is not None:
            t.sources.add(self._current.path)
        return t

    def _count(self, topic: str, n: int) -> None:
        if self._current is not None and n:
            self._current.counts[topic] = self._current.counts.get(topic, 0) + n

    def add(self, topic: str, msgs: list, log_ns: list[int] | None = None) -> None:
        """Messages of one type; ``log_ns`` host receive times (default: the stamps)."""
        if not msgs:
            return
        t = self._topic(topic, type(msgs[0]))
        t.messages.extend(msgs)
        t.log_ns.extend(log_ns if log_ns is not None else [m.stamp_ns for m in msgs])
        self._count(topic, len(msgs))

    def add_columns(self, topic: str, cls: type, cols: dict, log_ns=None) -> None:
        """A block of fixed-layout columns (``stamp_ns`` + the fields of ``cls``)."""
        n = len(cols["stamp_ns"])
        if not n:
            return
        t = self._topic(topic, cls)
        t.columns.append(cols)
        t.log_cols.append(np.asarray(cols["stamp_ns"] if log_ns is None else log_ns, np.int64))
        self._count(topic, n)

    # ---- results
    def counts(self) -> dict[str, int]:
        return {k: len(t.messages) + sum(len(c["stamp_ns"]) for c in t.columns)
                for k, t in sorted(self._topics.items())}

    def total(self) -> int:
        return sum(self.counts().values())

    def time_range_ns(self, topic: str | None = None) -> tuple[int, int] | None:
        lo, hi = None, None
        for name, t in self._topics.items():
            if topic is not None and name != topic:
                continue
            stamps = [np.asarray(c["stamp_ns"], np.int64) for c in t.columns]
            if t.messages:
                stamps.append(np.array([m.stamp_ns for m in t.messages], np.int64))
            for s in stamps:
                if len(s):
                    lo = int(s.min()) if lo is None else min(lo, int(s.min()))
                    hi = int(s.max()) if hi is None else max(hi, int(s.max()))
        return None if lo is None else (lo, hi)

    def topic_sources(self) -> dict[str, list[Path]]:
        return {k: sorted(t.sources) for k, t in self._topics.items()}

    def columns(self, topic: str) -> dict | None:
        """All data of a fixed-layout topic as one column dict sorted on stamp (for tests/CLI)."""
        t = self._topics.get(topic)
        if t is None:
            return None
        cols, _ = _merge(t)
        return cols

    def messages(self, topic: str) -> list:
        t = self._topics.get(topic)
        if t is None:
            return []
        if t.columns:
            return cdr.columns_to_messages(t.cls, _merge(t)[0])
        return [t.messages[i] for i in _stable_order(t.messages)]

    def write(self, path: str | os.PathLike, overwrite: bool = False) -> dict[str, int]:
        """Write everything to one MCAP file (atomically: a temporary file renamed at the end,
        so a failed import never leaves a half-written or clobbered output)."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise ImporterError(f"{path} exists (use --force to overwrite)")
        tmp = path.with_name(f".{path.name}.part")
        tmp.unlink(missing_ok=True)
        try:
            with RecordingWriter(tmp, overwrite=True, flush_interval_s=None) as writer:
                for topic, t in sorted(self._topics.items()):
                    kind = cdr.KINDS[t.cls]
                    if kind.layout is not None:
                        cols, log = _merge(t)
                        writer.write_columns(topic, t.cls, cols, log_time_ns=log)
                    else:
                        for i in _stable_order(t.messages):
                            writer.write(topic, t.messages[i], log_time_ns=int(t.log_ns[i]))
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return self.counts()


def _stable_order(msgs: list) -> np.ndarray:
    return np.argsort(np.array([m.stamp_ns for m in msgs], np.int64), kind="stable")


def _merge(t: _Topic) -> tuple[dict, np.ndarray]:
    blocks = list(t.columns)
    logs = list(t.log_cols)
    if t.messages:
        blocks.append(cdr.messages_to_columns(t.messages))
        logs.append(np.asarray(t.log_ns, np.int64))
    keys = blocks[0].keys()
    cols = {k: np.concatenate([np.asarray(b[k]) for b in blocks]) for k in keys}
    log = np.concatenate(logs)
    order = np.argsort(cols["stamp_ns"], kind="stable")
    return {k: v[order] for k, v in cols.items()}, log[order]


# ---------------------------------------------------------------------------------- time helpers

def gpst_unix_ns_to_utc_ns(gpst_unix_ns):
    """UTC ns of a GPS time written as "Unix-style" nanoseconds (RTKLIB ``gtime_t`` in GPST:
    seconds since 1970-01-01 counted on the GPS scale), with the leap-second table."""
    g = np.asarray(gpst_unix_ns, np.int64)
    out = g - np.asarray(leap_seconds_at_gps_ns(g - GPS_EPOCH_UNIX_NS), np.int64) * NS_PER_S
    return int(out) if np.ndim(out) == 0 else out


def utc_ns_to_gpst_unix_ns(utc_ns):
    """Inverse of :func:`gpst_unix_ns_to_utc_ns`."""
    from estimators.gnss.time import leap_seconds_at_utc_ns

    u = np.asarray(utc_ns, np.int64)
    out = u + np.asarray(leap_seconds_at_utc_ns(u), np.int64) * NS_PER_S
    return int(out) if np.ndim(out) == 0 else out


_SAFE = re.compile(r"[^A-Za-z0-9_]+")


def device_name(path: Path) -> str:
    """A topic-safe device name from a file name (``gnss_1730.ubx`` -> ``gnss_1730``)."""
    name = Path(path).name
    for suffix in (".gz", ".bz2", ".zip"):
        if name.lower().endswith(suffix):
            name = name[: -len(suffix)]
    stem = name.rsplit(".", 1)[0] if "." in name else name
    return _SAFE.sub("_", stem).strip("_").lower() or "device"
