"""MCAP recording I/O: a crash-safe writer and a reader that recovers damaged files.

Writer (built on ``mcap.writer.Writer``): zstd, small chunks (128 KiB), periodic flushes, and the
schema and channel records **repeated at the start of every chunk**, so that losing any chunk —
the first included — never loses the interpretation of the rest.

Reader: uses the file's summary when it is intact (fast path); otherwise scans the data section
record by record, decompresses what it can (partially, up to the damage, inside a broken chunk),
resynchronises on the next valid chunk after garbage, and lists every damaged region in
``Recording.damage``. Messages are returned per topic, in device-time (``header.stamp``) order,
either as dataclasses or — for fixed-layout types — as numpy columns decoded in bulk.

Speed (DESIGN.md "Speed"): the records inside decompressed chunks are walked by numba-compiled
loops (a Python loop costs ~1 µs per record, 1.2 M records per hour of pocket-walk). The scan
that finds the definitions also counts every channel's messages and payload bytes, so
:meth:`Recording.read_raw` gathers the payloads of each topic into one exactly sized buffer
(:class:`TopicData`: no per-message objects). Mapped file pages are dropped from memory once read.
"""

from __future__ import annotations

import mmap
import os
import re
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zstandard
from mcap.writer import CompressionType, Writer

from recorders import cdr

MAGIC = b"\x89MCAP0\r\n"
_ZSTD = zstandard.ZstdDecompressor()
OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 0x02, 0x03, 0x04, 0x05, \
    0x06, 0x0F
_KNOWN_OPS = set(range(0x01, 0x10))
_COMPRESSIONS = {b"", b"zstd", b"lz4"}


class NotMcapError(ValueError):
    """The file is not an MCAP recording (wrong magic)."""


# ----------------------------------------------------------------------------------- writing

class RecordingWriter:
    """Write navscope messages to an MCAP file.

    ``flush_interval_s`` bounds the data lost on a crash (host wall time between flushes);
    ``fsync`` also forces the flushed bytes to disk (power loss). An existing file is refused
    unless ``overwrite``.
    """

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False,
                 chunk_bytes: int = 128 * 1024, flush_interval_s: float | None = 0.5,
                 fsync: bool = False, profile: str = "ros2"):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} exists (use --force to overwrite)")
        self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file, compression=CompressionType.ZSTD, chunk_size=chunk_bytes)
        self._writer.start(profile=profile, library="navscope")
        self._builder = self._writer._Writer__chunk_builder  # to repeat definitions per chunk
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, cdr.MessageKind, str]] = {}
        self._defs: list = []  # (kind, record) in registration order
        self._flush_interval_s = flush_interval_s
        self._fsync = fsync
        self._last_flush = time.monotonic()
        self._sequence = 0
        self.messages_written = 0

    def _channel(self, topic: str, cls: type, frame_id: str | None):
        entry = self._channels.get(topic)
        if entry is not None:
            return entry
        kind = cdr.KINDS[cls]
        if kind.schema not in self._schemas:
            text = cdr.definition(kind.schema).encode()
            self._schemas[kind.schema] = self._writer.register_schema(kind.schema, "ros2msg", text)
        channel_id = self._writer.register_channel(topic, "cdr", self._schemas[kind.schema])
        entry = (channel_id, kind, frame_id or kind.frame_id)
        self._channels[topic] = entry
        return entry

    def _repeat_definitions(self):
        """Start of a new chunk: write every schema and channel into it again."""
        from mcap.records import Channel, Schema

        if self._builder.count or not self._channels:
            return
        for name, sid in self._schemas.items():
            self._builder.add_schema(Schema(id=sid, name=name, encoding="ros2msg",
                                            data=cdr.definition(name).encode()))
        for topic, (cid, kind, _) in self._channels.items():
            self._builder.add_channel(Channel(id=cid, topic=topic, message_encoding="cdr",
                                              schema_id=self._schemas[kind.schema], metadata={}))

    def _add(self, channel_id: int, log_time_ns: int, publish_ns: int, data: bytes):
        self._repeat_definitions()
        self._writer.add_message(channel_id, log_time=int(log_time_ns), data=data,
                                 publish_time=int(publish_ns), sequence=self._sequence)
        self._sequence += 1
        self.messages_written += 1

    def write(self, topic: str, msg, log_time_ns: int | None = None,
              frame_id: str | None = None) -> None:
        """One message; ``log_time_ns`` = host receive time (defaults to the device stamp)."""
        channel_id, _, fid = self._channel(topic, type(msg), frame_id)
        data = cdr.encode(msg, fid)
        self._add(channel_id, msg.stamp_ns if log_time_ns is None else log_time_ns,
                  msg.stamp_ns, data)
        self._maybe_flush()

    def write_columns(self, topic: str, cls: type, cols: dict, log_time_ns=None,
                      frame_id: str | None = None) -> None:
        """Many fixed-layout messages at once (bulk CDR encoding)."""
        channel_id, _, fid = self._channel(topic, cls, frame_id)
        stamps = np.asarray(cols["stamp_ns"], np.int64)
        logs = stamps if log_time_ns is None else np.asarray(log_time_ns, np.int64)
        for data, stamp, log in zip(cdr.encode_columns(cls, cols, fid), stamps.tolist(),
                                    logs.tolist(), strict=True):
            self._add(channel_id, log, stamp, data)
        self._maybe_flush()

    def _maybe_flush(self):
        if self._flush_interval_s is None:
            return
        now = time.monotonic()
        if now - self._last_flush >= self._flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """End the current chunk and push it to the OS (and the disk with ``fsync``)."""
        self._writer.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._file.closed:
            return
        self._writer.finish()
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------------- reading

