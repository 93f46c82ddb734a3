"""Pipeline configs: TOML files, ``--set`` overrides, strict validation against config dataclasses."""

from gaussedit.config.pipeline import (
    ComponentRef,
    apply_overrides,
    builtin_pipelines,
    load_pipeline_mapping,
    normalize_components,
    parse_override,
    parse_toml,
    read_pipeline_text,
    toml_value,
)
from gaussedit.config.validate import config_to_dict, validate_dataclass

__all__ = [
    "ComponentRef",
    "apply_overrides",
    "builtin_pipelines",
    "config_to_dict",
    "load_pipeline_mapping",
    "normalize_components",
    "parse_override",
    "toml_value",
    "parse_toml",
    "read_pipeline_text",
    "validate_dataclass",
]
