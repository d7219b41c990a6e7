"""Sources of pipeline data: an MCAP recording (replay) — the live recorder feeds the same
:class:`navscope.pipeline.Block` structure.

``--drop PATTERN[@START:END]`` removes the messages of matching topics whose device time lies in
[START, END) seconds from the recording start (either end open): the standard way to create
outages on any recording.
"""

from __future__ import annotations

import re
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


def load(rec: Recording, drops: list[Drop] = (), topics: list[str] | None = None) -> Block:
    """Every (or the chosen) topic of ``rec`` as a :class:`Block`: fixed-layout topics as numpy
    columns, the others as message lists, all in device-time order, with drops applied."""
    raw = rec.read_raw(topics)
    columns, messages, skipped = {}, {}, set()
    for topic, td in raw.items():
        kind = cdr.KIND_BY_SCHEMA.get(td.channel.schema)
        if kind is None:
            skipped.add(f"{topic} ({td.channel.schema or 'no schema'})")
            continue
        if kind.layout is not None:
            columns[topic] = bulk_columns(td.channel, kind, td)
        else:
            msgs = []
            for payload in td.payloads:
                try:
                    msgs.append(cdr.decode(td.channel.schema, payload, td.channel.schema_text))
                except Exception:  # noqa: BLE001 - a bad record is reported, not fatal
                    rec.damage.append(Damage(0, 0, f"undecodable message on {topic}"))
            msgs.sort(key=lambda x: x.stamp_ns)
            messages[topic] = msgs
    starts = [c["stamp_ns"][0] for c in columns.values() if len(c["stamp_ns"])]
    starts += [v[0].stamp_ns for v in messages.values() if v]
    t0 = int(min(starts)) if starts else 0
    for drop in drops:
        for topic in list(columns):
            if topic_matches(topic, drop.pattern):
                keep = ~drop.mask(columns[topic]["stamp_ns"], t0)
                columns[topic] = {k: v[keep] for k, v in columns[topic].items()}
        for topic in list(messages):
            if topic_matches(topic, drop.pattern):
                stamps = np.array([x.stamp_ns for x in messages[topic]], np.int64)
                keep = ~drop.mask(stamps, t0)
                messages[topic] = [x for x, k in zip(messages[topic], keep, strict=True) if k]
    return Block(start_ns=t0, columns=columns, messages=messages, skipped=sorted(skipped))