@dataclass
class Damage:
    """A region of the file that could not be read, and why."""

    offset: int
    length: int
    reason: str

    def __str__(self):
        return f"bytes {self.offset}-{self.offset + self.length}: {self.reason}"


@dataclass
class ChannelInfo:
    id: int
    topic: str
    schema: str
    schema_text: str
    encoding: str


@dataclass
class _Chunk:
    offset: int  # of the record
    data_offset: int
    data_len: int
    compression: str
    uncompressed_size: int
    crc: int
    start_ns: int
    end_ns: int
    crc_ok: bool = False  # the CRC was checked once: later decompressions skip it


class TopicData:
    """Raw messages of one topic in file order: the CDR payloads concatenated in ``blob``
    (uint8), their ``sizes`` (bytes) and log times ``log_ns`` (int64 ns). ``payloads`` gives
    them as a list of ``bytes`` (made on first use)."""

    def __init__(self, channel: ChannelInfo, blob=None, sizes=None, log_ns=None):
        self.channel = channel
        self.blob = np.zeros(0, np.uint8) if blob is None else blob
        self.sizes = np.zeros(0, np.int64) if sizes is None else sizes
        self.log_ns = np.zeros(0, np.int64) if log_ns is None else log_ns
        self._payloads = None

    def __len__(self) -> int:
        return len(self.sizes)

    def detach(self) -> TopicData:
        """Own copies of the arrays (those of :meth:`Recording.read_raw` are views of one
        buffer shared by every topic read together: keeping a view keeps it all)."""
        self.blob, self.sizes, self.log_ns = self.blob.copy(), self.sizes.copy(), \
            self.log_ns.copy()
        return self

    @property
    def payloads(self) -> list[bytes]:
        if self._payloads is None:
            self._payloads = self.payloads_at(np.arange(len(self.sizes)))
        return self._payloads

    def payloads_at(self, index) -> list[bytes]:
        """The payloads of the messages at ``index`` (positions in file order) as bytes."""
        ends = np.cumsum(self.sizes)
        starts = (ends - self.sizes)[index].tolist()
        ends = ends[index].tolist()
        raw = self.blob.tobytes() if len(index) else b""
        return [raw[a:b] for a, b in zip(starts, ends, strict=True)]

    def stamps_ns(self) -> np.ndarray:
        """Device time (``header.stamp``, ns) of every payload, as :func:`cdr.stamp_ns_of`."""
        n = len(self.sizes)
        if n == 0:
            return np.zeros(0, np.int64)
        starts = np.cumsum(self.sizes) - self.sizes
        out = np.zeros(n, np.int64)
        full = self.sizes >= 12
        if full.any():
            at = starts[full]
            idx = at[:, None] + np.arange(12)
            head = np.ascontiguousarray(self.blob[idx])
            sec = head[:, 4:8].copy().view("<i4")[:, 0].astype(np.int64)
            nsec = head[:, 8:12].copy().view("<u4")[:, 0].astype(np.int64)
            out[full] = sec * 1_000_000_000 + nsec
        for i in np.flatnonzero(~full).tolist():  # short (corrupt) records: as stamp_ns_of
            a = int(starts[i])
            out[i] = cdr.stamp_ns_of(self.blob[a:a + int(self.sizes[i])].tobytes())
        return out


