"""Pipeline files: TOML text naming components by entry-point name, plus ``--set key.path=value`` overrides.

A component section names its component with ``name`` and gives its parameters beside it::

    [renderer]
    name = "cpu"
    tile_size = 16

which becomes ``ComponentRef(name="cpu", params={"tile_size": 16})``. The parameters are validated later, by the
registry, against the component's own config dataclass. Built-in pipelines ship as TOML files inside the package
(``gaussedit/pipelines/NAME.toml``) and are named by ``NAME``.
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Mapping

import tomllib

from gaussedit.errors import ConfigError
from gaussedit.text_files import read_text_file


@dataclass
class ComponentRef:
    """A component chosen by entry-point name, with its (not yet validated) parameters."""

    name: str
    params: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_table(cls, table: Any, where: str) -> "ComponentRef":
        """``{"name": "cpu", "tile_size": 16}`` -> ``ComponentRef("cpu", {"tile_size": 16})``; a bare string is a
        name with no parameters."""
        if isinstance(table, ComponentRef):
            return table
        if isinstance(table, str):
            return cls(table)
        if not isinstance(table, Mapping):
            raise ConfigError(f"{where}: expected a table with a 'name' key or a component name, got {table!r}")
        if "name" not in table:
            raise ConfigError(f"{where}: missing required key 'name' (the component's entry-point name)")
        name = table["name"]
        if not isinstance(name, str):
            raise ConfigError(f"{where}.name: expected str, got {type(name).__name__} {name!r}")
        return cls(name, {k: copy.deepcopy(v) for k, v in table.items() if k != "name"})

    def to_table(self) -> dict[str, Any]:
        return {"name": self.name, **self.params}


def builtin_pipelines() -> list[str]:
    """Names of the pipelines shipped inside the package."""
    folder = resources.files("gaussedit") / "pipelines"
    if not folder.is_dir():
        return []
    return sorted(p.name[: -len(".toml")] for p in folder.iterdir() if p.name.endswith(".toml"))


def read_pipeline_text(source: str | Path) -> tuple[str, str]:
    """The TOML text of a pipeline file path or built-in pipeline name, and a label for messages."""
    path = Path(source)
    if path.suffix == ".toml" or path.exists():
        if not path.is_file():
            raise ConfigError(f"pipeline file {str(path)!r} does not exist; pass a .toml file or one of: "
                              f"{', '.join(builtin_pipelines())}")
        return read_text_file(path, what="pipeline file", error=ConfigError), str(path)
    name = str(source)
    if name not in builtin_pipelines():
        raise ConfigError(
            f"unknown pipeline {name!r}: pass a .toml file or a built-in pipeline name "
            f"({', '.join(builtin_pipelines()) or 'none shipped'})"
        )
    text = (resources.files("gaussedit") / "pipelines" / f"{name}.toml").read_text(encoding="utf-8")
    return text, f"built-in pipeline {name!r}"


def parse_toml(text: str, label: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{label}: invalid TOML: {exc}") from None


def toml_value(value: Any) -> str:
    """``value`` written as a TOML value, the right-hand side of a ``--set`` override."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string (the escapes JSON writes are TOML's)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise ConfigError(f"cannot write {value!r} as a TOML value")


def parse_override(item: str) -> tuple[list[str], Any]:
    """``"guidance.cfg_scale=50"`` -> (["guidance", "cfg_scale"], 50).

    The value is read as a TOML value (``50``, ``0.5``, ``true``, ``"text"``, ``[1, 2]``, ``{a = 1}``); a value
    that is not valid TOML is taken as a plain string, so ``--set prompt.object=red sphere`` works unquoted.
    """
    key, sep, raw = item.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"--set {item!r}: expected KEY.PATH=VALUE, e.g. --set guidance.cfg_scale=50")
    parts = key.split(".")
    if any(not p for p in parts):
        raise ConfigError(f"--set {item!r}: empty part in key path {key!r}")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return parts, value


def apply_overrides(data: dict[str, Any], overrides: Iterable[str]) -> dict[str, Any]:
    """A copy of ``data`` with every override applied in order (later ones win)."""
    out = copy.deepcopy(data)
    for item in overrides:
        parts, value = parse_override(item)
        node = out
        for i, part in enumerate(parts[:-1]):
            child = node.get(part)
            if child is None:
                child = node[part] = {}
            elif isinstance(child, str) and i == 0:  # "renderer = 'cpu'" shorthand, then --set renderer.x=1
                child = node[part] = {"name": child}
            elif not isinstance(child, dict):
                raise ConfigError(
                    f"--set {item!r}: {'.'.join(parts[: i + 1])} is a value ({child!r}), not a table"
                )
            node = child
        node[parts[-1]] = value
    return out


def load_pipeline_mapping(source: str | Path, overrides: Iterable[str] = ()) -> tuple[dict[str, Any], str]:
    """Read a pipeline (file or built-in name), apply ``--set`` overrides, return (mapping, label)."""
    text, label = read_pipeline_text(source)
    return apply_overrides(parse_toml(text, label), overrides), label


def normalize_components(data: Mapping[str, Any], keys: Iterable[str], where: str = "") -> dict[str, Any]:
    """A copy of ``data`` whose component sections (``keys``) are in the validated ``{name, params}`` form.

    Lets a config dataclass declare ``renderer: ComponentRef`` while the TOML writes the flat
    ``[renderer] name = "cpu"`` table. Sections that are absent or ``false`` are left out.
    """
    out = dict(data)
    for key in keys:
        if key in out and out[key] is not False and out[key] is not None:
            ref = ComponentRef.from_table(out[key], f"{where}.{key}" if where else key)
            out[key] = {"name": ref.name, "params": ref.params}
        elif key in out:
            out.pop(key)
    return out
