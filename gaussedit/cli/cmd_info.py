"""``gaussedit info SCENE``: count, SH degree, bounding box, opacity and scale statistics."""

from __future__ import annotations

import argparse
import json
import sys

from gaussedit.io import load_scene
from gaussedit.io.scene_source import resolve_scene_source, source_rows, source_summary
from gaussedit.scene.stats import scene_summary


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "info",
        help="summarise a scene file",
        description="Print a scene's Gaussian count, SH degree, bounding box and opacity/scale statistics. "
        "Reads INRIA .ply, SuperSplat compressed .ply, antimatter15 .splat, Niantic .spz and PlayCanvas .sog "
        "(or its meta.json), or a 3DGS training-output folder (its newest point_cloud/iteration_N). Also prints the "
        "up axis (from the cameras that came with the scene, else estimated from the scene) with its confidence.",
    )
    p.add_argument("scene", help="scene file (.ply, .compressed.ply, .splat, .spz, .sog, meta.json) or training-output "
                   "folder")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run)


def _fmt(values: list[float]) -> str:
    return "(" + ", ".join(f"{v:.4g}" for v in values) + ")"


def run(args: argparse.Namespace) -> int:
    source = resolve_scene_source(args.scene)  # a training-output folder -> its newest point_cloud.ply
    gaussians = load_scene(source.file)
    summary = {"file": args.scene, **scene_summary(gaussians), **source_summary(source, gaussians)}
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    from rich.console import Console
    from rich.table import Table

    table = Table(title=args.scene, show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    table.add_row("Gaussians", f"{summary['count']:,}")
    table.add_row("SH degree", str(summary["sh_degree"]))
    for label, value in source_rows(summary):  # up axis (source, confidence), training output, cameras
        table.add_row(label, value)
    if summary["extras"]:
        table.add_row("extra properties", ", ".join(summary["extras"]))
    if summary["count"]:
        table.add_row("bounding box min", _fmt(summary["bbox_min"]))
        table.add_row("bounding box max", _fmt(summary["bbox_max"]))
        table.add_row("robust centre (1-99%)", _fmt(summary["center_robust"]))
        table.add_row("robust extent (1-99%)", _fmt(summary["extent_robust"]))
        for key, label in (("opacity", "opacity"), ("scale", "scale (linear)"), ("scale_max", "largest axis")):
            s = summary[key]
            table.add_row(label, "  ".join(f"{k} {s[k]:.4g}" for k in ("min", "p5", "median", "p95", "max", "mean")))
    Console().print(table)
    return 0
