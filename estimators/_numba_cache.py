"""Keep numba's on-disk cache honest across modules.

``numba.njit(cache=True)`` validates a cached kernel against the source file of *that* function
only: when a compiled callee in another module changes (``ikf.py`` under ``filter.py``), the caller
would silently keep running the old machine code. :func:`drop_stale` removes a module's cache
index files when one of its compiled dependencies is newer, so numba recompiles it. Touches only
numba's own ``__pycache__/<module>.*.nbi`` files; read-only installs are left alone.
"""

from __future__ import annotations

from pathlib import Path


def drop_stale(module_file: str, *dependency_files: str) -> None:
    module = Path(module_file)
    cache_dir = module.parent / "__pycache__"
    try:
        if not cache_dir.is_dir():
            return
        newest = max(Path(p).stat().st_mtime for p in (module_file, *dependency_files))
        for index in cache_dir.glob(f"{module.stem}.*.nbi"):
            if index.stat().st_mtime < newest:
                index.unlink()
    except OSError:
        pass
