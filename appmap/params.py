"""Parameters from plain mappings (TOML tables, ``--param``, metadata records): the one place
that refuses unknown keys, for every frozen params dataclass of the project.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import fields
from typing import Any, TypeVar

from appmap.errors import ConfigError

__all__ = ["check_keys", "from_mapping"]

P = TypeVar("P")


def check_keys(where: str, values: Mapping[str, Any], known: Iterable[str]) -> None:
    """Refuse keys of ``values`` that are not in ``known``, naming the valid ones.

    Raises
    ------
    ConfigError
        ``"{where}: unknown key(s) [...]; valid keys are [...]"``.
    """
    known = sorted(set(known))
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; valid keys are {known}")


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
