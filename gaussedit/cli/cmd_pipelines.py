"""``gaussedit pipelines``: list the built-in pipelines; ``gaussedit pipelines show NAME`` prints one as TOML."""

from __future__ import annotations

import argparse
import sys

from gaussedit.config import builtin_pipelines, read_pipeline_text
from gaussedit.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pipelines",
        help="list the built-in pipelines, or print one as TOML ('pipelines show NAME')",
        description="Without arguments: one line per built-in pipeline, its name and description. "
        "'gaussedit pipelines show NAME' prints the pipeline's TOML file, a starting point for your own "
        "(gaussedit pipelines show mock > my.toml).",
    )
    p.add_argument("action", nargs="?", choices=["list", "show"], default="list", help="list (default) or show")
    p.add_argument("name", nargs="?", help="the pipeline to show")
    p.set_defaults(func=run)


def describe(text: str) -> str:
    """A pipeline's one-line description: its ``description`` key, else its first comment line."""
    import tomllib

    try:
        value = tomllib.loads(text).get("description")
    except tomllib.TOMLDecodeError:
        value = None
    if isinstance(value, str) and value.strip():
        return " ".join(value.split())
    for line in text.splitlines():
        if line.startswith("#") and line.lstrip("# ").strip():
            return line.lstrip("# ").strip()
    return ""


def run(args: argparse.Namespace) -> int:
    names = builtin_pipelines()
    if args.action == "show":
        if not args.name:
            raise ConfigError(f"pipelines show needs a NAME, one of: {', '.join(names)}")
        if args.name not in names:
            raise ConfigError(f"unknown built-in pipeline {args.name!r}; built-in: {', '.join(names)}")
        text, _ = read_pipeline_text(args.name)
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
        return 0
    if args.name:
        raise ConfigError(f"unexpected argument {args.name!r}; did you mean 'gaussedit pipelines show {args.name}'?")
    width = max((len(n) for n in names), default=0)
    for name in names:
        text, _ = read_pipeline_text(name)
        sys.stdout.write(f"{name:<{width}}  {describe(text)}\n")
    return 0
