"""Raw GNSS IF sample files (and ``/gnss/if`` payloads): readers and the 2-bit packer.

Formats (``fmt``):

* ``cf32``: complex float32, interleaved I, Q (numpy ``complex64``; gnss-sdr ``gr_complex``).
* ``ci8``: interleaved int8 I, Q (gnss-sdr ``ibyte``/``cbyte``, PocketSDR IQ captures).
* ``i8``: real int8, one sample per byte — also 2-bit values stored one per byte
  ({−3, −1, +1, +3}, PocketSDR ``*_I.bin``).
* ``i2``: real 2-bit samples packed four per byte, **first sample in the two most significant
  bits** (bits 7–6, then 5–4, 3–2, 1–0); code ``v`` (0..3) means the value ``2·v − 3``
  (offset binary: 0 → −3, 1 → −1, 2 → +1, 3 → +3). ``bit_order="lsb"`` reads files with the first
  sample in bits 1–0.

Reading is memory-mapped: only the requested window (``offset_ms``, ``duration_ms``) is touched.
Samples come back as complex64 (complex formats) or float32 (real formats).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

FORMATS = ("cf32", "ci8", "i8", "i2")
_BYTES_PER_SAMPLE = {"cf32": 8.0, "ci8": 2.0, "i8": 1.0, "i2": 0.25}
_COMPLEX = {"cf32": True, "ci8": True, "i8": False, "i2": False}


def _check_fmt(fmt: str) -> str:
    if fmt not in _BYTES_PER_SAMPLE:
        raise ValueError(f"unknown IF format {fmt!r} (expected one of {', '.join(FORMATS)})")
    return fmt


def bytes_per_sample(fmt: str) -> float:
    """Bytes per sample of ``fmt`` (0.25 for packed 2-bit)."""
    return _BYTES_PER_SAMPLE[_check_fmt(fmt)]


def is_complex(fmt: str) -> bool:
    """True for the complex (I/Q) formats ``cf32`` and ``ci8``."""
    return _COMPLEX[_check_fmt(fmt)]


def unpack_i2(data: np.ndarray | bytes, bit_order: str = "msb") -> np.ndarray:
    """Unpack packed 2-bit samples (4 per byte) to int8 values {−3, −1, +1, +3}."""
    raw = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray) else \
        np.asarray(data, dtype=np.uint8)
    shifts = np.array([6, 4, 2, 0] if bit_order == "msb" else [0, 2, 4, 6], dtype=np.uint8)
    if bit_order not in ("msb", "lsb"):
        raise ValueError("bit_order must be 'msb' or 'lsb'")
    codes = (raw[:, None] >> shifts[None, :]) & 3
    return (2 * codes.astype(np.int8) - 3).ravel()


def pack_i2(values: np.ndarray, bit_order: str = "msb") -> bytes:
    """Pack 2-bit values {−3, −1, +1, +3} four per byte (length padded with −3 to a multiple
    of 4). Inverse of :func:`unpack_i2`."""
    v = np.asarray(values, dtype=np.int16)
    if not np.all(np.isin(v, (-3, -1, 1, 3))):
        raise ValueError("2-bit values must be in {-3, -1, +1, +3}")
    pad = (-v.size) % 4
    codes = ((np.concatenate([v, np.full(pad, -3, np.int16)]) + 3) // 2).astype(np.uint8)
    codes = codes.reshape(-1, 4)
    shifts = np.array([6, 4, 2, 0] if bit_order == "msb" else [0, 2, 4, 6], dtype=np.uint8)
    return (codes << shifts[None, :]).sum(axis=1).astype(np.uint8).tobytes()


def decode_if(data: bytes | np.ndarray, fmt: str, bit_order: str = "msb") -> np.ndarray:
    """Samples of an IF byte block (a file window or a ``/gnss/if`` payload)."""
    _check_fmt(fmt)
    buf = np.frombuffer(data, dtype=np.uint8) if isinstance(data, bytes | bytearray) else \
        np.asarray(data).view(np.uint8).ravel()
    if fmt == "cf32":
        if buf.size % 8:
            raise ValueError("cf32 data length is not a multiple of 8 bytes")
        return buf.view(np.complex64).copy()
    if fmt == "ci8":
        if buf.size % 2:
            raise ValueError("ci8 data length is not a multiple of 2 bytes")
        iq = buf.view(np.int8).astype(np.float32).reshape(-1, 2)
        return (iq[:, 0] + 1j * iq[:, 1]).astype(np.complex64)
    if fmt == "i8":
        return buf.view(np.int8).astype(np.float32)
    return unpack_i2(buf, bit_order).astype(np.float32)


@dataclass
class IfSamples:
    """A window of IF samples. ``first_sample`` is the index (in the file) of ``samples[0]``;
    ``start_s`` = ``first_sample / sample_rate_hz`` (time of the first sample used)."""

    samples: np.ndarray
    sample_rate_hz: float
    fmt: str
    first_sample: int
    total_samples: int

    @property
    def start_s(self) -> float:
        return self.first_sample / self.sample_rate_hz

    @property
    def complex(self) -> bool:
        return is_complex(self.fmt)


def file_samples(path: str | Path, fmt: str) -> int:
    """Number of whole samples in the file ``path`` of format ``fmt``."""
    size = Path(path).stat().st_size
    return int(size // bytes_per_sample(fmt)) if fmt != "i2" else int(size * 4)


def read_if_file(
    path: str | Path,
    fmt: str,
    sample_rate_hz: float,
    offset_ms: float = 0.0,
    duration_ms: float | None = None,
    bit_order: str = "msb",
) -> IfSamples:
    """Read ``duration_ms`` (None: to the end) of IF samples starting ``offset_ms`` into the file.

    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` (one line) when the file
    is empty or too short for the window, or for a bad format/offset."""
    _check_fmt(fmt)
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"IF file not found: {path}")
    if sample_rate_hz <= 0:
        raise ValueError("sample rate must be positive")
    if offset_ms < 0:
        raise ValueError("offset must be non-negative")
    total = file_samples(path, fmt)
    first = int(round(offset_ms * 1e-3 * sample_rate_hz))
    if duration_ms is None:
        count = total - first
    else:
        if duration_ms <= 0:
            raise ValueError("duration must be positive")
        count = int(round(duration_ms * 1e-3 * sample_rate_hz))
    total_ms = total / sample_rate_hz * 1e3
    if count <= 0 or first + count > total:
        want = (first + max(count, 1)) / sample_rate_hz * 1e3
        raise ValueError(
            f"{path.name} holds {total} {fmt} samples ({total_ms:.3f} ms at "
            f"{sample_rate_hz / 1e6:g} MHz); {want:.3f} ms needed from the start")
    if fmt == "i2":
        b0, skip = divmod(first, 4)
        nbytes = -(-(skip + count) // 4)
        mm = np.memmap(path, dtype=np.uint8, mode="r", offset=b0, shape=(nbytes,))
        samples = unpack_i2(np.asarray(mm), bit_order)[skip: skip + count].astype(np.float32)
    else:
        bps = int(bytes_per_sample(fmt))
        mm = np.memmap(path, dtype=np.uint8, mode="r", offset=first * bps, shape=(count * bps,))
        samples = decode_if(np.asarray(mm), fmt)
    del mm
    return IfSamples(samples=samples, sample_rate_hz=float(sample_rate_hz), fmt=fmt,
                     first_sample=first, total_samples=total)
