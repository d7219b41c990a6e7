"""A minimal progress line on stderr (only when stderr is a terminal)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, label: str, total: int | None = None, stream=None):
        self.label, self.total = label, total
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty()
        self.t0 = time.monotonic()

    def update(self, done: int, note: str = "") -> None:
        if not self.enabled:
            return
        if self.total:
            frac = min(1.0, done / self.total)
            bar = "#" * int(30 * frac)
            text = f"\r{self.label} [{bar:<30}] {100 * frac:5.1f}% {note}"
        else:
            text = f"\r{self.label} {done} {note}"
        self.stream.write(text[:120])
        self.stream.flush()

    def done(self, note: str = "") -> None:
        if self.enabled:
            self.stream.write(f"\r{self.label} done in {time.monotonic() - self.t0:.1f} s {note}"
                              .ljust(80) + "\n")