def _next_record(data, pos):  # compiled by _jit()
    """``(op, length)`` of the record at ``pos`` (MCAP: opcode u8, length u64 LE), or
    ``(-1, 0)`` when it has an unknown opcode or runs past the end of ``data``."""
    op = np.int64(data[pos])
    length = np.uint64(0)
    for k in range(8):
        length |= np.uint64(data[pos + 1 + k]) << np.uint64(8 * k)
    if op < 1 or op > 15 or length > np.uint64(data.size - pos - 9):
        return np.int64(-1), np.int64(0)
    return op, np.int64(length)


def _le(data, pos, nbytes):  # compiled by _jit()
    """Little-endian unsigned integer of ``nbytes`` bytes at ``pos``; bytes past the end of
    ``data`` count as zero (as ``int.from_bytes`` of a short slice)."""
    v = np.uint64(0)
    for k in range(nbytes):
        if pos + k < data.size:
            v |= np.uint64(data[pos + k]) << np.uint64(8 * k)
    return v


def _walk_chunk(data, count_by_cid, bytes_by_cid):  # compiled by _jit()
    """Walk the records of one decompressed chunk: returns the offset of the first bad
    record (unknown opcode or running past the end; -1 if none) and the (op, body offset,
    length) of its schema and channel records; adds each message's payload count and size
    (bytes after the 22-byte message header) to ``count_by_cid``/``bytes_by_cid``."""
    pos, bad, ndefs = 0, -1, 0
    while pos + 9 <= data.size:
        op, length = _next_record(data, pos)
        if op < 0:
            bad = pos
            break
        if op == 3 or op == 4:
            ndefs += 1
        pos += 9 + length
    defs = np.empty((ndefs, 3), np.int64)
    pos, k = 0, 0
    while pos + 9 <= data.size and pos != bad:
        op, length = _next_record(data, pos)
        if op == 3 or op == 4:
            defs[k, 0], defs[k, 1], defs[k, 2] = op, pos + 9, length
            k += 1
        elif op == 5:
            cid = np.int64(_le(data, pos + 9, 2))
            count_by_cid[cid] += 1
            bytes_by_cid[cid] += max(length - 22, 0)
        pos += 9 + length
    return bad, defs


