"""RTKLIB time-tag files (``<log>.tag``, written by str2str/strsvr/rtkrcv with ``-t``/time tags).

Layout (little-endian): a 60-byte text header (``TIMETAG RTKLIB <version>``), ``uint32``
host tick at the start (ms), ``uint32`` start time (seconds, ``time_t`` in **GPST**) and a
``double`` fraction of second; then pairs ``(uint32 tick_ms, uint32 file_pos)``: at ``tick_ms``
milliseconds after the start the log file held ``file_pos`` bytes. The bytes between two
consecutive positions were therefore received by the host between the two ticks.

Line endings: the tag counts the bytes the logger wrote. A text log whose CR/LF line ends were
later turned into LF (e.g. by git) is shorter than the tag's last position by one byte per line;
:func:`original_offsets` detects this and maps positions back.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recorders.importers.base import ImporterError, gpst_unix_ns_to_utc_ns

MAGIC = b"TIMETAG RTKLIB"
HEADER_BYTES = 60 + 4 + 4 + 8


@dataclass
class TimeTag:
    """A parsed time-tag file: ``start_gpst_unix_ns`` (GPST as Unix-style ns) and, per entry,
    ``tick_ms`` (host ms since the start) and ``file_pos`` (bytes in the log at that tick)."""

    path: Path
    version: str
    start_gpst_unix_ns: int
    tick_ms: np.ndarray
    file_pos: np.ndarray

    @property
    def start_utc_ns(self) -> int:
        return gpst_unix_ns_to_utc_ns(self.start_gpst_unix_ns)

    def tick_utc_ns(self, tick_ms) -> np.ndarray:
        """UTC ns of host ticks (ms since the start)."""
        g = self.start_gpst_unix_ns + np.round(np.asarray(tick_ms, np.float64) * 1e6).astype(
            np.int64)
        return gpst_unix_ns_to_utc_ns(g)

    def receive_interval_ms(self, end_pos) -> tuple[np.ndarray, np.ndarray]:
        """Host tick interval (lo, hi] in which the byte ending at each position of ``end_pos``
        (exclusive end offset, tag byte numbering) was received; NaN past the last entry."""
        end_pos = np.asarray(end_pos, np.int64)
        k = np.searchsorted(self.file_pos, end_pos, side="left")
        n = len(self.file_pos)
        hi = np.where(k < n, self.tick_ms[np.minimum(k, n - 1)], np.nan).astype(np.float64)
        lo = np.where(k > 0, self.tick_ms[np.maximum(k - 1, 0)], 0.0).astype(np.float64)
        return lo, hi


def read_timetag(path: str | Path) -> TimeTag:
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ImporterError(f"cannot read {path}: {exc.strerror or exc}") from None
    if not data.startswith(MAGIC) or len(data) < HEADER_BYTES:
        raise ImporterError(f"{path}: not an RTKLIB time-tag file")
    version = data[15:60].split(b"\0", 1)[0].decode("ascii", "replace").strip()
    _tick0, t_s, frac_s = struct.unpack_from("<IId", data, 60)
    body = data[HEADER_BYTES:]
    body = body[: len(body) // 8 * 8]
    pairs = np.frombuffer(body, "<u4").reshape(-1, 2).astype(np.int64)
    start = int(t_s) * 1_000_000_000 + round(frac_s * 1e9)
    return TimeTag(path, version, start, pairs[:, 0], pairs[:, 1])


def original_offsets(data: bytes, tag: TimeTag) -> tuple[np.ndarray, bool]:
    """Exclusive end offsets (tag numbering) of every LF-terminated line of ``data``, and
    whether CR/LF line ends had been converted to LF after logging (see module docstring)."""
    nl = np.flatnonzero(np.frombuffer(data, np.uint8) == 0x0A)
    ends = nl + 1
    if not len(tag.file_pos) or not len(nl):
        return ends, False
    excess = int(tag.file_pos[-1]) - len(data)
    has_cr = data.count(b"\r\n") > len(nl) // 2
    converted = (not has_cr) and abs(excess - len(nl)) <= 2
    if converted:
        ends = ends + np.arange(1, len(nl) + 1)
    return ends, converted


def tagged_path(path: Path) -> Path | None:
    """The time-tag file of a log, if it exists (``<name>.tag``)."""
    tag = path.with_name(path.name + ".tag")
    return tag if tag.is_file() else None
