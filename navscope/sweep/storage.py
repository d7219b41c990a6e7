"""Sweep outputs on a local path or an fsspec URL (``s3://``, ``gcs://``, ``file://`` ...).

Workers share nothing but this storage: every result is written atomically (a temporary name
then a rename/move), so a reader sees a whole result or none. Local paths need no extra package;
URLs need ``fsspec`` (the ``navscope[cluster]`` extra) and the filesystem's own package.
"""

from __future__ import annotations

import os
import tempfile
import uuid
from pathlib import Path

from navscope.errors import UserError


def is_url(location: str) -> bool:
    return "://" in str(location) and not str(location).startswith("file://")


def _local(location: str) -> str:
    return str(location)[len("file://"):] if str(location).startswith("file://") else str(
        location)


class Store:
    """A directory of the sweep (``location``: a local path or an fsspec URL)."""

    def __init__(self, location: str | Path):
        self.location = str(location).rstrip("/")
        self.fs = None
        if is_url(self.location):
            try:
                import fsspec
            except ImportError:
                raise UserError("fsspec URLs need the cluster extra: pip install "
                                "'navscope[cluster]'") from None
            try:
                self.fs, self.root = fsspec.core.url_to_fs(self.location)
            except (ImportError, ValueError) as exc:
                raise UserError(f"cannot open {self.location}: {exc}") from None
        else:
            self.root = _local(self.location)

    def __getstate__(self):
        return {"location": self.location}

    def __setstate__(self, state):
        self.__init__(state["location"])

    @property
    def local(self) -> bool:
        return self.fs is None

    def join(self, *parts: str) -> str:
        return "/".join([self.root, *parts])

    def makedirs(self, rel: str = "") -> None:
        if self.local:
            os.makedirs(self.join(rel) if rel else self.root, exist_ok=True)
        else:
            self.fs.makedirs(self.join(rel) if rel else self.root, exist_ok=True)

    def exists(self, rel: str) -> bool:
        return os.path.exists(self.join(rel)) if self.local else self.fs.exists(self.join(rel))

    def read_bytes(self, rel: str) -> bytes:
        if self.local:
            return Path(self.join(rel)).read_bytes()
        return self.fs.cat_file(self.join(rel))

    def write_atomic(self, rel: str, data: bytes) -> None:
        """Write ``data`` so that ``rel`` holds either its old content or all of ``data``."""
        target = self.join(rel)
        parent = target.rsplit("/", 1)[0]
        tmp = f"{parent}/.tmp-{uuid.uuid4().hex}-{target.rsplit('/', 1)[1]}"
        if self.local:
            os.makedirs(parent, exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        else:
            self.fs.makedirs(parent, exist_ok=True)
            self.fs.pipe_file(tmp, data)
            self.fs.mv(tmp, target)

    def put_file(self, local_path: str, rel: str) -> None:
        """Copy a local file into the store (atomically)."""
        if self.local:
            target = self.join(rel)
            if os.path.abspath(local_path) != os.path.abspath(target):
                self.write_atomic(rel, Path(local_path).read_bytes())
            return
        tmp = self.join(rel) + f".tmp-{uuid.uuid4().hex}"
        self.fs.put_file(local_path, tmp)
        self.fs.mv(tmp, self.join(rel))

    def get_file(self, rel: str, local_path: str) -> None:
        """Copy a file of the store to a local path."""
        if self.local:
            if os.path.abspath(self.join(rel)) != os.path.abspath(local_path):
                Path(local_path).write_bytes(Path(self.join(rel)).read_bytes())
            return
        self.fs.get_file(self.join(rel), local_path)

    def listdir(self, rel: str) -> list[str]:
        """Names directly under ``rel`` (empty when it does not exist)."""
        path = self.join(rel)
        if self.local:
            return sorted(os.listdir(path)) if os.path.isdir(path) else []
        if not self.fs.exists(path):
            return []
        return sorted(p.rstrip("/").rsplit("/", 1)[-1] for p in self.fs.ls(path, detail=False))

    def remove(self, rel: str) -> None:
        path = self.join(rel)
        if self.local:
            if os.path.exists(path):
                os.remove(path)
        elif self.fs.exists(path):
            self.fs.rm(path)

    def remove_temporaries(self, rel: str) -> int:
        """Remove the temporary files a killed writer left under ``rel`` (``.tmp-`` names of
        :meth:`write_atomic` and :meth:`put_file`); call only while no worker writes there."""
        stale = [n for n in self.listdir(rel) if ".tmp-" in n]
        for name in stale:
            self.remove(f"{rel}/{name}" if rel else name)
        return len(stale)

    def work_dir(self, rel: str) -> tuple[str, object]:
        """A local directory for the files of one point: inside the store when it is local,
        else a temporary directory (returned with its cleanup handle)."""
        if self.local:
            path = self.join(rel)
            os.makedirs(path, exist_ok=True)
            return path, None
        tmp = tempfile.TemporaryDirectory(prefix="navscope-sweep-")
        return tmp.name, tmp


def fetch(location: str, local_dir: str) -> str:
    """A local path for an input given as a path or fsspec URL (URLs are downloaded)."""
    if not is_url(location):
        return _local(location)
    try:
        import fsspec
    except ImportError:
        raise UserError("fsspec URLs need the cluster extra: pip install "
                        "'navscope[cluster]'") from None
    target = os.path.join(local_dir, "input.mcap")
    with fsspec.open(location, "rb") as src, open(target, "wb") as dst:
        while chunk := src.read(1 << 22):
            dst.write(chunk)
    return target
