"""Sources of pipeline data: an MCAP recording (replay) — the live recorder feeds the same
:class:`navscope.pipeline.Block` structure.

``--drop PATTERN[@START:END]`` removes the messages of matching topics whose device time lies in
[START, END) seconds from the recording start (either end open): the standard way to create
outages on any recording.
"""

from __future__ import annotations

import re
from collections.abc import MutableMapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navscope.errors import UserError
from navscope.pipeline import Block
from recorders import cdr
from recorders.mcap_io import Damage, NotMcapError, Recording, bulk_columns, topic_matches


@dataclass(frozen=True)
class Drop:
    pattern: str
    start_s: float | None = None
    end_s: float | None = None

    @classmethod
    def parse(cls, text: str) -> Drop:
        pattern, at, window = text.partition("@")
        if not pattern.startswith("/"):
            raise UserError(f"--drop pattern must be a topic glob starting with '/', got {text!r}")
        if not at:
            return cls(pattern)
        m = re.fullmatch(r"\s*([0-9.eE+-]*)\s*:\s*([0-9.eE+-]*)\s*", window)
        if not m:
            raise UserError(f"--drop window must be START:END seconds, got {window!r}")
        try:
            start = float(m[1]) if m[1] else None
            end = float(m[2]) if m[2] else None
        except ValueError:
            raise UserError(f"--drop window must be START:END seconds, got {window!r}") from None
        if start is not None and end is not None and end <= start:
            raise UserError(f"--drop window end must be after its start: {window!r}")
        return cls(pattern, start, end)

    def mask(self, t_ns: np.ndarray, t0_ns: int) -> np.ndarray:
        """True for samples to remove."""
        t_s = (np.asarray(t_ns, np.int64) - t0_ns) / 1e9
        keep_lo = np.ones(len(t_s), bool) if self.start_s is None else t_s >= self.start_s
        keep_hi = np.ones(len(t_s), bool) if self.end_s is None else t_s < self.end_s
        return keep_lo & keep_hi


def open_recording(path: str | Path) -> Recording:
    path = Path(path)
    if not path.exists():
        raise UserError(f"no such file: {path}")
    if path.is_dir():
        raise UserError(f"{path} is a directory, not an MCAP recording")
    try:
        rec = Recording(path)
    except NotMcapError:
        raise UserError(f"{path} is not an MCAP recording (bad magic)") from None
    except OSError as exc:
        raise UserError(f"cannot read {path}: {exc.strerror or exc}") from None
    return rec


class LazyMessages(MutableMapping):
    """Message-list topics of a :class:`Block`, decoded on first access: a topic no stage reads
    (``/gps/nmea`` in a replay, say) is never decoded. Drops are applied on the raw header stamps
    before decoding, so only kept messages are decoded."""

    def __init__(self, rec: Recording, pending: dict):
        self._rec = rec
        self._pending = pending  # topic -> (TopicData, file positions kept after the drops)
        self._data: dict[str, list] = {}

    def _decode(self, topic: str) -> list:
        td, keep = self._pending.pop(topic)
        msgs, bad = [], 0
        for payload in td.payloads_at(keep):
            try:
                msgs.append(cdr.decode(td.channel.schema, payload, td.channel.schema_text))
            except Exception:  # noqa: BLE001 - a bad record is reported, not fatal
                bad += 1
        if bad:  # counted per topic, as for the fixed-layout topics
            self._rec.damage.append(Damage(0, 0, f"{bad} undecodable messages on {topic}"))
        msgs.sort(key=lambda x: x.stamp_ns)
        return msgs

    def nonempty(self, topic: str) -> bool:
        """Whether ``topic`` has messages, without decoding it (a topic whose every record is
        undecodable counts as present until it is read)."""
        if topic in self._pending:
            return len(self._pending[topic][1]) > 0
        return bool(self._data.get(topic))

    def __getitem__(self, topic: str) -> list:
        if topic not in self._data:
            if topic not in self._pending:
                raise KeyError(topic)
            self._data[topic] = self._decode(topic)
        return self._data[topic]

    def __contains__(self, topic) -> bool:
        return topic in self._data or topic in self._pending

    def __setitem__(self, topic: str, value: list) -> None:
        self._pending.pop(topic, None)
        self._data[topic] = value

    def __delitem__(self, topic: str) -> None:
        if self._pending.pop(topic, None) is None:
            del self._data[topic]

    def __iter__(self):
        return iter([*self._data, *(t for t in self._pending if t not in self._data)])

    def __len__(self) -> int:
        return len(set(self._data) | set(self._pending))


def load(rec: Recording, drops: list[Drop] = (), topics: list[str] | None = None) -> Block:
    """Every (or the chosen) topic of ``rec`` as a :class:`Block`: fixed-layout topics as numpy
    columns, the others as message lists (decoded when first read, :class:`LazyMessages`), all
    in device-time order, with drops applied."""
    raw = rec.read_raw(topics)
    columns, pending, skipped = {}, {}, set()
    for topic in list(raw):
        td = raw.pop(topic)  # a fixed-layout topic's raw bytes are freed once decoded
        kind = cdr.KIND_BY_SCHEMA.get(td.channel.schema)
        if kind is None:
            skipped.add(f"{topic} ({td.channel.schema or 'no schema'})")
            continue
        if kind.layout is not None:
            def bad(n, t=topic):
                rec.damage.append(Damage(0, 0, f"{n} undecodable messages on {t}"))

            columns[topic] = bulk_columns(td.channel, kind, td, bad)
        else:
            pending[topic] = (td.detach(), td.stamps_ns())  # not a view of the whole read
        del td
    starts = [c["stamp_ns"][0] for c in columns.values() if len(c["stamp_ns"])]
    starts += [int(st.min()) for _, st in pending.values() if st.size]
    t0 = int(min(starts)) if starts else 0
    for topic in list(columns):
        for drop in drops:
            if topic_matches(topic, drop.pattern):
                keep = ~drop.mask(columns[topic]["stamp_ns"], t0)
                columns[topic] = {k: v[keep] for k, v in columns[topic].items()}
    for topic, (td, stamps) in list(pending.items()):
        keep = np.ones(stamps.size, bool)
        for drop in drops:
            if topic_matches(topic, drop.pattern):
                keep &= ~drop.mask(stamps, t0)
        pending[topic] = (td, np.flatnonzero(keep))
    return Block(start_ns=t0, columns=columns, messages=LazyMessages(rec, pending),
                 skipped=sorted(skipped))
