"""Find components through entry points, validate their configs, build them.

The registry never imports a plugin by module name: it only loads what installed distributions declare under
the groups in :data:`~gaussedit.registry.spec.KINDS`. Loading is lazy (a plugin is imported the first time it is
used or listed) and isolated (a plugin whose import fails is recorded as broken, with its distribution and error,
and breaks neither the other plugins nor the CLI).
"""

from __future__ import annotations

import difflib
import json
import logging
from importlib import metadata
from typing import Any, Iterable, Mapping

import pluggy

from gaussedit.config.validate import config_to_dict, validate_dataclass
from gaussedit.errors import GaussEditError, PluginError
from gaussedit.registry import failures, hookspecs
from gaussedit.registry.spec import HOOKS_GROUP, KINDS, SHARED_KINDS, BuildContext, ComponentSpec, PluginInfo

logger = logging.getLogger(__name__)

_GROUP_TO_KIND = {group: kind for kind, group in KINDS.items()}


class Registry:
    """Components by kind and entry-point name.

    Args:
        entry_points: the entry points to use; by default those of every installed distribution. Tests pass
            their own (any object with ``name``, ``group``, ``value``, ``load()`` and optionally ``dist``).
    """

    def __init__(self, entry_points: Iterable[Any] | None = None) -> None:
        if entry_points is None:
            entry_points = [ep for group in (*KINDS.values(), HOOKS_GROUP) for ep in metadata.entry_points(group=group)]
        self._entries: dict[tuple[str, str], list[Any]] = {}
        for ep in entry_points:
            kind = _GROUP_TO_KIND.get(ep.group, "hooks" if ep.group == HOOKS_GROUP else None)
            if kind is None:
                continue
            same = self._entries.setdefault((kind, ep.name), [])
            if all(other.value != ep.value for other in same):  # one distribution seen twice on sys.path
                same.append(ep)
        self._specs: dict[tuple[str, str], Any] = {}
        self._infos: dict[tuple[str, str], PluginInfo] = {
            key: _info(key[0], eps[0]) for key, eps in self._entries.items()
        }
        self._hooks: pluggy.PluginManager | None = None
        self._building: list[tuple[str, Any]] = []  # (where, config) of the builds in progress, outermost first

    # ------------------------------------------------------------------ lookup
    def names(self, kind: str) -> list[str]:
        """Entry-point names of one kind, sorted (broken ones included)."""
        _check_kind(kind)
        return sorted(name for k, name in self._entries if k == kind)

    def spec(self, kind: str, name: str) -> ComponentSpec:
        """The :class:`ComponentSpec` behind ``kind``/``name``, loading its plugin on first use.

        Raises:
            PluginError: unknown name (with the group and the closest known names), two distributions claiming
                the name, a plugin that fails to import, or one that exports something other than a
                ComponentSpec of this kind.
        """
        _check_kind(kind)
        key = (kind, name)
        if key not in self._entries:
            known = self.names(kind)
            close = difflib.get_close_matches(name, known, n=3, cutoff=0.5)
            hint = f"; did you mean {', '.join(repr(c) for c in close)}?" if close else ""
            listing = ", ".join(known) if known else "none installed"
            raise PluginError(
                f"unknown {kind} {name!r} in entry-point group '{KINDS[kind]}'{hint} (known: {listing}); "
                "run 'gaussedit plugins' to list what is installed"
            )
        self._load(key)
        info = self._infos[key]
        if info.status != "ok":
            raise PluginError(f"{kind} {name!r} from {info.distribution or 'an unknown distribution'} is broken: {info.error}")
        return self._specs[key]

    def info(self, kind: str, name: str) -> PluginInfo:
        """The :class:`PluginInfo` of ``kind``/``name`` (its distribution and version; loaded on first use)."""
        self.spec(kind, name)
        return self._infos[(kind, name)]

    def validate(self, kind: str, name: str, params: Mapping[str, Any] | None = None, *, where: str | None = None) -> Any:
        """Validate ``params`` against the component's config dataclass; return the config instance."""
        spec = self.spec(kind, name)
        return validate_dataclass(spec.config, dict(params or {}), where=where or kind)

    def create(
        self,
        kind: str,
        name: str,
        params: Mapping[str, Any] | None = None,
        context: BuildContext | None = None,
        *,
        where: str | None = None,
    ) -> Any:
        """Build a component: validate its params, then ``spec.build(config, context)``.

        Args:
            kind: "renderer", "guidance", "model", "sampler", "refiner", "view_sampler" or "concept".
            name: the entry-point name.
            params: parameters from the pipeline config (validated strictly).
            context: build context; a default CPU one with this registry when omitted. With a context, a component
                of the :data:`~gaussedit.registry.spec.SHARED_KINDS` ("model") is built once per distinct
                (name, validated config) and shared through ``context.cache``.
            where: dotted config path used in error messages (defaults to the kind).
        """
        where = self._nested_where(kind, params, where)
        config = self.validate(kind, name, params, where=where)
        if context is None:
            return self._build(kind, name, config, BuildContext(registry=self), where)
        key = _cache_key(kind, name, config, context)
        if key is not None and key in context.cache:
            logger.debug("sharing the %s %r already built with the same parameters", kind, name)
            return context.cache[key]
        component = self._build(kind, name, config, context, where)
        if key is not None:
            context.cache[key] = component
        return component

    def _build(self, kind: str, name: str, config: Any, context: BuildContext, where: str) -> Any:
        """``spec.build``; a plugin's exception becomes a one-line :class:`PluginFailure` naming the component."""
        spec = self.spec(kind, name)
        self._building.append((where, config))
        try:
            return spec.build(config, context)
        except (GaussEditError, failures.PluginFailure, KeyboardInterrupt):
            raise
        except Exception as exc:
            culprit = self.blame(exc) or self._infos[(kind, name)]
            raise failures.PluginFailure.raised(culprit, exc, "build", f" (building {where})") from exc
        finally:
            self._building.pop()

    def _nested_where(self, kind: str, params: Mapping[str, Any] | None, where: str | None) -> str:
        """The user's dotted path of a component built inside another one's build.

        A component building another (SDS its ``model`` from ``model_params``) often passes no ``where`` or a
        relative one; prefix it with the outer component's path and, without one, find the outer config field
        holding these parameters, so errors quote ``guidance.model_params.chanels``, not ``model.chanels``.
        """
        if not self._building:
            return where or kind
        outer, outer_config = self._building[-1]
        if where:
            return where if where == outer or where.startswith(outer + ".") else f"{outer}.{where}"
        wanted = dict(params or {})
        for field_name, value in vars(outer_config).items() if hasattr(outer_config, "__dict__") else ():
            if isinstance(value, Mapping) and dict(value) == wanted and field_name.endswith("params"):
                return f"{outer}.{field_name}"
        return f"{outer}.{kind}"

    def blame(self, exc: BaseException) -> PluginInfo | None:
        """The loaded plugin (entry point) whose code raised ``exc``, from the modules of its traceback frames.

        gaussedit's own modules are ignored; None when no third-party plugin's package is in the traceback.
        """
        return failures.blame(exc, [info for info in self._infos.values() if info.status == "ok"])

    # ------------------------------------------------------------------ listing
    def plugins(self) -> list[PluginInfo]:
        """Every entry point of every kind, loaded so its status and description are known."""
        for key in self._entries:
            self._load(key)
        self.hook_manager()
        return [self._infos[key] for key in sorted(self._entries)]

    # ------------------------------------------------------------------ hooks
    def hook_manager(self) -> pluggy.PluginManager:
        """A pluggy manager with gaussedit's hookspecs and every ``gaussedit.hooks`` plugin that loads."""
        if self._hooks is not None:
            return self._hooks
        pm = pluggy.PluginManager(hookspecs.PROJECT)
        pm.add_hookspecs(hookspecs)
        for (kind, name), eps in sorted(self._entries.items()):
            if kind != "hooks":
                continue
            info = self._infos[(kind, name)]
            try:
                plugin = eps[0].load()
                pm.register(plugin, name=f"{info.distribution}:{name}")
            except Exception as exc:  # a broken hook plugin must not break the run
                _mark_broken(info, exc)
                logger.warning("hook plugin %r from %s is broken: %s", name, info.distribution, info.error)
            else:
                info.status, info.description = "ok", _first_line(getattr(plugin, "__doc__", "") or "")
        self._hooks = pm
        return pm

    def names_of_hooks(self) -> list[str]:
        """Entry-point names of the ``gaussedit.hooks`` plugins, sorted (broken ones included)."""
        return sorted(name for k, name in self._entries if k == "hooks")

    def hook_plugin_name(self, name: str) -> str:
        """The name a hook entry point is registered under in :meth:`hook_manager` (``distribution:name``)."""
        return f"{self._infos[('hooks', name)].distribution}:{name}"

    # ------------------------------------------------------------------ internals
    def _load(self, key: tuple[str, str]) -> None:
        kind, name = key
        info = self._infos[key]
        if info.status != "unloaded" or kind == "hooks":
            return
        eps = self._entries[key]
        if len(eps) > 1:
            dists = ", ".join(sorted(str(_dist(ep)[0]) for ep in eps))
            info.status = "broken"
            info.error = f"name claimed by several distributions ({dists}); uninstall all but one"
            return
        try:
            obj = eps[0].load()
        except Exception as exc:
            _mark_broken(info, exc)
            logger.debug("plugin %s %r failed to import", kind, name, exc_info=True)
            return
        if not isinstance(obj, ComponentSpec) or obj.kind != kind:
            got = f"a ComponentSpec of kind {obj.kind!r}" if isinstance(obj, ComponentSpec) else type(obj).__name__
            info.status = "broken"
            info.error = f"{info.target} must be a gaussedit.registry.ComponentSpec of kind {kind!r}, got {got}"
            return
        self._specs[key] = obj
        info.status, info.description = "ok", obj.description


