"""User profiles: stored per-speed-class PNS speed coefficients (the no-GPS fallback, thesis
§3.5.2.3.1, Table 3.8), one JSON file per user under a profile directory.

File ``<profile_dir>/<name>.json``::

    {"format": "navscope-pns-profile", "version": 1, "profile": "<name>",
     "edges_hz": [...],                     # FREQ class boundaries (Hz)
     "models": [null | {"type": "linear", "coef_mean_s": ..., "coef_freq_m": ...,
                        "coef_std_s": ..., "method": ...}, ...],
     "samples": [0, 12, ...]}               # calibration epochs behind each class (for merging)

The default directory is ``~/.config/navscope/profiles`` (``pns.profile_dir``); nothing is written
unless ``pns.save_profile = true``. Merging a new calibration into an existing profile averages
the class coefficients weighted by the number of calibration epochs behind them.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import numpy as np

from estimators.pedestrian.speed_model import LinearSpeedModel, SpeedClassTable
from navscope.errors import UserError

FORMAT = "navscope-pns-profile"
VERSION = 1
DEFAULT_DIR = "~/.config/navscope/profiles"
_NAME = re.compile(r"^[A-Za-z0-9_.-]+$")


def profile_path(profile_dir: str | os.PathLike, name: str) -> Path:
    if not _NAME.match(name) or name.startswith("."):
        raise UserError(f"profile name must be letters, digits, '_', '-' or '.': {name!r}")
    return Path(os.path.expanduser(str(profile_dir))) / f"{name}.json"


def load_profile(profile_dir, name: str) -> tuple[SpeedClassTable, list[int]] | None:
    """The stored class table and its per-class sample counts, or None when there is no file."""
    path = profile_path(profile_dir, name)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        if data.get("format") != FORMAT:
            raise ValueError("not a navscope PNS profile")
        table = SpeedClassTable.from_dict(data)
        samples = [int(x) for x in data.get("samples", [1] * len(table.models))]
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"unreadable PNS profile {path}: {exc}") from None
    return table, samples


def merge(old: tuple[SpeedClassTable, list[int]] | None, new: SpeedClassTable,
          new_samples: list[int]) -> tuple[SpeedClassTable, list[int]]:
    """Sample-weighted mean of the class coefficients (classes absent on one side are kept)."""
    if old is None:
        return new, list(new_samples)
    table, samples = old
    if list(table.edges_hz) != list(new.edges_hz):
        return new, list(new_samples)  # different classes: the new calibration replaces it
    models, counts = [], []
    for m_old, n_old, m_new, n_new in zip(table.models, samples, new.models, new_samples,
                                          strict=True):
        if m_new is None or n_new <= 0:
            models.append(m_old)
            counts.append(n_old if m_old is not None else 0)
        elif m_old is None or n_old <= 0:
            models.append(m_new)
            counts.append(n_new)
        else:
            c = (n_old * m_old.coefficients + n_new * m_new.coefficients) / (n_old + n_new)
            models.append(LinearSpeedModel(*map(float, c), method="class_mean"))
            counts.append(n_old + n_new)
    return SpeedClassTable(list(table.edges_hz), models, new.profile), counts


def save_profile(profile_dir, table: SpeedClassTable, samples: list[int]) -> Path:
    """Write (atomically) ``<profile_dir>/<table.profile>.json``; returns the path."""
    path = profile_path(profile_dir, table.profile)
    path.parent.mkdir(parents=True, exist_ok=True)
    data = {"format": FORMAT, "version": VERSION, **table.to_dict(),
            "samples": [int(s) for s in samples]}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)
    return path


def class_sample_counts(table: SpeedClassTable, freq_hz) -> list[int]:
    """Number of calibration epochs whose FREQ (Hz) falls in each class of ``table``."""
    cls = table.class_index(np.asarray(freq_hz, float))
    return [int(np.count_nonzero(cls == i)) for i in range(len(table.models))]
