"""The plugin registry: entry-point groups, component specs, lifecycle hooks."""

from gaussedit.registry.hookspecs import hookimpl
from gaussedit.registry.registry import Registry
from gaussedit.registry.spec import (
    HOOKS_GROUP,
    KINDS,
    SHARED_KINDS,
    BuildContext,
    ComponentSpec,
    EmptyConfig,
    PluginInfo,
)

__all__ = [
    "BuildContext",
    "ComponentSpec",
    "EmptyConfig",
    "HOOKS_GROUP",
    "KINDS",
    "PluginInfo",
    "Registry",
    "SHARED_KINDS",
    "hookimpl",
]
