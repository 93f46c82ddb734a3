"""Building a segmenter from its entry-point name and ``KEY=VALUE`` parameters (``gaussedit select`` and
``gaussedit ui``'s ``--segmenter`` / ``--segmenter-param``)."""

from __future__ import annotations

from typing import Any, Sequence

from gaussedit.errors import GaussEditError

DEFAULT_SEGMENTER = "region-grow"
"""The built-in segmenter (no weights)."""


def build_segmenter(registry: Any, name: str, items: Sequence[str], *, where: str = "--segmenter-param") -> Any:
    """The segmenter ``name`` of ``registry`` with parameters ``items`` (``KEY=VALUE``, the value read as TOML).

    Raises:
        GaussEditError: an item without ``=``, an unknown segmenter or parameter, a value of the wrong type; one line
            naming ``where``.
    """
    from gaussedit.config.pipeline import parse_override

    params: dict = {}
    for item in items:
        if "=" not in item or not item.partition("=")[0].strip():
            raise GaussEditError(f"{where} {item!r}: expected KEY=VALUE, e.g. colour_tolerance=20")
        keys, value = parse_override(item)
        params[".".join(keys)] = value
    return registry.create("segmenter", name, params, where=where)


__all__ = ["DEFAULT_SEGMENTER", "build_segmenter"]
