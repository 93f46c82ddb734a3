"""``[hooks.NAME]`` pipeline sections: switch hook plugins off per run and give them validated parameters.

::

    [hooks.example-loss-logger]
    enabled = true      # false: this run does not call the plugin at all
    every = 10          # any other key: a field of the plugin's CONFIG dataclass

A hook plugin declares its parameters with a ``CONFIG`` dataclass type (module attribute, or attribute of the
registered object) and receives the validated instance through the ``gaussedit_configure(config)`` hook. The
edit engine calls hooks through :func:`run_hook_manager`, a fresh pluggy manager holding only the enabled
plugins: the registry's shared manager is never changed.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from typing import Any, Mapping

import pluggy

from gaussedit.config.validate import validate_dataclass
from gaussedit.errors import ConfigError
from gaussedit.registry import hookspecs
from gaussedit.registry.spec import EmptyConfig

logger = logging.getLogger(__name__)


@dataclass
class HookSetting:
    """One hook plugin's settings for a run: on or off, and its validated config (None when off)."""

    name: str
    enabled: bool
    config: Any = None


def check_hooks_section(hooks: Any, where: str = "hooks") -> None:
    """Shape checks that need no registry: a table of tables, ``enabled`` a boolean.

    Raises:
        ConfigError: naming ``hooks.NAME`` or ``hooks.NAME.enabled``.
    """
    if not isinstance(hooks, Mapping):
        raise ConfigError(f"{where}: expected a table of [hooks.NAME] tables, got {type(hooks).__name__} {hooks!r}")
    for name, section in hooks.items():
        if not isinstance(section, Mapping):
            raise ConfigError(f"{where}.{name}: expected a table (e.g. enabled = false), got {section!r}")
        if "enabled" in section and not isinstance(section["enabled"], bool):
            raise ConfigError(f"{where}.{name}.enabled: expected bool, got {section['enabled']!r}")


def _config_type(plugin: Any) -> type:
    cfg = getattr(plugin, "CONFIG", None)
    if cfg is None:
        return EmptyConfig
    if not (isinstance(cfg, type) and dataclasses.is_dataclass(cfg)):
        raise ConfigError(f"hook plugin {plugin!r}: CONFIG must be a dataclass type, got {cfg!r}")
    return cfg


def hook_settings(registry: Any, hooks: Mapping[str, Mapping[str, Any]]) -> dict[str, HookSetting]:
    """Validate ``[hooks.*]`` against the installed hook plugins; one :class:`HookSetting` per installed hook.

    Raises:
        ConfigError: an unknown hook name (listing the installed ones), ``hooks.NAME.key`` not in the plugin's
            CONFIG, or a value of the wrong type.
    """
    check_hooks_section(hooks)
    pm = registry.hook_manager()
    installed = registry.names_of_hooks()
    unknown = sorted(set(hooks) - set(installed))
    if unknown:
        listing = ", ".join(installed) or "none installed"
        raise ConfigError(
            f"hooks.{unknown[0]}: unknown hook plugin (installed hooks: {listing}); run 'gaussedit plugins'"
        )
    settings: dict[str, HookSetting] = {}
    for name in installed:
        section = dict(hooks.get(name, {}))
        enabled = bool(section.pop("enabled", True))
        plugin = pm.get_plugin(registry.hook_plugin_name(name))
        if plugin is None:  # broken: already warned about by the registry
            settings[name] = HookSetting(name, False)
            continue
        config = validate_dataclass(_config_type(plugin), section, where=f"hooks.{name}") if enabled else None
        settings[name] = HookSetting(name, enabled, config)
    return settings


def run_hook_manager(registry: Any, settings: Mapping[str, HookSetting]) -> pluggy.PluginManager:
    """A new manager with every plugin of the registry's manager except the disabled hook plugins.

    Plugins registered directly on the shared manager (tests, embedding code) are kept. Each enabled entry-point
    plugin then gets its own config through ``gaussedit_configure``.
    """
    shared = registry.hook_manager()
    disabled = {registry.hook_plugin_name(s.name) for s in settings.values() if not s.enabled}
    pm = pluggy.PluginManager(hookspecs.PROJECT)
    pm.add_hookspecs(hookspecs)
    for plugin_name, plugin in shared.list_name_plugin():
        if plugin_name in disabled or plugin is None:
            continue
        pm.register(plugin, name=plugin_name)
    for setting in settings.values():
        if not setting.enabled:
            logger.debug("hook plugin %r is disabled for this run", setting.name)
            continue
        plugin = pm.get_plugin(registry.hook_plugin_name(setting.name))
        if plugin is None:
            continue
        others = [p for p in pm.get_plugins() if p is not plugin]
        pm.subset_hook_caller("gaussedit_configure", remove_plugins=others)(config=setting.config)
    return pm
