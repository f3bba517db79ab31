"""Typed records to and from plain values (TOML tables, JSON documents, ``--param``, metadata
records): the one place that refuses unknown keys, for every frozen params dataclass of the
project, and the one conversion of records to plain values and back.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import MISSING, fields, is_dataclass
from enum import Enum
from pathlib import Path
from types import UnionType
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

import numpy as np

from appmap.errors import AppmapError, ConfigError

__all__ = ["check_keys", "from_mapping", "to_plain", "from_plain"]

P = TypeVar("P")


def check_keys(where: str, values: Mapping[str, Any], known: Iterable[str],
               error: type[AppmapError] = ConfigError) -> None:
    """Refuse keys of ``values`` that are not in ``known``, naming the valid ones.

    Raises
    ------
    ConfigError (or ``error``)
        ``"{where}: unknown key(s) [...]; valid keys are [...]"``.
    """
    known = sorted(set(known))
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise error(f"{where}: unknown key(s) {unknown}; valid keys are {known}")


def from_mapping(cls: type[P], values: Mapping[str, Any] | None, where: str | None = None) -> P:
    """The frozen dataclass ``cls`` built from ``values``: unknown keys refused, and a value
    of the wrong kind (a list where a number is expected, ...) a :class:`ConfigError` too."""
    where = where or cls.__name__
    values = dict(values or {})
    check_keys(where, values, [f.name for f in fields(cls)])
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: invalid values {values}: {exc}") from None


def to_plain(value: Any, *, strict_json: bool = False) -> Any:
    """Dataclasses, enums, paths, tuples and numpy scalars as plain JSON/TOML values.

    Dataclass fields holding arrays are left out (layouts and the like: for plots, not
    files). With ``strict_json`` non-finite floats become None (JSON has no NaN or
    infinity); otherwise they stay (a config's ``inf`` must read back as ``inf``).
    """
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: to_plain(getattr(value, f.name), strict_json=strict_json)
                for f in fields(value) if not isinstance(getattr(value, f.name), np.ndarray)}
    if isinstance(value, dict):
        return {str(k): to_plain(v, strict_json=strict_json) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_plain(v, strict_json=strict_json) for v in value]
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, (float, np.floating)):
        value = float(value)
        return None if strict_json and not math.isfinite(value) else value
    return value


def from_plain(hint: Any, value: Any, where: str = "value") -> Any:
    """The typed value of type ``hint`` (a dataclass, a tuple or dict type, a union with
    None, ``Path``, an enum, a scalar) that :func:`to_plain` made ``value`` of.

    A missing dataclass field takes its default, or None for an array field; a None where a
    float is expected reads as NaN (:func:`to_plain` wrote it for a non-finite float); a
    mapping where a tuple of pairs is expected reads as its items.
    """
    if hint is Any or hint is object:
        return value
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, UnionType):
        if value is None and type(None) in args:
            return None
        kinds = [a for a in args if a is not type(None)]
        for kind in kinds[:-1]:
            try:
                return from_plain(kind, value, where)
            except (TypeError, ValueError, KeyError):
                continue
        return from_plain(kinds[-1], value, where)
    if is_dataclass(hint):
        if not isinstance(value, Mapping):
            raise TypeError(f"{where}: expected a table for {hint.__name__}, got {value!r}")
        hints = get_type_hints(hint)
        kwargs = {}
        for f in fields(hint):
            if f.name in value:
                kwargs[f.name] = from_plain(hints[f.name], value[f.name], f"{where}.{f.name}")
            elif f.default is MISSING and f.default_factory is MISSING:
                if hints[f.name] is not np.ndarray:
                    raise KeyError(f"{where}: no {f.name!r}")
                kwargs[f.name] = None
        return hint(**kwargs)
    if origin is tuple:
        if isinstance(value, Mapping):
            value = list(value.items())
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(from_plain(args[0], v, where) for v in value)
        if args and len(args) != len(value):
            raise ValueError(f"{where}: expected {len(args)} values, got {value!r}")
        return tuple(from_plain(a, v, where) for a, v in zip(args, value, strict=False)) \
            if args else tuple(value)
    if origin is dict:
        kind = args[1] if args else Any
        return {k: from_plain(kind, v, where) for k, v in value.items()}
    if hint is float:
        return math.nan if value is None else float(value)
    if hint is Path:
        return Path(value)
    if isinstance(hint, type) and issubclass(hint, Enum):
        return hint(value)
    if hint is np.ndarray:
        return None if value is None else np.asarray(value)
    return value
