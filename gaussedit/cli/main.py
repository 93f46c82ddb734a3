"""The ``gaussedit`` command line (also ``python -m gaussedit``).

Each subcommand lives in its own module of :mod:`gaussedit.cli` with a ``register(subparsers)`` function that
adds its parser and sets ``func`` to a ``run(args) -> int`` callable. User errors (any
:class:`~gaussedit.errors.GaussEditError`) print one line on stderr and exit with code 2, without a traceback
unless ``--debug`` is given. A plugin (hook or component) that raises is a bug in that plugin: one line naming
its kind, entry-point name and distribution, exit code 1 (traceback with ``--debug``; see docs/hooks.md).

Logging: gaussedit's loggers and those of installed plugin distributions (the top-level packages their entry
points name) share one handler and one format, at INFO (``--quiet``: WARNING, ``--debug``: DEBUG). Other
libraries' loggers (numba, onnx, PIL, ...) are left at Python's default, WARNING.
"""

from __future__ import annotations

import os

# torch and numba each bring an OpenMP runtime whose idle threads spin after every parallel region; on a busy
# machine that slows the CPU renderer several times. Passive waiting costs nothing on an idle one. Set before
# anything imports torch; a user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402
from typing import Sequence  # noqa: E402

from gaussedit import __version__  # noqa: E402
from gaussedit.errors import GaussEditError  # noqa: E402

logger = logging.getLogger("gaussedit")

EXIT_PLUGIN_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line, exit-2 error style."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    from gaussedit.cli import (
        cmd_batch,
        cmd_concept,
        cmd_convert,
        cmd_doctor,
        cmd_edit,
        cmd_eval,
        cmd_export_mesh,
        cmd_info,
        cmd_layers,
        cmd_pipelines,
        cmd_plugins,
        cmd_render,
        cmd_select,
        cmd_ui,
    )

    parser = _Parser(
        prog="gaussedit",
        description="Edit 3D Gaussian Splatting scenes with text and image prompts (GaussEdit).",
    )
    parser.add_argument("--version", action="version", version=f"gaussedit {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks and debug logs")
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for module in (cmd_edit, cmd_concept, cmd_info, cmd_convert, cmd_render, cmd_select, cmd_export_mesh, cmd_eval,
                   cmd_layers, cmd_plugins, cmd_pipelines, cmd_ui, cmd_batch, cmd_doctor):
        module.register(sub)
    return parser


def _configure_logging(debug: bool, quiet: bool) -> None:
    from rich.logging import RichHandler

    level = logging.DEBUG if debug else logging.WARNING if quiet else logging.INFO
    from rich.console import Console

    handler = RichHandler(
        console=Console(stderr=True), show_time=False, show_path=debug, rich_tracebacks=debug, markup=False
    )  # logs on stderr: stdout stays for data (--json, pipelines show)
    for name in ("gaussedit", *plugin_logger_names()):
        log = logging.getLogger(name)
        log.handlers[:] = [handler]
        log.setLevel(level)
        log.propagate = False


def plugin_logger_names() -> list[str]:
    """Top-level packages of the installed plugin entry points (without importing them), gaussedit's excluded."""
    from importlib import metadata

    from gaussedit.registry.spec import HOOKS_GROUP, KINDS

    names: set[str] = set()
    for group in (*KINDS.values(), HOOKS_GROUP):
        for ep in metadata.entry_points(group=group):
            top = ep.value.partition(":")[0].split(".")[0].strip()
            if top and top != "gaussedit":
                names.add(top)
    return sorted(names)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``gaussedit`` script; returns the process exit code."""
    parser = build_parser()
    from gaussedit.cli.args import join_signed_axis_values

    args = parser.parse_args(join_signed_axis_values(list(sys.argv[1:] if argv is None else argv)))  # --up -y
    _configure_logging(args.debug, args.quiet)
    from gaussedit.allocator import tune_allocator

    tune_allocator()  # large per-step buffers reused instead of faulted in anew (gaussedit/allocator.py)
    try:
        return int(args.func(args) or 0)
    except GaussEditError as exc:
        if args.debug:
            raise
        message = " ".join(str(exc).split())
        print(f"gaussedit {args.command}: error: {message}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:  # missing files, permissions, full disks: the user's to fix
        if args.debug:
            raise
        where = f" {exc.filename!r}" if getattr(exc, "filename", None) else ""
        print(f"gaussedit {args.command}: error:{where} {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"gaussedit {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:
        if args.debug or not _is_plugin_failure(exc):
            raise
        print(f"gaussedit {args.command}: {exc}", file=sys.stderr)
        return EXIT_PLUGIN_FAILURE


def _is_plugin_failure(exc: BaseException) -> bool:
    """Whether ``exc`` is a :class:`~gaussedit.registry.failures.PluginFailure` (imported lazily: the registry
    pulls in torch, which ``gaussedit --help`` does not need)."""
    from gaussedit.registry.failures import PluginFailure

    return isinstance(exc, PluginFailure)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
