"""The pipeline shared by replay and live mode: sources -> stages -> sink.

A :class:`Block` holds the data of a time window (the whole recording in replay, a short window
live): fixed-layout topics as numpy columns, the others as message lists, plus ``products`` that
earlier stages hand to later ones (e.g. the attitude filter's heading for the PNS).

A stage is a small object (the *stage interface*):

* ``name``: its settings section (``--set <name>.key=value``) and the prefix of its events;
* ``Settings``: a dataclass of its tunable settings (every one documented, ``enabled`` included);
* ``wants(block) -> bool``: whether its inputs are present;
* ``process(block, sink)``: consume one block, log outputs with ``sink`` (columnar), and put
  results other stages need into ``block.products``. Called once per block, in time order; a
  stage keeps whatever state it needs between blocks;
* ``finish(sink)``: after the last block (summary metrics);
* ``uses`` (optional): ``{section: Settings class}`` of other stages whose settings it shares;
  they are built from the same overrides and passed to its constructor by section name;
* ``after``: names of the stages whose products (or ENU origin) it reads, or a method
  ``after_for(block)`` giving those it needs for that block; with ``workers > 1`` a stage
  starts once those of them that come earlier in the pipeline are done, and stages with no
  dependency between them run on parallel threads (the compiled kernels release the GIL).
  Outputs do not depend on ``workers``: every stage sees the same inputs, and the ``/events``
  lines are ordered by (time, stage, call) whatever the thread timing.

Stages never read ``/truth/*`` topics except the ones that score against truth (``truth`` stage,
metrics), and never read simulator settings.
"""

from __future__ import annotations

import dataclasses
import os
import threading
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from navscope import config
from navscope.errors import UserError
from navscope.memory import release_free_memory


@dataclass
class Block:
    start_ns: int  # device time of the recording start (drop windows and scoring refer to it)
    columns: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    messages: dict[str, list] = field(default_factory=dict)
    products: dict[str, Any] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)

    def has(self, topic: str) -> bool:
        if topic in self.columns:
            return len(self.columns[topic]["stamp_ns"]) > 0
        nonempty = getattr(self.messages, "nonempty", None)  # lazily decoded replay topics
        return nonempty(topic) if nonempty else bool(self.messages.get(topic))

    def topics(self) -> list[str]:
        return sorted(t for t in set(self.columns) | set(self.messages) if self.has(t))


class Events:
    """Buffered ``/events`` lines (TextLog), sent in one column at the end.

    Lines are ordered by time, then by the stage that added them (its place in the pipeline,
    ``process`` before ``finish``), then by call order, so that the order is the same when
    stages run on parallel threads (:meth:`Pipeline.run` sets the adding stage per thread)."""

    def __init__(self):
        self._rows: list[tuple[int, tuple[int, int], int, str, str]] = []
        self._lock = threading.Lock()
        self._local = threading.local()

    def set_stage(self, phase: int, index: int) -> None:
        """The stage adding lines from this thread: ``phase`` 0 = process, 1 = finish."""
        self._local.key = (phase, index)

    def add(self, t_ns: int, text: str, level: str = "INFO") -> None:
        key = getattr(self._local, "key", (0, -1))
        with self._lock:
            self._rows.append((int(t_ns), key, len(self._rows), text, level))

    def merge(self, other: Events, index_of: dict[int, int]) -> None:
        """Take the unsent lines of ``other`` (another pipeline's), their stage indices mapped
        to this pipeline's by ``index_of``."""
        with self._lock:
            for t, (phase, index), _n, text, level in other._rows:
                self._rows.append((t, (phase, index_of.get(index, index)), len(self._rows), text,
                                   level))
        other._rows = []

    def flush(self, sink) -> None:
        if self._rows:
            rows = sorted(self._rows, key=lambda r: r[:3])
            sink.text("/events", np.array([r[0] for r in rows], np.int64), [r[3] for r in rows],
                      [r[4] for r in rows])
        self._rows = []


def settings_sections(stage_classes) -> set[str]:
    """The settings sections stages read: their own and those they share (``uses``)."""
    return {c.name for c in stage_classes} | {n for c in stage_classes
                                              for n in getattr(c, "uses", {})}


