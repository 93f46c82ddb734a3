"""``gaussedit render SCENE --out DIR``: PNG views from an orbit or a cameras file."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import torch

from gaussedit.cli.args import finite_float
from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render",
        help="render PNG views of a scene",
        description="Render a scene to PNG files, from an orbit around the scene (default) or from a cameras "
        "file (NeRF transforms.json, or a COLMAP sparse model folder). Uses the 'cpu' renderer unless "
        "--renderer names another installed one (see 'gaussedit plugins').",
    )
    p.add_argument("scene", help="scene file (.ply, .compressed.ply, .splat)")
    p.add_argument("--out", required=True, help="output folder for view_000.png, ...")
    p.add_argument("--cameras", help="transforms.json or COLMAP model folder instead of an orbit")
    p.add_argument("--renderer", default="cpu", help="renderer entry-point name (default: cpu)")
    p.add_argument("--views", type=int, default=8, help="orbit: number of views (default 8)")
    p.add_argument("--size", type=int, default=256, help="orbit: image width and height in pixels (default 256)")
    p.add_argument("--elevation", type=finite_float, default=20.0, help="orbit: elevation in degrees (default 20)")
    p.add_argument("--fov", type=finite_float, default=50.0, help="orbit: horizontal field of view in degrees")
    p.add_argument("--radius", type=finite_float, help="orbit: camera distance (default: from the scene's extent)")
    p.add_argument("--up", default="+z", choices=["+z", "-z", "+y", "-y", "+x", "-x"], help="orbit: world up axis (default +z)")
    p.add_argument(
        "--background", default="0,0,0", help="background colour as R,G,B in [0, 1] (default 0,0,0)"
    )
    p.add_argument("--force", action="store_true", help="write into OUT even if it already holds PNG files")
    p.set_defaults(func=run)


def _parse_rgb(text: str) -> torch.Tensor:
    try:
        rgb = [float(v) for v in text.split(",")]
    except ValueError:
        rgb = []
    if len(rgb) != 3 or not all(0.0 <= v <= 1.0 for v in rgb):
        raise GaussEditError(f"--background {text!r}: expected R,G,B with values in [0, 1], e.g. 1,1,1")
    return torch.tensor(rgb)


def run(args: argparse.Namespace) -> int:
    from gaussedit.cameras import load_cameras, orbit_views
    from gaussedit.io import load_scene
    from gaussedit.io.images import save_png
    from gaussedit.registry import Registry
    from gaussedit.render import render_gaussians
    from gaussedit.render.budget import check_image_size
    from gaussedit.scene.stats import robust_bounds

    if args.views < 1 or args.size < 8:
        raise GaussEditError("--views must be at least 1 and --size at least 8")
    check_image_size(args.size, args.size, what="--size", fix="choose a smaller --size")
    if not -90 <= args.elevation <= 90:
        raise GaussEditError(f"--elevation {args.elevation:g}: expected degrees in [-90, 90]")
    if not 0 < args.fov < 180:
        raise GaussEditError(f"--fov {args.fov:g}: expected degrees in (0, 180)")
    if args.radius is not None and args.radius <= 0:
        raise GaussEditError(f"--radius {args.radius:g}: expected a positive distance")
    background = _parse_rgb(args.background)
    out = Path(args.out)
    if out.exists() and any(out.glob("view_*.png")) and not args.force:
        raise GaussEditError(f"{str(out)!r} already holds rendered views; pass --force or choose another --out")
    renderer = Registry().create("renderer", args.renderer)
    scene = load_scene(args.scene)
    if len(scene) == 0:
        raise GaussEditError(f"{args.scene}: the scene has no Gaussians to render")
    if args.cameras:
        cameras = load_cameras(args.cameras)
    else:
        center, extent = robust_bounds(scene)
        radius = args.radius if args.radius is not None else float(extent.norm()) * 1.1
        cameras = orbit_views(
            args.views,
            center=center,
            radius=radius,
            elevation_deg=args.elevation,
            fov_deg=args.fov,
            width=args.size,
            height=args.size,
            up_axis=args.up,
        )
    images = []
    with torch.no_grad():
        for i in range(len(cameras)):  # one camera at a time bounds memory on large scenes
            cam = cameras[i]
            renders, _, _ = render_gaussians(renderer, scene, cam, backgrounds=background[None].to(scene.dtype))
            images.append(renders[0, ..., :3].clamp(0, 1))
    out.mkdir(parents=True, exist_ok=True)
    for i, image in enumerate(images):
        save_png(image, out / f"view_{i:03d}.png")
    logger.info("wrote %d views to %s", len(images), out)
    return 0
