"""The one TOML reader of econav (training configs, experiments, SIL scenarios) and the schema
its tables are checked against.

A table's schema is a dataclass. :func:`from_table` checks each key against the class's fields
and each value against the field's annotation (types, finite numbers, list lengths, nested
tables); the class's ``__post_init__`` checks ranges and enum values with :func:`check_range`
and :func:`check_choice`, which raise ``ValueError("<field>: must be ..., got ...")``. Every
failure is a :class:`~econav.errors.ConfigError` (or the subclass the caller names) whose
message names the file, the table and the field: ``scn.toml [faults] drop: must be a number in
[0, 1], got 2.0``.
"""

from __future__ import annotations

import math
import re
import tomllib
import types
from collections.abc import Iterable
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

from econav.errors import ConfigError

T = TypeVar("T")

SEED_LIMIT = 2**32
"""Seeds lie in [0, SEED_LIMIT): the range numpy's legacy seeding, torch and PyBullet all take."""

SCHEMA = "schema"
"""Key of a ``dict`` field's metadata naming the dataclass whose fields the dict overrides
(``field(default_factory=dict, metadata={SCHEMA: EnvConfig})``): :func:`from_table` checks the
dict's keys, types and ranges against that class."""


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
    except RecursionError:
        raise error(f"{where}: not TOML: arrays or tables nested too deep") from None


def from_table(cls: type[T], table: Any, where: str, error: type[ConfigError] = ConfigError) -> T:
    """``cls(**table)`` for a dataclass ``cls``, each value checked against its field's annotation
    (nested dataclasses from nested tables); ``error`` naming ``where`` (e.g. "cfg.toml [faults]")
    and the field for an unknown key, a value of the wrong type, a non-finite number, or a value
    the class's ``__post_init__`` refuses."""
    if not (isinstance(cls, type) and is_dataclass(cls)):
        raise TypeError(f"{cls!r} is not a dataclass")
    return _construct(cls, _check_values(cls, table, where, error), where, error)


def check_range(
    value: float | None,
    name: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = False,
    error: type[Exception] = ValueError,
) -> None:
    """Refuse a non-finite ``value`` or one outside [lo, hi] (``lo_open``/``hi_open``: the bound
    itself excluded; None: unbounded): ``error("<name>: must be a number in [lo, hi], got v")``.
    None passes (a field that may be unset)."""
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise error(f"{name}: must be a number, got {_show(value)}")
    ok = math.isfinite(value)
    if ok and lo is not None:
        ok = value > lo if lo_open else value >= lo
    if ok and hi is not None:
        ok = value < hi if hi_open else value <= hi
    if not ok:
        kind = "an integer" if isinstance(value, int) else "a number"
        if not math.isfinite(value):
            kind = "a finite number"
        if lo is not None and hi is not None:
            span = f" in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
        elif lo is not None:
            span = f" {'>' if lo_open else '>='} {_num(lo)}"
        elif hi is not None:
            span = f" {'<' if hi_open else '<='} {_num(hi)}"
        else:
            span = ""
        raise error(f"{name}: must be {kind}{span}, got {_show(value)}")


def check_seed(value: int | None, name: str, error: type[Exception] = ValueError) -> None:
    """Refuse a seed outside [0, SEED_LIMIT) (None passes: the default)."""
    check_range(value, name, 0, SEED_LIMIT, hi_open=True, error=error)


def check_choice(value: Any, name: str, choices: Iterable[Any], error: type[Exception] = ValueError) -> None:
    """Refuse a ``value`` not among ``choices``: ``error("<name>: must be one of 'a', 'b', got 'c'")``."""
    options = list(choices)
    if value not in options or isinstance(value, bool) != any(isinstance(c, bool) for c in options):
        raise error(f"{name}: must be one of {', '.join(_show(c) for c in options)}, got {_show(value)}")


class _MismatchError(Exception):
    """A value does not fit an annotation; ``args[0]`` says what it must be ("a number")."""


def _check_values(cls: type, table: Any, where: str, error: type[ConfigError]) -> dict[str, Any]:
    """``table``'s values converted to ``cls``'s field annotations (an int where a float is
    declared becomes a float, a list where a tuple is declared a tuple); ``error`` for a key
    that is not a field or a value that does not fit."""
    if not isinstance(table, dict):
        raise error(f"{where}: must be a table, got {_show(table)}")
    declared = {f.name: f for f in fields(cls) if f.init}
    unknown = sorted(str(k) for k in set(table) - set(declared))
    if unknown:
        raise error(f"{where}: unknown settings: {', '.join(unknown)}")
    hints = get_type_hints(cls)
    values: dict[str, Any] = {}
    for name, value in table.items():
        schema = declared[name].metadata.get(SCHEMA)
        if schema is not None:
            values[name] = _overrides(schema, value, _sub(where, name), error)
            continue
        try:
            values[name] = _convert(hints[name], value, _sub(where, name), error)
        except _MismatchError as m:
            raise error(f"{where} {name}: must be {m.args[0]}, got {_show(value)}") from None
    return values


