"""Locate the files of ``datasets/`` both in a source checkout and in an installed wheel
(where they are shipped as ``navscope/_datasets``)."""

from __future__ import annotations

from pathlib import Path

_HERE = Path(__file__).resolve().parent


def root() -> Path:
    installed = _HERE / "_datasets"
    if installed.is_dir():
        return installed
    return _HERE.parent / "datasets"


def path(name: str) -> Path:
    return root() / name


def default_recording() -> Path:
    return path("default.mcap")