def _gather_chunk(data, chunk_index, slot_of_cid, blob, sizes, logs, bcur, bend, mcur, mend,
                  first):  # compiled by _jit()
    """Append the messages of one decompressed chunk to their topic's region of ``blob``
    (payload bytes), ``sizes`` (payload bytes) and ``logs`` (log time, u64 at byte 6 of the
    message), at the cursors ``bcur``/``mcur`` (ends ``bend``/``mend``). ``slot_of_cid``: the
    topic slot, -1 for channels not wanted, -2 for channels without a definition (their ids
    are returned, one per message); ``first[slot]`` = (chunk, record index, channel) of a
    topic's first message. Returns (bad record offset or -1, orphan channel ids, overflow)."""
    pos, bad, norph = 0, -1, 0
    while pos + 9 <= data.size:
        op, length = _next_record(data, pos)
        if op < 0:
            bad = pos
            break
        if op == 5 and slot_of_cid[np.int64(_le(data, pos + 9, 2))] == -2:
            norph += 1
        pos += 9 + length
    orphans = np.empty(norph, np.int64)
    overflow = False
    pos, n, norph = 0, 0, 0
    while pos + 9 <= data.size and pos != bad:
        op, length = _next_record(data, pos)
        body = pos + 9
        if op == 5:
            cid = np.int64(_le(data, body, 2))
            slot = slot_of_cid[cid]
            if slot >= 0:
                size = max(length - 22, 0)
                m, b = mcur[slot], bcur[slot]
                if m >= mend[slot] or b + size > bend[slot]:
                    overflow = True  # cannot happen: the chunk decompresses as in the scan
                else:
                    if first[slot, 0] < 0:
                        first[slot, 0], first[slot, 1], first[slot, 2] = chunk_index, n, cid
                    blob[b:b + size] = data[body + 22:body + 22 + size]
                    sizes[m] = size
                    logs[m] = _le(data, body + 6, 8)
                    mcur[slot], bcur[slot] = m + 1, b + size
            elif slot == -2:
                orphans[norph] = cid
                norph += 1
        n += 1
        pos = body + length
    return bad, orphans, overflow


_JITTED = False


def _jit() -> None:
    """Compile the record walkers above with numba on first use (loaded from numba's on-disk
    cache after the first run); writers and ``navscope record`` never import numba."""
    global _JITTED, _next_record, _le, _walk_chunk, _gather_chunk
    if not _JITTED:
        import numba

        jit = numba.njit(cache=True, nogil=True)
        _next_record, _le = jit(_next_record), jit(_le)  # first: the others call them
        _walk_chunk, _gather_chunk = jit(_walk_chunk), jit(_gather_chunk)
        _JITTED = True


def _u64(buf, off):
    return struct.unpack_from("<Q", buf, off)[0]


def _parse_str(buf, off):
    n = struct.unpack_from("<I", buf, off)[0]
    return bytes(buf[off + 4: off + 4 + n]), off + 4 + n


