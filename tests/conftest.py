"""Shared fixtures. Real data lives in ``../shared/data`` beside the repository and is used in
place (never copied); tests that need it skip with a clear reason when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"


def shared_file(relpath: str) -> Path:
    """Path of a file under ``../shared/data``; skips the calling test when it is absent."""
    path = SHARED_DATA / relpath
    if not path.exists():
        pytest.skip(f"real data not available: ../shared/data/{relpath} (needs ../shared)")
    return path


@pytest.fixture
def shared():
    """Fixture form of :func:`shared_file`: ``shared("gpsd/daemon/foo.log")``."""
    return shared_file
