"""``gaussedit export-mesh SCENE --roi SPEC OUT``: the Gaussians inside an ROI as a vertex-coloured mesh.

Loads the scene, keeps the Gaussians whose centres are inside the ROI (:func:`gaussedit.scene.roi.parse_roi`,
:func:`~gaussedit.scene.roi.split_scene`), extracts a closed surface with :func:`gaussedit.mesh.extract.extract_mesh`
and writes it atomically as ``.glb``, ``.obj`` or ``.ply`` (by suffix). Every user error (bad ROI, empty ROI, no
surface, an existing OUT without ``--force``, an unsupported suffix) is one line on stderr with exit code 2, and
nothing is written; the input is never modified.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from gaussedit.cli.args import finite_float

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-mesh",
        help="export the Gaussians inside an ROI as a mesh (.glb, .obj, .ply)",
        description="Extract a closed, vertex-coloured triangle mesh from the Gaussians whose centres lie inside "
        "the ROI (marching cubes on their opacity density, iso level at half the median density at the "
        "Gaussians' centres unless --level is given) and write it by suffix as .glb, .obj or .ply. The output is "
        "written atomically.",
    )
    p.add_argument("scene", help="scene file (.ply, .compressed.ply, .splat)")
    p.add_argument("output", help="mesh file to write (.glb, .obj or .ply)")
    p.add_argument(
        "--roi",
        required=True,
        help="region whose Gaussians are meshed: box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX, sphere:CX,CY,CZ,R, "
        "obb:CX,CY,CZ,HX,HY,HZ,QW,QX,QY,QZ or select:FILE (a gaussedit select file of this scene)",
    )
    p.add_argument("--resolution", type=int, default=128, help="grid points along the longest side (default 128)")
    p.add_argument("--faces", type=int, help="decimate to at most about this many faces (default: no decimation)")
    p.add_argument(
        "--min-opacity", type=finite_float, default=0.05, help="ignore Gaussians less opaque than this (default 0.05)"
    )
    p.add_argument("--level", type=finite_float, help="absolute iso level of the opacity density (default: automatic)")
    p.add_argument(
        "--components", type=int, help="keep only this many largest connected pieces (default: keep all)"
    )
    p.add_argument("--force", action="store_true", help="overwrite OUTPUT if it exists")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gaussedit.cli.args import check_output_file
    from gaussedit.io import load_scene
    from gaussedit.mesh.extract import MESH_SUFFIXES, check_mesh_args, extract_mesh, save_mesh
    from gaussedit.scene.roi import parse_roi, split_scene

    src, dst = Path(args.scene), Path(args.output)
    check_output_file(dst, suffixes=tuple(MESH_SUFFIXES), inputs=(src,), force=args.force)
    check_mesh_args(args.resolution, args.level, args.min_opacity, args.faces, None, args.components)
    roi = parse_roi(args.roi)
    scene = load_scene(src)
    part = split_scene(scene, roi).inside
    mesh = extract_mesh(
        part,
        resolution=args.resolution,
        level=args.level,
        min_opacity=args.min_opacity,
        target_faces=args.faces,
        max_components=args.components,
    )
    save_mesh(mesh, dst)
    logger.info(
        "wrote %s: %d vertices, %d faces, watertight %s, from %d Gaussians inside %s",
        dst, len(mesh.vertices), len(mesh.faces), mesh.is_watertight, len(part), roi.to_spec(),
    )
    return 0
