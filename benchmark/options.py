"""One check for option tables (a controller's options, an experiment's tables): unknown keys, then the values.

Every option set of the suite is a frozen dataclass whose ``__post_init__`` checks ranges and kinds; this module
adds the two checks a table from a TOML file needs before that: no key the dataclass does not know, and the values
of the right type (a string where a number belongs is named, not passed on to fail deep inside a solver).
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Collection, Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def check_keys(options: Mapping[str, Any] | None, valid: Collection[str], label: str) -> None:
    """ValueError naming the unknown keys of ``options`` and the valid ones."""
    unknown = sorted(set(options or {}) - set(valid))
    if unknown:
        raise ValueError(f"unknown {label} option(s) {unknown}; valid options: {', '.join(valid)}")


def _accepts(annotation: Any, value: Any) -> bool:
    """Whether ``value`` fits a (simple) type annotation: numbers for float, ints (not bools) for int, etc."""
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_accepts(a, value) for a in typing.get_args(annotation))
    if annotation is type(None):
        return value is None
    if annotation is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if annotation is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if annotation is bool:
        return isinstance(value, bool)
    if annotation is str:
        return isinstance(value, str)
    if origin is typing.Literal:
        return value in typing.get_args(annotation)
    return True  # containers and anything richer: the dataclass's own checks decide


def check_types(cls: type, values: Mapping[str, Any], label: str) -> None:
    """ValueError naming the first value of ``values`` that does not fit its field's type in dataclass ``cls``."""
    hints = typing.get_type_hints(cls)
    for name, value in values.items():
        if not _accepts(hints.get(name, Any), value):
            raise ValueError(f"{label} option {name} = {value!r}: expected {_type_name(hints[name])}")


def options_from_mapping(cls: type[T], options: Mapping[str, Any] | None, label: str) -> T:
    """``cls(**options)`` for a dataclass of options, with one clear ValueError for an unknown key, a value of the
    wrong type or one its own checks refuse (``label`` names the option set in the message)."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    check_keys(options, fields, label)
    values = dict(options or {})
    check_types(cls, values, label)
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{label} options: {err}") from err


def _type_name(annotation: Any) -> str:
    return getattr(annotation, "__name__", None) or str(annotation).replace("typing.", "")
