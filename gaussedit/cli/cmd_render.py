"""``gaussedit render SCENE --out DIR | --turntable FILE``: PNG views from an orbit or a cameras file, and/or a
turntable video (``.mp4`` or ``.gif``) orbiting the scene about its up axis."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

import torch

from gaussedit.cli.args import finite_float
from gaussedit.cli.orbit_args import SceneOrbit, add_orbit_arguments, check_orbit_arguments
from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "render",
        help="render PNG views or a turntable video of a scene",
        description="Render a scene to PNG files (--out), from an orbit around the scene (default) or from a cameras "
        "file (NeRF transforms.json, INRIA cameras.json, a 3DGS training-output folder, or a COLMAP sparse model "
        "folder), and/or to a turntable video (--turntable out.mp4 or out.gif: --frames views on the orbit, "
        "--fps). Orbits turn about the scene's up axis: --up, else the cameras that came with the scene (or "
        "--cameras), else an estimate from the scene (see 'gaussedit info'). SCENE is a scene file or a 3DGS "
        "training-output folder (its newest point_cloud/iteration_N). Uses the 'cpu' renderer unless --renderer "
        "names another installed one (see 'gaussedit plugins').",
    )
    p.add_argument("scene", help="scene file (.ply, .compressed.ply, .splat, .spz, .sog) or training-output folder")
    p.add_argument("--out", help="output folder for view_000.png, ... (needed unless --turntable is given)")
    p.add_argument("--turntable", metavar="FILE", help="also (or only) write a turntable video, .mp4 or .gif")
    p.add_argument("--cameras", help="transforms.json, cameras.json, training-output or COLMAP model folder instead "
                   "of an orbit (for --out; also gives the up axis)")  # fmt: skip
    p.add_argument("--renderer", default="cpu", help="renderer entry-point name (default: cpu)")
    add_orbit_arguments(p, size_help="orbit and turntable: image width and height in pixels")
    p.add_argument("--frames", type=int, default=36, help="turntable: frames in one turn (default 36)")
    p.add_argument("--fps", type=finite_float, default=12.0, help="turntable: frames per second (default 12)")
    p.add_argument(
        "--background", default="1,1,1",
        help="background colour as R,G,B in [0, 1] (default 1,1,1: white, as behind the edit's previews and renders)",
    )
    p.add_argument("--force", action="store_true", help="write into OUT even if it already holds PNG files, and "
                   "replace an existing --turntable file")  # fmt: skip
    p.set_defaults(func=run)


def _parse_rgb(text: str) -> torch.Tensor:
    try:
        rgb = [float(v) for v in text.split(",")]
    except ValueError:
        rgb = []
    if len(rgb) != 3 or not all(0.0 <= v <= 1.0 for v in rgb):
        raise GaussEditError(f"--background {text!r}: expected R,G,B with values in [0, 1], e.g. 1,1,1")
    return torch.tensor(rgb)


def _check_turntable(args: argparse.Namespace) -> Path | None:
    """The turntable path, checked before anything is rendered (suffix, folder, overwrite, frames, fps)."""
    from gaussedit.io.video import video_suffix

    if args.turntable is None:
        return None
    path = Path(args.turntable)
    video_suffix(path, "--turntable")
    if args.frames < 1:
        raise GaussEditError(f"--frames {args.frames}: a turntable needs at least 1 frame")
    if not args.fps > 0:
        raise GaussEditError(f"--fps {args.fps:g}: expected a positive frame rate")
    if path.is_dir():
        raise GaussEditError(f"--turntable {str(path)!r} is a folder; give a file name ending in .mp4 or .gif")
    if not (path.parent if str(path.parent) else Path(".")).is_dir():
        raise GaussEditError(f"--turntable {str(path)!r}: folder {str(path.parent)!r} does not exist; create it first")
    if path.exists() and not args.force:
        raise GaussEditError(f"--turntable {str(path)!r} already exists; pass --force to replace it")
    return path


def run(args: argparse.Namespace) -> int:
    from gaussedit.cameras import load_cameras
    from gaussedit.io import load_scene
    from gaussedit.io.images import save_png
    from gaussedit.io.scene_source import resolve_scene_source
    from gaussedit.io.video import write_video
    from gaussedit.registry import Registry
    from gaussedit.render import render_gaussians
    from gaussedit.run.folder import check_writable_folder

    if args.out is None and args.turntable is None:
        raise GaussEditError("nothing to write: pass --out DIR for PNG views and/or --turntable FILE.mp4|.gif")
    check_orbit_arguments(args)
    background = _parse_rgb(args.background)
    out = Path(args.out) if args.out is not None else None
    if out is not None:
        check_writable_folder(out)  # a file, or a folder that cannot be written: before any reading
    if out is not None and out.exists() and any(out.glob("view_*.png")) and not args.force:
        raise GaussEditError(f"{str(out)!r} already holds rendered views; pass --force or choose another --out")
    turntable = _check_turntable(args)
    renderer = Registry().create("renderer", args.renderer)
    source = resolve_scene_source(args.scene)
    scene = load_scene(source.file)
    if len(scene) == 0:
        raise GaussEditError(f"{args.scene}: the scene has no Gaussians to render")
    cameras = load_cameras(args.cameras) if args.cameras and out is not None else None
    orbit = SceneOrbit(args, source, scene, cameras_file=args.cameras,
                       log_up=turntable is not None or cameras is None).cameras  # fmt: skip

    def render_all(cams) -> list[torch.Tensor]:
        images = []
        with torch.no_grad():
            for i in range(len(cams)):  # one camera at a time bounds memory on large scenes
                renders, _, _ = render_gaussians(renderer, scene, cams[i], backgrounds=background[None].to(scene.dtype))
                images.append(renders[0, ..., :3].clamp(0, 1))
        return images

    if out is not None:
        images = render_all(cameras if cameras is not None else orbit(args.views))
        out.mkdir(parents=True, exist_ok=True)
        for i, image in enumerate(images):
            save_png(image, out / f"view_{i:03d}.png")
        logger.info("wrote %d views to %s", len(images), out)
    if turntable is not None:
        frames = torch.stack(render_all(orbit(args.frames)))
        write_video(frames, turntable, fps=args.fps)
        logger.info("wrote %s: %d frames of %dx%d at %g fps", turntable, args.frames, args.size, args.size, args.fps)
    return 0
