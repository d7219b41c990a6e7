"""Returning freed memory to the operating system between pipeline stages.

A stage allocates and frees hundreds of MB of arrays per hour of recording; glibc keeps much of
what was freed (in per-thread arenas, and below the top of the heap) so the process's resident
size keeps the high-water mark of every stage. ``malloc_trim(0)`` hands the free pages back:
on one hour of ``pocket-walk`` the replay's peak RSS drops by ~100 MB and its final RSS by
~300 MB (benchmarks/bench_replay.py). A no-op where the C library has no ``malloc_trim``.
"""

from __future__ import annotations

import ctypes
import ctypes.util


def _trim():
    name = ctypes.util.find_library("c")
    try:
        fn = ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None
    if fn is not None:
        fn.argtypes, fn.restype = [ctypes.c_size_t], ctypes.c_int
    return fn


_MALLOC_TRIM = _trim()


def release_free_memory() -> bool:
    """Give the C heap's free pages back to the OS; True when anything was released."""
    return bool(_MALLOC_TRIM(0)) if _MALLOC_TRIM is not None else False
