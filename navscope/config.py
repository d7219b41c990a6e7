"""Estimator settings: ``--config FILE.toml`` and ``--set section.key=value``.

See docs/configuration.md.

Each pipeline stage owns one section, described by a settings dataclass; its fields (with
defaults, units in their names) are the only keys accepted. Values of ``--set`` are parsed as TOML
values (``true``, ``2.5``, ``"gps2"``, ``[1, 2]``); a bare word is taken as a string.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any

from navscope.errors import UserError


def parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def load_overrides(config_file: str | None, sets: list[str] | None) -> dict[str, dict]:
    """Merge a TOML file and ``--set`` items into ``{section: {key: value}}``."""
    out: dict[str, dict] = {}
    if config_file:
        path = Path(config_file)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise UserError(f"config file not found: {path}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise UserError(f"malformed config file {path}: {exc}") from None
        for section, values in data.items():
            if not isinstance(values, dict):
                raise UserError(f"{path}: top-level key {section!r} must be a [section] table")
            out.setdefault(section, {}).update(values)
    for item in sets or []:
        key, sep, value = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not section or not name:
            raise UserError(f"--set expects section.key=value, got {item!r}")
        out.setdefault(section, {})[name] = parse_value(value.strip())
    return out


def build(settings_cls: type, section: str, values: dict) -> Any:
    """An instance of ``settings_cls`` with ``values`` applied; unknown keys or wrong types are
    a :class:`UserError` naming the valid keys."""
    fields = {f.name: f for f in dataclasses.fields(settings_cls)}
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise UserError(f"unknown setting {section}.{key} (valid: "
                            f"{', '.join(sorted(fields)) or 'none'})")
        default = getattr(settings_cls(), key)
        if isinstance(default, bool) and not isinstance(value, bool):
            raise UserError(f"{section}.{key} must be true or false, got {value!r}")
        if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if isinstance(default, tuple) and isinstance(value, list):
            value = tuple(float(v) if isinstance(v, int) and default and isinstance(
                default[0], float) else v for v in value)
        if default is not None and not isinstance(value, type(default)):
            raise UserError(f"{section}.{key} must be {type(default).__name__}, got {value!r}")
        kwargs[key] = value
    return settings_cls(**kwargs)


def check_sections(overrides: dict, known: set[str]) -> None:
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise UserError(f"unknown settings section {unknown[0]!r} "
                        f"(valid: {', '.join(sorted(known))})")
