"""``gaussedit convert IN OUT``: convert between scene formats, chosen by suffix."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from gaussedit.io import load_scene, save_scene

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "convert",
        help="convert a scene between formats",
        description="Convert a scene. Input: INRIA .ply (binary or ASCII), SuperSplat .compressed.ply, "
        ".splat, Niantic .spz (v2-v4), PlayCanvas .sog (or its meta.json). Output by suffix: .ply (INRIA layout), "
        ".splat or .spz (version 3). The output is written atomically.",
    )
    p.add_argument("input", help="scene to read")
    p.add_argument("output", help="file to write (.ply, .splat or .spz)")
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gaussedit.cli.args import check_output_file

    src, dst = Path(args.input), Path(args.output)
    check_output_file(dst, inputs=(src,), force=args.force)
    scene = load_scene(src)
    save_scene(scene, dst)
    logger.info("wrote %s (%d Gaussians, SH degree %d)", dst, len(scene), scene.sh_degree)
    return 0
