"""Validate plain mappings (from TOML files and ``--set`` overrides) against config dataclasses.

Validation is strict and typed: unknown keys, missing required keys and values of the wrong type are errors
naming the key (with its dotted path) and the expected type. Integers are accepted for floats and lists for
tuples, as TOML has no tuples; nothing else is coerced ("5" is not an int). Config text is data: it is parsed
by :mod:`tomllib`, never evaluated.
"""

from __future__ import annotations

import dataclasses
import json
import math
import typing
from functools import lru_cache
from typing import Any, Mapping, TypeVar

from pydantic import TypeAdapter, ValidationError

from gaussedit.errors import ConfigError

T = TypeVar("T")


@lru_cache(maxsize=None)
def _adapter(cls: type) -> TypeAdapter:
    return TypeAdapter(cls)


def _type_name(tp: Any) -> str:
    if isinstance(tp, type):
        return tp.__name__
    return str(tp).replace("typing.", "")


def _field_types(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # forward references that cannot be resolved: fall back to the raw annotations
        return {f.name: f.type for f in dataclasses.fields(cls)}


def _check_keys(cls: type, data: Mapping[str, Any], where: str) -> None:
    """Unknown and missing keys, recursively into nested dataclass fields (pydantic ignores extras)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where or 'config'}: expected a table of keys, got {type(data).__name__} {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    hints = _field_types(cls)
    for key in data:
        if key not in fields:
            import difflib

            close = difflib.get_close_matches(str(key), list(fields), n=3)
            hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
            known = ", ".join(sorted(fields)) or "(none)"
            raise ConfigError(f"{_join(where, key)}: unknown key{hint} (known keys: {known})")
    for name, f in fields.items():
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        if required and name not in data:
            raise ConfigError(f"{_join(where, name)}: missing required key of type {_type_name(hints.get(name))}")
        tp = hints.get(name)
        if name in data and dataclasses.is_dataclass(tp) and isinstance(tp, type):
            _check_keys(tp, data[name], _join(where, name))


def _join(where: str, key: Any) -> str:
    return f"{where}.{key}" if where else str(key)


def validate_dataclass(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Build ``cls`` from ``data`` with strict type checks.

    Args:
        cls: a dataclass type (stdlib or pydantic).
        data: the parameters, e.g. a TOML table.
        where: dotted prefix for messages ("guidance", "edit.lr").

    Raises:
        ConfigError: one line naming the key, the expected type and the value found.
    """
    _check_keys(cls, data, where)
    check_finite(data, where)
    try:
        payload = json.dumps(dict(data))
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where or 'config'}: values must be numbers, strings, booleans, lists or tables ({exc})")
    try:
        return _adapter(cls).validate_json(payload, strict=True)
    except ValidationError as exc:
        err = exc.errors()[0]
        loc = ".".join(str(p) for p in err["loc"])
        key = _join(where, loc) if loc else (where or "config")
        expected = _expected_type(cls, err["loc"])
        got = err.get("input")
        found = f"{type(got).__name__} {got!r}" if got is not None else "nothing"
        detail = err["msg"][0].lower() + err["msg"][1:]
        suffix = f" (expected {expected})" if expected else ""
        raise ConfigError(f"{key}: {detail}, got {found}{suffix}") from None


def check_finite(value: Any, where: str = "") -> None:
    """No NaN or infinity anywhere in a config value (nested tables and lists included): every float parameter is
    a finite number, so no range check downstream can be fooled by NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{where or 'config'}: must be a finite number, got {value}")
    if isinstance(value, Mapping):
        for key, item in value.items():
            check_finite(item, _join(where, key))
    elif isinstance(value, (list, tuple)):
        for index, item in enumerate(value):
            check_finite(item, _join(where, index))


def _expected_type(cls: type, loc: tuple) -> str | None:
    tp: Any = cls
    for part in loc:
        if dataclasses.is_dataclass(tp) and isinstance(part, str):
            tp = _field_types(tp).get(part)
        else:
            break
    return _type_name(tp) if tp is not None and tp is not cls else None


def config_to_dict(config: Any) -> dict[str, Any]:
    """A JSON-ready dict of a config dataclass (tuples become lists), for run reports."""
    return json.loads(_adapter(type(config)).dump_json(config))
