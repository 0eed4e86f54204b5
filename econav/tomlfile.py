"""The one TOML reader of econav: training configs, experiments and SIL scenarios.

Every failure is a :class:`~econav.errors.ConfigError` (or the subclass the caller names) whose
message starts with the file: unreadable, not UTF-8, not TOML, an unknown key, a wrong value.
"""

from __future__ import annotations

import tomllib
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, TypeVar

from econav.errors import ConfigError

T = TypeVar("T")


def read_toml(path: str | Path, error: type[ConfigError] = ConfigError, label: str = "") -> dict[str, Any]:
    """The tables of a TOML file; ``error`` (a ConfigError) naming the file (after ``label``, e.g.
    the flag that named it) and the problem."""
    where = f"{label} {path}" if label else str(path)
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise error(f"{where}: {e.strerror or e}") from None
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError:
        raise error(f"{where}: not a text file (not UTF-8)") from None
    except tomllib.TOMLDecodeError as e:
        raise error(f"{where}: not TOML: {e}") from None


def from_table(cls: type[T], table: dict[str, Any], where: str, error: type[ConfigError] = ConfigError) -> T:
    """``cls(**table)`` for a dataclass ``cls``; ``error`` naming ``where`` (e.g. "cfg.toml [faults]")
    for an unknown key or a value the class refuses."""
    if not is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    unknown = sorted(set(table) - {f.name for f in fields(cls)})
    if unknown:
        raise error(f"{where}: unknown settings: {', '.join(unknown)}")
    try:
        return cls(**table)
    except (TypeError, ValueError) as e:
        raise error(f"{where}: {e}") from None
