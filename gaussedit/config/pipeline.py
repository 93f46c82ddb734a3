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


def is_pipeline_file(source: str | Path) -> bool:
    """Whether ``source`` names a pipeline file (a ``.toml`` path or an existing path) rather than a built-in."""
    return Path(source).suffix == ".toml" or Path(source).exists()


def pipeline_identity(source: str | Path) -> str:
    """What tells two pipelines apart in an ``extends`` chain: the resolved path of a file, a built-in's name."""
    return str(Path(source).resolve()) if is_pipeline_file(source) else f"built-in {source}"


def read_pipeline_text(source: str | Path) -> tuple[str, str]:
    """The TOML text of a pipeline file path or built-in pipeline name, and a label for messages."""
    path = Path(source)
    if is_pipeline_file(path):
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


#: How many ``extends`` a pipeline may chain (a file extending a file extending a built-in is 2).
MAX_EXTENDS_DEPTH = 8


def load_pipeline_mapping(source: str | Path, overrides: Iterable[str] = ()) -> tuple[dict[str, Any], str]:
    """Read a pipeline (file or built-in name), resolve its ``extends``, apply ``--set`` overrides, return
    (mapping, label)."""
    data, label = read_pipeline_mapping(source)
    return apply_overrides(data, overrides), label


def read_pipeline_mapping(source: str | Path, _chain: tuple[str, ...] = ()) -> tuple[dict[str, Any], str]:
    """The mapping of a pipeline file or built-in name with its ``extends`` resolved (no overrides), and its label.

    ``extends = "mock"`` (a built-in name, or a ``.toml`` path relative to the extending file's folder) starts
    from that pipeline and lays this file's keys over it with :func:`merge_pipelines`. Chains are followed up to
    ``MAX_EXTENDS_DEPTH``; a cycle is a ConfigError naming it.
    """
    text, label = read_pipeline_text(source)
    data = parse_toml(text, label)
    if "extends" not in data:
        return data, label
    base = data.pop("extends")
    if not isinstance(base, str) or not base:
        raise ConfigError(f"{label}: extends: expected a built-in pipeline name or a .toml path, got {base!r}")
    base_source = base
    if is_pipeline_file(source) and is_pipeline_file(Path(source).parent / base):
        base_source = Path(source).parent / base  # a file extends a path relative to its own folder
    chain, key = (*_chain, pipeline_identity(source)), pipeline_identity(base_source)
    if key in chain:
        raise ConfigError(f"{label}: extends {base!r} makes a cycle ({' -> '.join([*chain, key])})")
    if len(chain) > MAX_EXTENDS_DEPTH:
        raise ConfigError(f"{label}: more than {MAX_EXTENDS_DEPTH} pipelines chained by extends")
    try:
        base_data, _ = read_pipeline_mapping(base_source, chain)
    except ConfigError as exc:
        raise ConfigError(f"{label}: extends {base!r}: {exc}") from None
    return merge_pipelines(base_data, data), label


def merge_pipelines(base: Mapping[str, Any], layer: Mapping[str, Any]) -> dict[str, Any]:
    """``layer`` laid over ``base``: tables merge key by key, every other value (arrays included) replaces.

    A component table whose ``name`` differs from the base table's replaces it whole, since the other component's
    parameters would not fit the new one (``[guidance] name = "compose"`` over ``mock``'s SDS guidance drops its
    ``model`` and ``cfg_scale``); a table with the same name, or none, keeps the base's other keys. For the same
    reason a reference that changes drops the base's parameters of it: ``model = "sd-onnx"`` over ``mock``'s
    ``model = "mock-shape"`` keeps none of its ``model_params`` (the layer's own ``model_params`` are taken whole).
    """
    out = copy.deepcopy(dict(base))
    for key, value in layer.items():
        old = out.get(key)
        if isinstance(value, Mapping) and isinstance(old, Mapping) and value.get("name", old.get("name")) == old.get("name"):
            out[key] = merge_pipelines(old, value)
        else:
            out[key] = copy.deepcopy(value)
    for key, value in layer.items():  # model = "sd-onnx" over "mock-shape" keeps none of mock-shape's model_params
        params = f"{key}_params"
        if isinstance(value, str) and base.get(key) not in (None, value) and params in base:
            if params in layer:
                out[params] = copy.deepcopy(layer[params])
            else:
                out.pop(params)
    return out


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