def _construct(cls: type[T], values: dict[str, Any], where: str, error: type[ConfigError]) -> T:
    """``cls(**values)``; a refusal of its ``__post_init__`` as ``error`` naming ``where``."""
    missing = [
        f.name for f in fields(cls)  # type: ignore[arg-type]  # cls is a dataclass (from_table)
        if f.init and f.name not in values and f.default is MISSING and f.default_factory is MISSING
    ]  # fmt: skip
    if missing:
        raise error(f"{where}: missing settings: {', '.join(missing)}")
    try:
        return cls(**values)
    except (TypeError, ValueError) as e:
        message = str(e)
        head = re.split(r"[:.\[]", message, maxsplit=1)[0]  # "drop: ...", "gps_outage[0]: ..."
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]  # cls is a dataclass
        raise error(f"{where} {message}" if head in names else f"{where}: {message}") from None


def _overrides(schema: type, value: Any, where: str, error: type[ConfigError]) -> dict[str, Any]:
    """A table overriding some of ``schema``'s fields, checked as ``schema`` checks them."""
    values = _check_values(schema, value, where, error)
    _construct(schema, values, where, error)
    return values


def _convert(tp: Any, value: Any, where: str, error: type[ConfigError]) -> Any:
    """``value`` as annotation ``tp`` takes it; _MismatchError saying what it must be."""
    origin, args = get_origin(tp), get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        wanted = []
        for arm in args:
            if arm is type(None):
                if value is None:
                    return None
                continue
            try:
                return _convert(arm, value, where, error)
            except _MismatchError as m:
                wanted.append(m.args[0])
        raise _MismatchError(" or ".join(wanted))
    if origin is Literal:
        if any(value == a and type(value) is type(a) for a in args):
            return value
        raise _MismatchError(f"one of {', '.join(_show(a) for a in args)}")
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise _MismatchError("true or false")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise _MismatchError("an integer")
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            try:
                number = float(value)
            except OverflowError:
                raise _MismatchError("a finite number") from None
            if math.isfinite(number):
                return number
        raise _MismatchError("a finite number" if isinstance(value, float) else "a number")
    if tp is str:
        if isinstance(value, str):
            return value
        raise _MismatchError("a string")
    if tp is Path:
        if isinstance(value, str | Path):
            return Path(value)
        raise _MismatchError("a path (a string)")
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise _MismatchError(_describe(tp))
        fixed = origin is tuple and not (len(args) == 2 and args[1] is Ellipsis)
        if fixed and len(value) != len(args):
            raise _MismatchError(_describe(tp))
        kinds = args if fixed else [args[0] if args else Any] * len(value)
        try:
            items = [_convert(k, v, where, error) for k, v in zip(kinds, value, strict=True)]
        except _MismatchError:
            raise _MismatchError(_describe(tp)) from None
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise _MismatchError(_describe(tp))
        key_tp, value_tp = args or (Any, Any)
        try:
            return {
                _convert(key_tp, k, where, error): _convert(value_tp, v, where, error)
                for k, v in value.items()
            }
        except _MismatchError:
            raise _MismatchError(_describe(tp)) from None
    if isinstance(tp, type) and is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise _MismatchError("a table")
        return _construct(tp, _check_values(tp, value, where, error), where, error)
    if isinstance(tp, type):
        if isinstance(value, tp):
            return value
        raise _MismatchError(f"a {tp.__name__}")
    return value


def _describe(tp: Any, plural: bool = False) -> str:
    """What a value of annotation ``tp`` is, in words: "a list of 2 numbers"."""
    origin, args = get_origin(tp), get_args(tp)
    words = {bool: ("true or false", "booleans"), int: ("an integer", "integers"),
             float: ("a number", "numbers"), str: ("a string", "strings")}  # fmt: skip
    if tp in words:
        return words[tp][plural]
    if origin in (Union, types.UnionType):
        return " or ".join(_describe(a, plural) for a in args if a is not type(None))
    if origin is Literal:
        return f"one of {', '.join(_show(a) for a in args)}"
    if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
        kinds = {_describe(a, True) for a in args}
        inner = kinds.pop() if len(kinds) == 1 else "values"
        return f"lists of {len(args)} {inner}" if plural else f"a list of {len(args)} {inner}"
    if origin in (tuple, list):
        inner = _describe(args[0], True) if args else "values"
        return f"lists of {inner}" if plural else f"a list of {inner}"
    if origin is dict:
        inner = _describe(args[1], True) if args else "values"
        return f"tables of {inner}" if plural else f"a table of {inner}"
    return "tables" if plural else "a table"


def _sub(where: str, name: str) -> str:
    """The place of table ``name`` inside ``where``: "f.toml" -> "f.toml [name]",
    "f.toml [a]" -> "f.toml [a.name]"."""
    if where.endswith("]") and " [" in where:
        return f"{where[:-1]}.{name}]"
    return f"{where} [{name}]"


def _num(x: float) -> str:
    """A range bound as a person writes it: 0, 0.5, 2**32."""
    if isinstance(x, int):
        return f"2**{x.bit_length() - 1}" if x >= 2**16 and x & (x - 1) == 0 else str(x)
    return f"{x:g}"


def _show(value: Any) -> str:
    """A value as the user wrote it (TOML spelling for booleans), cut to 60 characters."""
    if isinstance(value, bool):
        return "true" if value else "false"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."
