"""Plugin failures: an exception raised by third-party code, attributed to the entry point that raised it.

A plugin that raises is a bug in the plugin, not a mistake in the user's input, so it is not a
:class:`~gaussedit.errors.GaussEditError` (exit code 2) but a :class:`PluginFailure`: the CLI prints its one-line
message and exits with :data:`EXIT_PLUGIN_FAILURE` (1); ``--debug`` shows the plugin's traceback.
"""

from __future__ import annotations

from types import TracebackType
from typing import Iterable, Iterator

from gaussedit.registry.spec import PluginInfo

EXIT_PLUGIN_FAILURE = 1
"""Exit code of a run stopped by a plugin (hook or component) that raised."""

CORE_PACKAGE = "gaussedit"

KIND_LABELS = {"hooks": "hook", "view_sampler": "view sampler"}


def describe(info: PluginInfo) -> str:
    """``hook 'example-loss-logger' (gaussedit-example-plugin 0.1.0)``: kind, entry-point name, distribution."""
    kind = KIND_LABELS.get(info.kind, info.kind)
    dist = info.distribution or "unknown distribution"
    return f"{kind} {info.name!r} ({dist}{' ' + info.version if info.version else ''})"


def error_line(exc: BaseException) -> str:
    """``ValueError: boom`` on one line."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class PluginFailure(Exception):
    """A plugin raised; the message is one line naming it (kind, entry-point name, distribution).

    Attributes:
        plugin: the entry point blamed (None when the failing component could not be identified).
        error: the original exception (also ``__cause__``).
        during: what gaussedit was doing ("build", "run").
    """

    def __init__(self, message: str, plugin: PluginInfo | None, error: BaseException, during: str) -> None:
        super().__init__(message)
        self.plugin, self.error, self.during = plugin, error, during

    @classmethod
    def raised(cls, plugin: PluginInfo, error: BaseException, during: str, suffix: str = "") -> "PluginFailure":
        """``<describe(plugin)> raised <error_line(error)><suffix>``; ``during`` "build": ``failed to build:``;
        "output" (a :class:`~gaussedit.contracts.ContractViolation`): ``broke its output contract [check]: what;
        fix``, the conformance kit's line."""
        if during == "output":
            check = getattr(error, "check", "output")
            what = " ".join(str(error).split())
            return cls(f"{describe(plugin)} broke its output contract [{check}]: {what}{suffix}", plugin, error, during)
        verb = "failed to build:" if during == "build" else "raised"
        return cls(f"{describe(plugin)} {verb} {error_line(error)}{suffix}", plugin, error, during)

    @property
    def message(self) -> str:
        return str(self)


def top_package(target: str) -> str:
    """``"pkg.sub:ATTR"`` -> ``"pkg"``."""
    return target.partition(":")[0].split(".")[0]


def target_module(target: str) -> str:
    return target.partition(":")[0]


def traceback_modules(exc: BaseException) -> Iterator[str]:
    """Module names of the frames of ``exc``'s traceback, innermost first (then its cause's and context's)."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        seen.add(id(current))
        frames: list[str] = []
        tb: TracebackType | None = current.__traceback__
        while tb is not None:
            frames.append(str(tb.tb_frame.f_globals.get("__name__", "")))
            tb = tb.tb_next
        yield from reversed(frames)
        current = current.__cause__ or current.__context__


def blame(exc: BaseException, plugins: Iterable[PluginInfo]) -> PluginInfo | None:
    """The entry point whose code raised ``exc``: the innermost traceback frame in a plugin's package.

    gaussedit's own modules are never blamed (a built-in component that raises is a gaussedit bug). Among the
    entry points of the package a frame is in, the one whose target module is the frame's module (or its longest
    prefix) wins, so a distribution with a model and a hook plugin gets the right one named.
    """
    candidates = [p for p in plugins if top_package(p.target) != CORE_PACKAGE]
    by_top: dict[str, list[PluginInfo]] = {}
    for p in candidates:
        by_top.setdefault(top_package(p.target), []).append(p)
    for module in traceback_modules(exc):
        if not module or module.split(".")[0] == CORE_PACKAGE:
            continue
        options = by_top.get(module.split(".")[0])
        if not options:
            continue
        return max(options, key=lambda p: (_prefix_len(target_module(p.target), module), p.kind != "hooks"))
    return None


def _prefix_len(target: str, module: str) -> int:
    a, b = target.split("."), module.split(".")
    n = 0
    while n < min(len(a), len(b)) and a[n] == b[n]:
        n += 1
    return n
