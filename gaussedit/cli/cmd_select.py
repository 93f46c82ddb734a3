"""``gaussedit select SCENE --roi SPEC [--union|--intersect|--subtract SPEC ...] --out SEL.safetensors``.

Makes a per-Gaussian selection (:mod:`gaussedit.scene.selection`) of SCENE from regions: the first ``--roi``, then
each ``--union``, ``--intersect`` and ``--subtract`` in the order given, each a shape (``box:``, ``sphere:``,
``obb:``) or a saved selection of the same scene (``select:FILE``). Writes the selection file atomically and a
preview PNG (``--preview``, default the output's name with ``.png``: an orbit view of the scene with the selected
Gaussians tinted orange and the rest dimmed), and prints one line: ``selected K of N Gaussians: OUT``. Bad input
(a bad region, a selection of another scene, an empty result, an existing OUT without ``--force``) is one line,
exit 2, nothing written.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

import torch

from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)

TINT = (1.0, 0.55, 0.0)
"""The colour the preview pulls selected Gaussians towards (orange); the rest are dimmed towards white."""


class _Step(argparse.Action):
    """Keeps ``--union/--intersect/--subtract SPEC`` in the order given, as ``(op, spec)`` in ``args.steps``."""

    def __call__(self, parser, namespace, values, option_string=None):  # noqa: ANN001 - argparse's signature
        steps = list(getattr(namespace, "steps", None) or [])
        steps.append((self.const, values))
        namespace.steps = steps


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "select",
        help="select Gaussians of a scene (regions combined) into a selection file usable as --roi select:FILE",
        description="Make a per-Gaussian selection of SCENE: the rows inside --roi, then each --union, --intersect "
        "and --subtract in the order given (a box:, sphere: or obb: shape, or select:FILE, a saved selection of "
        "the same scene). Writes OUT (.safetensors: the mask and the scene's fingerprint, so it is refused on any "
        "other scene) and a preview PNG with the selection tinted, and prints the count. Use the file wherever an "
        "ROI goes: gaussedit edit --roi select:OUT, export-mesh, batch jobs, pipelines. See docs/editing.md.",
    )
    p.add_argument("scene", help="scene file (.ply, .compressed.ply, .splat, .spz, .sog) or training-output folder")
    p.add_argument("--roi", required=True, metavar="SPEC", help="the first region: box:..., sphere:..., obb:... "
                   "or select:FILE")  # fmt: skip
    for flag, op in (("--union", "union"), ("--intersect", "intersect"), ("--subtract", "subtract")):
        p.add_argument(flag, action=_Step, const=op, dest="steps", metavar="SPEC",
                       help=f"then {op} this region (repeatable; applied in the order given)")  # fmt: skip
    p.add_argument("--out", "-o", required=True, metavar="FILE", help="selection file to write (.safetensors)")
    p.add_argument("--preview", metavar="PNG", help="preview image (default: OUT with .png); 'none' for none")
    p.add_argument("--size", type=int, default=512, help="preview width and height in pixels (default 512)")
    p.add_argument("--force", action="store_true", help="overwrite OUT and the preview if they exist")
    p.set_defaults(func=run, steps=[])


def _check_output(path: Path, what: str, suffix: str, force: bool) -> None:
    if path.suffix.lower() != suffix:
        raise GaussEditError(f"{what} {str(path)!r} must end in {suffix}")
    if path.is_dir():
        raise GaussEditError(f"{what} {str(path)!r} is a folder; give a file name ending in {suffix}")
    if path.exists() and not force:
        raise GaussEditError(f"{what} {str(path)!r} already exists; pass --force to overwrite it")
    if not (path.parent if str(path.parent) else Path(".")).is_dir():
        raise GaussEditError(f"the folder of {what} {str(path)!r} does not exist; create it first")


def run(args: argparse.Namespace) -> int:
    from gaussedit.io import load_scene
    from gaussedit.io.scene_source import resolve_scene_source
    from gaussedit.io.selection_file import save_selection
    from gaussedit.render.budget import check_image_size
    from gaussedit.scene.roi import parse_roi
    from gaussedit.scene.selection import SELECTION_SUFFIX, combine

    out = Path(args.out)
    _check_output(out, "--out", SELECTION_SUFFIX, args.force)
    preview = None if (args.preview or "").lower() == "none" else Path(args.preview or out.with_suffix(".png"))
    if preview is not None:
        _check_output(preview, "--preview", ".png", args.force)
        if args.size < 8:
            raise GaussEditError("--size must be at least 8")
        check_image_size(args.size, args.size, what="--size", fix="choose a smaller --size")
    first = parse_roi(args.roi)
    steps = [(op, parse_roi(spec)) for op, spec in args.steps]
    source = resolve_scene_source(args.scene)
    scene = load_scene(source.file)
    if len(scene) == 0:
        raise GaussEditError(f"{args.scene}: the scene has no Gaussians to select")
    selection = combine(scene, first, steps)
    image = selection_preview(scene, selection.mask, size=args.size, source=source) if preview is not None else None
    save_selection(selection, out)
    if image is not None:
        from gaussedit.io.images import save_png

        save_png(image, preview)
    sys.stdout.write(f"selected {selection.count} of {selection.total} Gaussians: {out}\n")
    logger.info("%s: %s%s", out, selection.description, f"; preview {preview}" if preview is not None else "")
    return 0


def selection_preview(scene, mask: torch.Tensor, *, size: int = 512, source=None) -> torch.Tensor:
    """(size, size, 3) float image in [0, 1]: an orbit view of ``scene`` (its up axis, 20° elevation) with the
    rows of ``mask`` pulled towards :data:`TINT` and the others halfway to white, on white."""
    from gaussedit.cameras import orbit_views
    from gaussedit.io.scene_source import detect_scene_up
    from gaussedit.registry import Registry
    from gaussedit.render import render_gaussians
    from gaussedit.scene.gaussians import rgb_to_sh_dc, sh_dc_to_rgb
    from gaussedit.scene.stats import robust_bounds

    registry = Registry()
    renderer = registry.create("renderer", "cpu" if "cpu" in registry.names("renderer") else "torch")
    rgb = sh_dc_to_rgb(scene.sh_dc).clamp(0, 1)
    tint = torch.tensor(TINT, dtype=rgb.dtype, device=rgb.device)
    m = mask.to(rgb.device)[:, None]
    tinted = torch.where(m, 0.35 * rgb + 0.65 * tint, 0.5 * rgb + 0.5)
    shown = dataclasses.replace(scene.with_sh_degree(0), sh_dc=rgb_to_sh_dc(tinted))
    up = detect_scene_up(source, scene)
    center, extent = robust_bounds(scene)
    cams = orbit_views(1, center=center, radius=float(extent.norm()) * 1.1, elevation_deg=20.0, fov_deg=50.0,
                       width=size, height=size, up_axis=up.axis)  # fmt: skip
    background = torch.ones(1, 3, dtype=scene.dtype)
    with torch.no_grad():
        images, _, _ = render_gaussians(renderer, shown, cams, backgrounds=background)
    return images[0, ..., :3].clamp(0, 1)
