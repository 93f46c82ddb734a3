"""``gaussedit plugins``: list every installed component and hook plugin, with its status."""

from __future__ import annotations

import argparse
import json
import sys

from gaussedit.errors import GaussEditError
from gaussedit.registry import Registry


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "plugins",
        help="list installed plugins (renderers, guidance, models, samplers, ...)",
        description="List every entry point gaussedit finds: kind, name, distribution and version, description, "
        "status. A plugin that fails to import is listed as broken with its error; the command still exits 0.",
    )
    p.add_argument("--json", action="store_true", help="print a JSON list instead of a table")
    p.add_argument(
        "--kind", help="only this kind (renderer, guidance, model, sampler, refiner, view_sampler, concept, encoder, hooks)"
    )
    p.set_defaults(func=run)


def check_kind(kind: str) -> None:
    """Refuse a ``--kind`` that is neither a component kind nor ``hooks`` (with the closest one suggested)."""
    import difflib

    from gaussedit.registry.spec import KINDS

    known = [*KINDS, "hooks"]
    if kind not in known:
        close = difflib.get_close_matches(kind, known, n=1)
        hint = f"did you mean {close[0]!r}? " if close else ""
        raise GaussEditError(f"--kind {kind!r} is not a plugin kind; {hint}expected one of {', '.join(known)}")


def run(args: argparse.Namespace) -> int:
    infos = Registry().plugins()
    if args.kind:
        check_kind(args.kind)
        infos = [i for i in infos if i.kind == args.kind]
    if args.json:
        json.dump([i.as_dict() for i in infos], sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    table = Table(title="gaussedit plugins")
    for col in ("kind", "name", "distribution"):
        table.add_column(col, no_wrap=True)
    for col in ("description", "status"):
        table.add_column(col, overflow="fold")
    for i in infos:
        dist = f"{i.distribution} {i.version}" if i.distribution else "?"
        status = "[green]ok[/]" if i.status == "ok" else f"[red]broken[/]: {escape(i.error or '')}"
        table.add_row(i.kind, i.name, escape(dist), escape(i.description), status)
    console = Console()
    if not console.is_terminal:  # pipes and files: wide enough that names never wrap
        console.width = max(console.width, 160)
    console.print(table)
    return 0
