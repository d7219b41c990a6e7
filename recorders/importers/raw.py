"""Files navscope cannot decode -> raw bytes on ``/device/<name>/raw`` (re-decodable later).

The bytes are stored unchanged in 64 KiB messages. A file has no time of its own here, so the
messages are stamped from ``--start`` (default: the start of the other imported data, else the
Unix epoch), one nanosecond apart to keep their order.
"""

from __future__ import annotations

from pathlib import Path

from recorders.importers.base import Collected, ImportOptions, device_name
from recorders.messages import DeviceRaw

CHUNK_BYTES = 64 * 1024


def import_raw(path: Path, out: Collected, opts: ImportOptions, reason: str,
               start_ns: int | None = None, data: bytes | None = None) -> str:
    """Store ``path``'s bytes; ``reason`` is the one-line note. Returns the topic."""
    path = Path(path)
    data = path.read_bytes() if data is None else data
    topic = f"/device/{device_name(path)}/raw"
    t0 = opts.start_utc_ns if opts.start_utc_ns is not None else (start_ns or 0)
    msgs = [DeviceRaw(t0 + k, data[i:i + CHUNK_BYTES])
            for k, i in enumerate(range(0, len(data), CHUNK_BYTES))]
    out.add(topic, msgs)
    out.note(f"{path.name}: {reason}; {len(data)} bytes kept raw on {topic}")
    return topic