def _cache_key(kind: str, name: str, config: Any, context: BuildContext) -> tuple[str, ...] | None:
    """(kind, name, device, dtype, canonical JSON of ``config``) for a shared kind, else None (also when the
    config does not serialise to JSON; such a component is simply not shared)."""
    if kind not in SHARED_KINDS:
        return None
    try:
        canonical = json.dumps(config_to_dict(config), sort_keys=True, separators=(",", ":"))
    except Exception:  # an exotic config type: build it anew rather than guess at equality
        logger.debug("%s %r has a config that does not serialise to JSON; not sharing it", kind, name)
        return None
    return (kind, name, str(context.device), str(context.dtype), canonical)


def _check_kind(kind: str) -> None:
    if kind not in KINDS:
        raise PluginError(f"unknown component kind {kind!r}; expected one of {', '.join(sorted(KINDS))}")


def _dist(ep: Any) -> tuple[str | None, str | None]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return None, None
    return dist.metadata["Name"], dist.version


def _info(kind: str, ep: Any) -> PluginInfo:
    dist, version = _dist(ep)
    return PluginInfo(kind=kind, name=ep.name, target=ep.value, distribution=dist, version=version)


def _first_line(text: str) -> str:
    return text.strip().splitlines()[0] if text.strip() else ""


def _mark_broken(info: PluginInfo, exc: BaseException) -> None:
    info.status = "broken"
    info.error = f"{type(exc).__name__}: {_first_line(str(exc)) or 'no message'}"
