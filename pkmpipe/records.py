"""Typed, frozen results to and from the plain mappings of a JSON artifact.

:func:`to_dict` turns a frozen dataclass into plain values (tuples as lists, nested records as
mappings); a field whose default is ``None`` is left out while it is ``None`` (*not computed*),
any other field is always written. A record that lays itself out differently defines its own
``to_dict()`` (and ``from_dict``), which both functions use.

:func:`from_dict` is the inverse, guided by the field annotations: ``float`` accepts ``null``
as NaN (what :func:`~pkmpipe.artifacts.json_ready` wrote for NaN and infinities), a missing
optional field is ``None``, unknown keys are ignored (an older or newer artifact loads), and a
union holding :class:`Skipped` is :class:`Skipped` where the mapping has a ``skipped`` key.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

__all__ = ["Skipped", "from_dict", "to_dict"]

R = TypeVar("R")


@dataclass(frozen=True)
class Skipped:
    """A part of a result that was not computed, and why (one line)."""

    skipped: str


def to_dict(record: Any) -> dict[str, Any]:
    """The plain mapping of the dataclass ``record`` (module docstring)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(record):
        value = getattr(record, f.name)
        if value is None and f.default is None:
            continue
        out[f.name] = _plain(value)
    return out


def _plain(value: Any) -> Any:
    if hasattr(value, "to_dict"):
        return value.to_dict()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_dict(value)
    if isinstance(value, Mapping):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def from_dict(cls: type[R], data: Mapping[str, Any]) -> R:
    """The record ``cls`` from its mapping (module docstring).

    Raises
    ------
    KeyError
        A required field is missing.
    """
    hints = _hints(typing.cast(Any, cls))
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if not f.init:
            continue
        if f.name in data:
            kwargs[f.name] = decode(hints[f.name], data[f.name])
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise KeyError(f"{cls.__name__}.{f.name}")
    return cls(**kwargs)


@functools.cache
def _hints(cls: Any) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def decode(tp: Any, value: Any) -> Any:
    """``value`` (plain, as read from JSON) as the annotation ``tp`` says."""
    if tp is Any:
        return value
    origin = typing.get_origin(tp)
    if origin in (types.UnionType, typing.Union):
        args = typing.get_args(tp)
        if value is None:
            return math.nan if float in args else None
        if Skipped in args and isinstance(value, Mapping) and "skipped" in value:
            return Skipped(str(value["skipped"]))
        rest = [a for a in args if a not in (type(None), Skipped)]
        return decode(rest[0] if len(rest) == 1 else Any, value)
    if tp is float:
        return math.nan if value is None else float(value)
    if tp in (int, str, bool):
        return tp(value)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(decode(args[0], v) for v in value)
        return tuple(decode(a, v) for a, v in zip(args, value, strict=True))
    if origin in (dict, Mapping):
        _, vt = typing.get_args(tp)
        return {k: decode(vt, v) for k, v in value.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        own = getattr(tp, "from_dict", None)
        return own(value) if own is not None else from_dict(tp, value)
    return value