class Pipeline:
    """Builds the stages with their settings and runs blocks through them."""

    def __init__(self, stage_classes: list[type], overrides: dict[str, dict]):
        config.check_sections(overrides, settings_sections(stage_classes))
        self.stages = []
        for cls in stage_classes:
            settings = config.build(cls.Settings, cls.name, overrides.get(cls.name, {}))
            if getattr(settings, "enabled", True):
                shared = {n: config.build(scls, n, overrides.get(n, {}))
                          for n, scls in getattr(cls, "uses", {}).items()}
                self.stages.append(cls(settings, **shared))
        self.events = Events()
        self.ran: list[str] = []

    def run(self, blocks, sink, workers: int = 1, flush_events: bool = True) -> None:
        """Every block through the stages, then ``finish``; ``workers > 1`` runs independent
        stages of a block on that many threads (see the module docstring). ``flush_events``
        False keeps the ``/events`` lines for another pipeline (:meth:`Events.merge`)."""
        for block in blocks:
            block.products["events"] = self.events
            if workers > 1:
                self._run_parallel(block, sink, workers)
            else:
                for index in range(len(self.stages)):
                    self._process(index, block, sink)
        order = {stage.name: i for i, stage in enumerate(self.stages)}
        self.ran.sort(key=order.__getitem__)
        for index, stage in enumerate(self.stages):
            if stage.name in self.ran:
                self.events.set_stage(1, index)
                stage.finish(sink)
        self.events.set_stage(0, -1)
        if flush_events:
            self.events.flush(sink)

    def _process(self, index: int, block: Block, sink) -> None:
        stage = self.stages[index]
        self.events.set_stage(0, index)
        if stage.wants(block):
            stage.process(block, sink)
            if stage.name not in self.ran:
                self.ran.append(stage.name)
            release_free_memory()

    def dependencies(self, block: Block) -> list[set[int]]:
        """Per stage, the indices of the earlier stages it waits for on ``block``."""
        index = {stage.name: i for i, stage in enumerate(self.stages)}
        deps = []
        for i, stage in enumerate(self.stages):
            after_for = getattr(stage, "after_for", None)
            names = after_for(block) if after_for else getattr(stage, "after", ())
            deps.append({index[n] for n in names if index.get(n, i) < i})
        return deps

    def _run_parallel(self, block: Block, sink, workers: int) -> None:
        deps, done, running = self.dependencies(block), set(), {}
        # the stages most others wait for first (the attitude filter feeds every navigator)
        waiting = [sum(i in _closure(deps, j) for j in range(len(deps))) for i in range(len(deps))]
        pending = sorted(range(len(self.stages)), key=lambda i: (-waiting[i], i))
        with ThreadPoolExecutor(workers, thread_name_prefix="navscope-stage") as pool:
            while pending or running:
                for i in [i for i in pending if deps[i] <= done][:workers - len(running)]:
                    pending.remove(i)
                    running[pool.submit(self._process, i, block, sink)] = i
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for future in finished:
                    done.add(running.pop(future))
                    if future.exception() is not None:
                        pending.clear()  # let the running stages end, then raise
                for future in finished:
                    if future.exception() is not None:
                        wait(running)
                        raise future.exception()


def default_workers() -> int:
    """Threads for independent stages of a whole recording: ``NAVSCOPE_WORKERS``, else up to
    2 (the cores of the machine in DESIGN.md); 1 runs the stages one after the other (the
    outputs are the same)."""
    value = os.environ.get("NAVSCOPE_WORKERS", "")
    if value:
        if not value.isdigit() or int(value) < 1:
            raise UserError(f"NAVSCOPE_WORKERS={value!r}: give a positive integer")
        return int(value)
    return max(1, min(2, os.cpu_count() or 1))


def _closure(deps: list[set[int]], i: int) -> set[int]:
    """Every stage that stage ``i`` waits for, directly or not."""
    seen, todo = set(), list(deps[i])
    while todo:
        j = todo.pop()
        if j not in seen:
            seen.add(j)
            todo.extend(deps[j])
    return seen


def settings_doc(stage_classes: list[type]) -> str:
    """Markdown table of every section and key (used to write docs/configuration.md)."""
    lines = []
    for cls in stage_classes:
        lines.append(f"\n## `[{cls.name}]`\n\n{(cls.__doc__ or '').strip().splitlines()[0]}\n")
        lines.append("| key | default | meaning |\n|---|---|---|")
        for f in dataclasses.fields(cls.Settings):
            default = getattr(cls.Settings(), f.name)
            lines.append(f"| `{f.name}` | `{default!r}` | {f.metadata.get('doc', '')} |")
    return "\n".join(lines) + "\n"


def require(condition: bool, message: str) -> None:
    if not condition:
        raise UserError(message)