class Recording:
    """A (possibly damaged) MCAP recording opened for reading.

    ``damage`` lists every unreadable region; ``channels`` maps channel id to its topic and schema.
    Raises :class:`NotMcapError` when the file is not MCAP and ``OSError`` when unreadable.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        with open(self.path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < len(MAGIC) or f.read(len(MAGIC)) != MAGIC:
                raise NotMcapError(f"{self.path} is not an MCAP file")
            self._buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) if size else b""
        self.size = size
        self.damage: list[Damage] = []
        self.channels: dict[int, ChannelInfo] = {}
        self._schemas: dict[int, tuple[str, str]] = {}
        self._chunks: list[_Chunk] = []
        self._loose: list[tuple[int, int, int]] = []  # unchunked message records (off, len)
        self._pending_channels: list[tuple[int, int, str, str]] = []
        # messages and payload bytes per channel id in the chunks (sizes read_raw's arrays)
        self._count_by_cid = np.zeros(1 << 16, np.int64)
        self._bytes_by_cid = np.zeros(1 << 16, np.int64)
        self.finished = False
        self._released = 0  # file bytes before this offset were dropped from memory
        self._scan()
        self._release_mapped()

    # -- scanning the data section ------------------------------------------------------------
    def _scan(self):
        buf, pos, end = self._buf, len(MAGIC) + 0, self.size
        while pos < end:
            if pos + 9 > end:
                self._lose(pos, end - pos, "truncated record header")
                break
            op, length = buf[pos], _u64(buf, pos + 1)
            body = pos + 9
            if op not in _KNOWN_OPS or body + length > end:
                if op == OP_CHUNK and body + 40 <= end:
                    chunk = self._chunk_header(pos, length)
                    if chunk is not None:  # truncated chunk: keep what decompresses
                        self._chunks.append(chunk)
                        self._lose(end, 0, f"file truncated inside the chunk at byte {pos}")
                        break
                nxt = self._resync(pos + 1)
                reason = ("file truncated" if op in _KNOWN_OPS and body + length > end
                          else "unreadable bytes")
                self._lose(pos, (nxt or end) - pos, reason)
                if nxt is None:
                    break
                pos = nxt
                continue
            if op == OP_CHUNK:
                chunk = self._chunk_header(pos, length)
                if chunk is None:
                    nxt = self._resync(pos + 1)
                    self._lose(pos, (nxt or end) - pos, "corrupt chunk header")
                    if nxt is None:
                        break
                    pos = nxt
                    continue
                self._chunks.append(chunk)
            elif op in (OP_SCHEMA, OP_CHANNEL):
                self._definition(op, buf[body: body + length])
            elif op == OP_MESSAGE:
                self._loose.append((body, length, 0))
            elif op == OP_DATA_END:
                self.finished = True
                break
            elif op == OP_FOOTER:
                self.finished = True
                break
            pos = body + length
        # definitions inside chunks (the writer repeats them in every chunk: identical records
        # are parsed once — re-applying one changes nothing)
        seen_channels: set = set()
        last_schema: dict = {}
        self._released = 0
        if self._chunks:
            _jit()
        for chunk in self._chunks:
            data = self._chunk_array(chunk)
            bad, defs = _walk_chunk(data, self._count_by_cid, self._bytes_by_cid)
            if bad >= 0:
                self._note_chunk_damage(chunk, int(bad))
            for op, off, length in defs.tolist():
                body = data[off:off + length].tobytes()
                if op == OP_CHANNEL:
                    if body in seen_channels:
                        continue
                    seen_channels.add(body)
                else:
                    sid = body[:2]
                    if last_schema.get(sid) == body:
                        continue
                    last_schema[sid] = body
                self._definition(op, body)
        self._resolve_channels()

    def _chunk_header(self, pos: int, length: int) -> _Chunk | None:
        buf = self._buf
        try:
            start, stop, usize = struct.unpack_from("<QQQ", buf, pos + 9)
            crc = struct.unpack_from("<I", buf, pos + 33)[0]
            comp, off = _parse_str(buf, pos + 37)
            if comp not in _COMPRESSIONS:
                return None
            rec_len = _u64(buf, off)
            data_off = off + 8
        except struct.error:
            return None
        if rec_len > pos + 9 + length - data_off or usize > (1 << 34):
            return None
        avail = min(rec_len, self.size - data_off)
        if avail < 0:
            return None
        return _Chunk(pos, data_off, avail, comp.decode(), usize, crc, start, stop)

    def _resync(self, start: int) -> int | None:
        """Next offset at or after ``start`` where a plausible chunk record begins."""
        buf = self._buf
        pos = start
        while True:
            pos = buf.find(b"\x06", pos)
            if pos < 0 or pos + 45 > self.size:
                return None
            length = _u64(buf, pos + 1)
            if 0 < length <= self.size - pos - 9:
                chunk = self._chunk_header(pos, length)
                if chunk is not None and chunk.data_len <= length:
                    return pos
            pos += 1

    def _lose(self, offset: int, length: int, reason: str):
        self.damage.append(Damage(offset, length, reason))

    def _definition(self, op: int, body):
        try:
            if op == OP_SCHEMA:
                sid = struct.unpack_from("<H", body, 0)[0]
                name, off = _parse_str(body, 2)
                _enc, off = _parse_str(body, off)
                n = struct.unpack_from("<I", body, off)[0]
                self._schemas[sid] = (name.decode(), bytes(body[off + 4: off + 4 + n]).decode())
            else:
                cid, sid = struct.unpack_from("<HH", body, 0)
                topic, off = _parse_str(body, 4)
                enc, _ = _parse_str(body, off)
                self._pending_channels.append((cid, sid, topic.decode(), enc.decode()))
        except (struct.error, UnicodeDecodeError):
            pass

    def _resolve_channels(self):
        for cid, sid, topic, enc in self._pending_channels:
            if cid in self.channels:
                continue
            name, text = self._schemas.get(sid, ("", ""))
            self.channels[cid] = ChannelInfo(cid, topic, name, text, enc)
        self._pending_channels.clear()

    def _decompress(self, chunk: _Chunk) -> bytes:
        raw = self._buf[chunk.data_offset: chunk.data_offset + chunk.data_len]
        if chunk.compression == "":
            data = bytes(raw)
        elif chunk.compression == "zstd":
            data = None
            if 0 < chunk.uncompressed_size <= max(64 * len(raw), 1 << 20):
                try:  # one shot (the common case); anything else: the streaming path below
                    data = _ZSTD.decompress(raw, max_output_size=chunk.uncompressed_size)
                except (zstandard.ZstdError, MemoryError, ValueError):
                    data = None
                if data is not None and len(data) != chunk.uncompressed_size:
                    data = None
            if data is None:
                dobj = zstandard.ZstdDecompressor().decompressobj()
                try:
                    data = dobj.decompress(raw)
                except zstandard.ZstdError:
                    data = b""  # the frame is broken before any full block: nothing recoverable
        else:
            import lz4.frame

            try:
                data = lz4.frame.decompress(raw)
            except RuntimeError:
                data = b""
        if len(data) == chunk.uncompressed_size and chunk.crc and not chunk.crc_ok:
            if zlib.crc32(data) != chunk.crc:
                # corrupt content of unknown place: drop the chunk rather than return wrong values
                self._note_chunk_damage(chunk, 0, "CRC mismatch, chunk dropped")
                return b""
            chunk.crc_ok = True
        if len(data) != chunk.uncompressed_size:
            self._note_chunk_damage(chunk, len(data))
        return data

    def _chunk_array(self, chunk: _Chunk) -> np.ndarray:
        data = np.frombuffer(self._decompress(chunk), np.uint8)
        self._release_mapped(chunk.data_offset + chunk.data_len)
        return data

    def _release_mapped(self, upto: int | None = None) -> None:
        """Drop the mapped file pages before byte ``upto`` (all with None) from this process's
        memory once read: they stay in the OS page cache and a later read maps them back, so
        a long replay does not carry the whole compressed file in its RSS."""
        if not isinstance(self._buf, mmap.mmap) or not hasattr(mmap, "MADV_DONTNEED"):
            return
        start = self._released // mmap.PAGESIZE * mmap.PAGESIZE
        stop = self.size if upto is None else upto // mmap.PAGESIZE * mmap.PAGESIZE
        if stop - start >= (1 << 22) or (upto is None and stop > start):  # every 4 MiB
            self._buf.madvise(mmap.MADV_DONTNEED, start, stop - start)
            self._released = stop

    def _note_chunk_damage(self, chunk: _Chunk, got: int, why: str = ""):
        reason = (f"damaged chunk at byte {chunk.offset}: {why or 'cut short'}, {got} of "
                  f"{chunk.uncompressed_size} bytes recovered")
        if not any(d.reason == reason for d in self.damage):
            self._lose(chunk.offset, chunk.data_offset + chunk.data_len - chunk.offset, reason)

    # -- public API ---------------------------------------------------------------------------
    def topics(self) -> dict[str, ChannelInfo]:
        return {c.topic: c for c in self.channels.values()}

    def select(self, patterns: list[str] | None = None) -> list[str]:
        """Topics matching any of the glob ``patterns`` (``**`` crosses ``/``)."""
        names = sorted(self.topics())
        if patterns is None:
            return names
        return [t for t in names if any(topic_matches(t, p) for p in patterns)]

    def read_raw(self, topics: list[str] | None = None) -> dict[str, TopicData]:
        """Raw CDR payloads of the chosen topics, in file order (topics in the order of their
        first message). Messages of channels without a definition are counted as damage."""
        slot_of_cid = np.full(1 << 16, -2, np.int64)
        slot_of_cid[list(self.channels)] = -1
        slot_of_topic: dict[str, int] = {}
        for c in self.channels.values():  # one slot per topic (its channels share it)
            if topics is None or c.topic in topics:
                slot_of_cid[c.id] = slot_of_topic.setdefault(c.topic, len(slot_of_topic))
        nslots = len(slot_of_topic)
        wanted = np.flatnonzero(slot_of_cid >= 0)
        count = np.bincount(slot_of_cid[wanted], self._count_by_cid[wanted], nslots)
        nbytes = np.bincount(slot_of_cid[wanted], self._bytes_by_cid[wanted], nslots)
        # every topic's region in one buffer, sized exactly by the scan's counts
        mend, bend = np.cumsum(count).astype(np.int64), np.cumsum(nbytes).astype(np.int64)
        mstart, bstart = mend - count.astype(np.int64), bend - nbytes.astype(np.int64)
        mcur, bcur = mstart.copy(), bstart.copy()
        blob = np.empty(int(bend[-1]) if nslots else 0, np.uint8)
        sizes = np.empty(int(mend[-1]) if nslots else 0, np.int64)
        logs = np.empty(len(sizes), np.uint64)
        first = np.full((nslots, 3), -1, np.int64)
        orphans: dict[int, int] = {}
        self._released = 0
        if self._chunks:
            _jit()
        for ci, chunk in enumerate(self._chunks):
            data = self._chunk_array(chunk)
            bad, orph, overflow = _gather_chunk(data, ci, slot_of_cid, blob, sizes, logs, bcur,
                                                bend, mcur, mend, first)
            if bad >= 0:
                self._note_chunk_damage(chunk, int(bad))
            if overflow:
                self._lose(chunk.offset, 0, f"chunk at byte {chunk.offset} changed while read")
            if len(orph):
                cids, at, n = np.unique(orph, return_index=True, return_counts=True)
                for k in np.argsort(at).tolist():
                    orphans[int(cids[k])] = orphans.get(int(cids[k]), 0) + int(n[k])
        loose: dict[int, list] = {}  # unchunked messages, after those of the chunks
        for off, length, _ in self._loose:
            cid = struct.unpack_from("<H", self._buf, off)[0]
            if slot_of_cid[cid] >= 0:
                loose.setdefault(int(slot_of_cid[cid]), []).append(
                    (cid, bytes(self._buf[off + 22: off + length]), _u64(self._buf, off + 6)))
        out = []
        for slot in range(nslots):
            m0, b0, extra = int(mstart[slot]), int(bstart[slot]), loose.get(slot, [])
            m, b = int(mcur[slot]), int(bcur[slot])
            if m == m0 and not extra:
                continue
            tblob, sz, lg = blob[b0:b], sizes[m0:m], logs[m0:m]
            if m > m0:  # the topic's info: that of its first message's channel
                order, cid = (int(first[slot, 0]), int(first[slot, 1])), int(first[slot, 2])
            else:
                order, cid = (len(self._chunks), 0), extra[0][0]
            if extra:
                tblob = np.concatenate([tblob, np.frombuffer(b"".join(x[1] for x in extra),
                                                             np.uint8)])
                sz = np.concatenate([sz, np.array([len(x[1]) for x in extra], np.int64)])
                lg = np.concatenate([lg, np.array([x[2] for x in extra], np.uint64)])
            out.append((order, TopicData(self.channels[cid], tblob, sz, lg.view(np.int64))))
        self._release_mapped()
        for cid, n in orphans.items():
            self._lose(0, 0, f"{n} messages of channel {cid} whose definition was lost")
        return {td.channel.topic: td for _, td in sorted(out, key=lambda x: x[0])}

    def read_columns(self, topic: str) -> dict:
        """Bulk-decoded columns of a fixed-layout topic, sorted by device time ``stamp_ns``
        (plus ``log_time_ns``). Raises ``KeyError`` for an absent topic."""
        info = self.topics()[topic]
        kind = cdr.KIND_BY_SCHEMA.get(info.schema)
        if kind is None or kind.layout is None:
            raise TypeError(f"{topic} ({info.schema}) has no fixed layout; use read_messages")
        td = self.read_raw([topic]).get(topic, TopicData(info))
        return bulk_columns(info, kind, td, lambda n: self._lose(
            0, 0, f"{n} undecodable messages on {topic}"))

    def read_messages(self, topics: list[str] | None = None) -> list[tuple[str, int, object]]:
        """``(topic, log_time_ns, message)`` of the chosen topics in device-time order.
        Messages of unknown schemas are skipped (reported in ``skipped_schemas``)."""
        rows = []
        self.skipped_schemas = set()
        for topic, td in self.read_raw(topics).items():
            if td.channel.schema not in cdr.KIND_BY_SCHEMA:
                self.skipped_schemas.add(td.channel.schema)
                continue
            bad = 0
            for log_ns, payload in zip(td.log_ns.tolist(), td.payloads, strict=True):
                try:
                    msg = cdr.decode(td.channel.schema, payload, td.channel.schema_text)
                except Exception:  # noqa: BLE001 - one bad record must not stop the replay
                    bad += 1
                    continue
                rows.append((topic, log_ns, msg))
            if bad:
                self._lose(0, 0, f"{bad} undecodable messages on {topic}")
        rows.sort(key=lambda r: r[2].stamp_ns)
        return rows

    def stats(self) -> dict[str, dict]:
        """Per topic: schema, count, first/last device time (ns) and median period (s)."""
        out = {}
        for topic, td in self.read_raw().items():
            stamps = np.sort(td.stamps_ns())
            out[topic] = {"schema": td.channel.schema, "count": len(stamps), "stamps_ns": stamps}
        for info in self.channels.values():
            out.setdefault(info.topic, {"schema": info.schema, "count": 0,
                                        "stamps_ns": np.zeros(0, np.int64)})
        return out


def bulk_columns(info: ChannelInfo, kind: cdr.MessageKind, td: TopicData,
                 on_bad: Callable[[int], None] | None = None) -> dict:
    """Columns of a fixed-layout topic's raw payloads, sorted by device time. Records the bulk
    decoder refuses (mixed or corrupt layouts) are decoded one by one; the number that cannot
    be decoded at all goes to ``on_bad`` and those records are left out."""
    cols = None
    if len(td.sizes) == 0 or np.all(td.sizes == td.sizes[0]):
        try:
            cols = cdr.decode_records(info.schema, td.blob, len(td.sizes))
            log_ns = td.log_ns
        except ValueError:
            cols = None
    if cols is None:  # mixed frame_id lengths (foreign writer) or a corrupt record
        msgs, log_ns = [], []
        for payload, t in zip(td.payloads, td.log_ns.tolist(), strict=True):
            try:
                msgs.append(cdr.decode(info.schema, payload, info.schema_text))
                log_ns.append(t)
            except Exception:  # noqa: BLE001 - one bad record must not stop the replay
                continue
        if len(msgs) < len(td.sizes) and on_bad is not None:
            on_bad(len(td.sizes) - len(msgs))
        cols = cdr.messages_to_columns(msgs) if msgs else cdr.empty_columns(kind.cls)
    cols["log_time_ns"] = np.array(log_ns, np.int64)
    order = np.argsort(cols["stamp_ns"], kind="stable")
    if len(order) and np.any(np.diff(order) != 1):
        cols = {k: v[order] for k, v in cols.items()}
    return cols


def topic_matches(topic: str, pattern: str) -> bool:
    """Glob on topic names: ``*`` and ``?`` stay within one level, ``**`` crosses levels
    (``/gps/**`` matches ``/gps``, ``/gps/fix`` and ``/gps/a/b``; ``/gnss/*`` only one level)."""
    if pattern.endswith("/**") and topic == pattern[:-3]:
        return True
    parts = re.split(r"(\*\*|\*|\?)", pattern)
    regex = "".join({"**": ".*", "*": "[^/]*", "?": "[^/]"}.get(p, re.escape(p)) for p in parts)
    return re.fullmatch(regex, topic) is not None
