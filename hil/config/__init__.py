"""Typed parameter blocks read from TOML, with errors that name file, key, expected and found.

Every component keeps its parameters in a frozen dataclass with SI-suffixed field names and
documented defaults. :func:`from_dict` builds one from a (possibly partial) mapping, rejecting
unknown keys (suggesting the near miss) and wrong types. Nested dataclasses are nested tables.

>>> from dataclasses import dataclass
>>> @dataclass(frozen=True)
... class P:
...     gain: float = 1.0
>>> from_dict(P, {"gain": 2}).gain
2.0
"""

from __future__ import annotations

import dataclasses
import difflib
import sys
import types
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

from hil.config.files import read_toml
from hil.errors import ConfigError

T = TypeVar("T")

#: The largest finite float: a number beyond it (an integer of 309 digits and more) is not finite.
_MAX_FLOAT = sys.float_info.max


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file (:func:`hil.config.files.read_toml`: bounded, UTF-8); a missing, oversized,
    undecodable or malformed file is a :class:`ConfigError` naming it."""
    return read_toml(path)


def is_finite_number(value: Any) -> bool:
    """True for an int or float (not a bool) that is finite as a float: NaN, inf and an integer
    too large for a float (``math.isfinite`` raises ``OverflowError`` on one) are not."""
    return not isinstance(value, bool) and isinstance(value, (int, float)) and abs(value) <= _MAX_FLOAT


def near_miss(word: str, choices: typing.Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest choice, or an empty string."""
    best = difflib.get_close_matches(word, list(choices), n=1, cutoff=0.6)
    return f" (did you mean '{best[0]}'?)" if best else ""


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", str(tp))


def _coerce(value: Any, tp: Any, key: str, file: str | None) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors: list[ConfigError] = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key, file)
            except ConfigError as exc:
                # A table meant for a dataclass member: its own error (unknown key, near miss) is the
                # useful one, not "expected X or None".
                if isinstance(value, Mapping) and dataclasses.is_dataclass(arg):
                    raise
                errors.append(exc)
        raise ConfigError(f"expected {' or '.join(_type_name(a) for a in args)}, found {value!r}", file=file, key=key)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"expected one of {', '.join(map(repr, args))}, found {value!r}"
                              + (near_miss(str(value), map(str, args)) if isinstance(value, str) else ""),
                              file=file, key=key)
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"expected a table, found {value!r}", file=file, key=key)
        return from_dict(tp, value, key=key, file=file)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"expected an array, found {value!r}", file=file, key=key)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"expected an array of {len(args)} values, found {len(value)}", file=file, key=key)
            items = [_coerce(v, a, f"{key}[{i}]", file) for i, (v, a) in enumerate(zip(value, args))]
        else:
            item_tp = args[0] if args else Any
            items = [_coerce(v, item_tp, f"{key}[{i}]", file) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"expected a table, found {value!r}", file=file, key=key)
        return dict(value)
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"expected true or false, found {value!r}", file=file, key=key)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"expected a number, found {value!r}", file=file, key=key)
        if not abs(value) <= _MAX_FLOAT:       # NaN, inf, and an integer too large for a float
            raise ConfigError(f"expected a finite number, found {value!r}", file=file, key=key)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"expected an integer, found {value!r}", file=file, key=key)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, found {value!r}", file=file, key=key)
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"expected {_type_name(tp)}, found {value!r}", file=file, key=key)
    return value


def from_dict(cls: type[T], data: Mapping[str, Any] | None, *, key: str = "", file: str | None = None) -> T:
    """Build the dataclass ``cls`` from ``data`` (missing keys keep their defaults).

    Unknown keys and wrong types raise :class:`ConfigError` naming ``file`` and the dotted key.
    After construction, a dataclass may validate ranges in ``__post_init__`` by raising
    ``ValueError``; it is re-raised as a :class:`ConfigError` with the same location.
    """
    data = dict(data or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        path = f"{key}.{name}" if key else name
        if name not in fields:
            raise ConfigError(f"unknown key{near_miss(name, fields)}; known keys: {', '.join(sorted(fields))}",
                              file=file, key=path)
        kwargs[name] = _coerce(value, hints[name], path, file)
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        # check_range messages start with the field name: make it part of the key path.
        msg = str(exc)
        head, sep, rest = msg.partition(": ")
        if sep and head.split("[")[0].split(".")[0] in fields:
            raise ConfigError(rest, file=file, key=f"{key}.{head}" if key else head) from None
        raise ConfigError(msg, file=file, key=key or None) from None


def to_dict(obj: Any) -> Any:
    """A dataclass (tree) as plain TOML/JSON-able values."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                *, lo_open: bool = False, hi_open: bool = False, unit: str = "") -> None:
    """Raise ``ValueError`` naming ``name`` when ``value`` is outside [lo, hi] (for ``__post_init__``)."""
    u = f" {unit}" if unit else ""
    if not abs(value) <= _MAX_FLOAT:           # NaN, inf, and an integer too large for a float
        raise ValueError(f"{name}: expected a finite number, found {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        raise ValueError(f"{name}: expected {'>' if lo_open else '>='} {lo}{u}, found {value}{u}")
    if hi is not None and (value > hi or (hi_open and value == hi)):
        raise ValueError(f"{name}: expected {'<' if hi_open else '<='} {hi}{u}, found {value}{u}")
