"""``gaussedit select SCENE (--roi SPEC | --click X,Y[,+|-] ... [--box X0,Y0,X1,Y1] | --masks DIR)
[--union|--intersect|--subtract SPEC ...] --out SEL.safetensors``.

Makes a per-Gaussian selection (:mod:`gaussedit.scene.selection`) of SCENE from one first region, then each
``--union``, ``--intersect`` and ``--subtract`` in the order given (a shape ``box:``, ``sphere:``, ``obb:``, or a
saved selection of the same scene ``select:FILE``). The first region is one of

- ``--roi SPEC``: a shape or a saved selection;
- ``--click``/``--box`` on view ``--view N`` (default 0) of the views ``gaussedit render`` writes with the same
  flags (the orbit of ``--views``, ``--size``, ``--elevation``, ``--fov``, ``--radius``, ``--up``, or
  ``--cameras FILE``): the segmenter (``--segmenter``, default ``region-grow``) masks the object, and the mask is
  carried to every view and lifted to Gaussians (:mod:`gaussedit.select.lifting`);
- ``--masks DIR``: masks made elsewhere for those views (:mod:`gaussedit.io.masks`), lifted to Gaussians.

Writes the selection file atomically and a preview PNG (``--preview``, default the output's name with ``.png``:
the clicked view, or an orbit view, with the selected Gaussians tinted orange and the rest dimmed), and prints one
line: ``selected K of N Gaussians: OUT``. Bad input (a bad region, a click outside the view, a mask of the wrong
size, a selection of another scene, an empty result, an existing OUT without ``--force``) is one line, exit 2,
nothing written.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from pathlib import Path

import torch

from gaussedit.cli.args import finite_float
from gaussedit.cli.orbit_args import SceneOrbit, add_orbit_arguments, check_orbit_arguments
from gaussedit.errors import GaussEditError
from gaussedit.render.mask_lifting import DEFAULT_THRESHOLD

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
        help="select Gaussians of a scene (a region, clicks on a view, or masks) into a selection file usable as "
        "--roi select:FILE",
        description="Make a per-Gaussian selection of SCENE from one of: --roi (a box:, sphere: or obb: shape, or "
        "select:FILE, a saved selection of the same scene); --click/--box on view --view of the views 'gaussedit "
        "render' writes with the same --views/--size/--elevation/--fov/--radius/--up or --cameras (clicks in that "
        "PNG's pixels, x right and y down from its top-left corner; the segmenter masks the object there, the mask "
        "is carried to every view and lifted to the Gaussians); or --masks DIR, masks made elsewhere for those "
        "views. Then each --union, --intersect and --subtract in the order given. Writes OUT (.safetensors: the "
        "mask and the scene's fingerprint, so it is refused on any other scene) and a preview PNG with the "
        "selection tinted, and prints the count. Use the file wherever an ROI goes: gaussedit edit --roi "
        "select:OUT, export-mesh, batch jobs, pipelines. See docs/editing.md.",
    )
    p.add_argument("scene", help="scene file (.ply, .compressed.ply, .splat, .spz, .sog) or training-output folder")
    first = p.add_argument_group("the first region (one of)")
    first.add_argument("--roi", metavar="SPEC", help="box:..., sphere:..., obb:... or select:FILE")
    first.add_argument("--click", action="append", default=[], metavar="X,Y[,+|-]",
                       help="a point on the object (+, the default) or off it (-), in the view's pixels (repeatable)")
    first.add_argument("--box", metavar="X0,Y0,X1,Y1", help="the object lies inside this box of the view's pixels")
    first.add_argument("--masks", metavar="DIR", help="masks for the views (NAME.png after each view's image, or "
                       "view_000.png, ...; white on the object)")  # fmt: skip
    for flag, op in (("--union", "union"), ("--intersect", "intersect"), ("--subtract", "subtract")):
        p.add_argument(flag, action=_Step, const=op, dest="steps", metavar="SPEC",
                       help=f"then {op} this region (repeatable; applied in the order given)")  # fmt: skip
    p.add_argument("--out", "-o", required=True, metavar="FILE", help="selection file to write (.safetensors)")
    p.add_argument("--preview", metavar="PNG", help="preview image (default: OUT with .png); 'none' for none")
    views = p.add_argument_group("views (for --click, --box and --masks: as gaussedit render makes them)")
    add_orbit_arguments(views, size_help="orbit views and the preview: width and height in pixels")
    views.add_argument("--cameras", help="transforms.json, cameras.json, training-output or COLMAP model folder "
                       "instead of the orbit")  # fmt: skip
    views.add_argument("--view", type=int, default=0, metavar="N", help="the view the clicks and box are on "
                       "(default 0: view_000.png)")  # fmt: skip
    lift = p.add_argument_group("segmenting and lifting")
    lift.add_argument("--segmenter", default="region-grow", metavar="NAME",
                      help="segmenter entry-point name (default region-grow; see 'gaussedit plugins')")
    lift.add_argument("--segmenter-param", dest="segmenter_params", action="append", default=[],
                      metavar="KEY=VALUE", help="a segmenter parameter, TOML value (repeatable), e.g. path=\"sam\"")
    lift.add_argument("--threshold", type=finite_float, default=DEFAULT_THRESHOLD, help="a Gaussian is selected "
                      "when more than this share of its weight falls inside the masks (default 0.5)")  # fmt: skip
    lift.add_argument("--no-complete", action="store_true", help="leave the Gaussians no view shows unselected "
                      "(default: they take their 3D neighbours' label)")  # fmt: skip
    lift.add_argument("--keep-floaters", action="store_true", help="keep small pieces away from the selection")
    lift.add_argument("--renderer", default="cpu", help="renderer entry-point name (default: cpu)")
    p.add_argument("--force", action="store_true", help="overwrite OUT and the preview if they exist")
    p.set_defaults(func=run, steps=[])


def _check_output(path: Path, what: str, suffix: str, force: bool) -> None:
    from gaussedit.cli.args import check_output_file

    check_output_file(path, what=what, suffixes=(suffix,), force=force)


def parse_click(text: str) -> tuple[float, float, bool]:
    """``X,Y[,+|-]`` -> (x, y, positive).

    Raises:
        GaussEditError: anything else.
    """
    parts = [part.strip() for part in text.split(",")]
    sign = parts.pop() if len(parts) == 3 else "+"
    try:
        x, y = (float(v) for v in parts) if len(parts) == 2 else (math.nan, math.nan)
    except ValueError:
        x = y = math.nan
    if sign not in ("+", "-") or not (math.isfinite(x) and math.isfinite(y)):
        raise GaussEditError(f"--click {text!r}: expected X,Y or X,Y,+ (on the object) or X,Y,- (off it), in pixels")
    return x, y, sign == "+"


def parse_box(text: str) -> list[float]:
    """``X0,Y0,X1,Y1`` -> four pixel coordinates.

    Raises:
        GaussEditError: not four finite numbers.
    """
    try:
        box = [float(v) for v in text.split(",")]
    except ValueError:
        box = []
    if len(box) != 4 or not all(math.isfinite(v) for v in box):
        raise GaussEditError(f"--box {text!r}: expected X0,Y0,X1,Y1 in the view's pixels")
    return box


def _prompt(args: argparse.Namespace):
    from gaussedit.segment.protocol import SegmentPrompt

    clicks = [parse_click(c) for c in args.click]
    box = parse_box(args.box) if args.box else None
    points = torch.tensor([[x, y] for x, y, _ in clicks], dtype=torch.float32).reshape(-1, 2)
    return SegmentPrompt(points, torch.tensor([p for _, _, p in clicks], dtype=torch.bool), box)


def _segmenter(args: argparse.Namespace, registry):
    from gaussedit.select.segmenters import build_segmenter

    return build_segmenter(registry, args.segmenter, args.segmenter_params)


def run(args: argparse.Namespace) -> int:
    from gaussedit.cameras import load_camera_set
    from gaussedit.io import load_scene
    from gaussedit.io.scene_source import resolve_scene_source
    from gaussedit.io.selection_file import save_selection
    from gaussedit.registry import Registry
    from gaussedit.scene.roi import parse_roi
    from gaussedit.scene.selection import SELECTION_SUFFIX, Selection, combine
    from gaussedit.select.cleanup import DEFAULT_FLOATER_SHARE
    from gaussedit.select.lifting import LiftConfig

    out = Path(args.out)
    _check_output(out, "--out", SELECTION_SUFFIX, args.force)
    preview = None if (args.preview or "").lower() == "none" else Path(args.preview or out.with_suffix(".png"))
    if preview is not None:
        _check_output(preview, "--preview", ".png", args.force)
    check_orbit_arguments(args)
    prompted = bool(args.click or args.box)
    given = [flag for flag, on in (("--roi", args.roi), ("--click/--box", prompted), ("--masks", args.masks)) if on]
    if len(given) != 1:
        raise GaussEditError(f"give one first region: --roi SPEC, --click/--box on a view, or --masks DIR (got "
                             f"{' and '.join(given) or 'none'})")  # fmt: skip
    prompt = _prompt(args) if prompted else None
    steps = [(op, parse_roi(spec)) for op, spec in args.steps]
    first = parse_roi(args.roi) if args.roi else None
    registry = Registry()
    renderer = registry.create("renderer", args.renderer) if first is None else None
    segmenter = _segmenter(args, registry) if prompted else None
    config = LiftConfig(threshold=args.threshold, complete_hidden=not args.no_complete,
                        floater_share=0.0 if args.keep_floaters else DEFAULT_FLOATER_SHARE)  # fmt: skip
    source = resolve_scene_source(args.scene)
    scene = load_scene(source.file)
    if len(scene) == 0:
        raise GaussEditError(f"{args.scene}: the scene has no Gaussians to select")
    camera = None
    if first is None:
        views = load_camera_set(args.cameras) if args.cameras else None
        count = len(views) if views is not None else args.views
        width, height = (views.cameras.width, views.cameras.height) if views is not None else (args.size, args.size)
        names = list(views.names) if views is not None else [f"view_{i:03d}" for i in range(count)]
        if not 0 <= args.view < count:
            raise GaussEditError(f"--view {args.view}: the views are 0 to {count - 1}")
        if prompt is not None:  # before anything is logged
            prompt.check_inside(width, height, f"view {args.view} ({names[args.view]})")
        if views is not None:
            cameras = views.cameras
        else:
            cameras = SceneOrbit(args, source, scene, log_up=False).cameras()  # gaussedit render logged the up axis
        first, camera = _lift(args, registry, renderer, segmenter, scene, cameras, names, prompt, config)
    selection = combine(scene, first, steps)
    image = selection_preview(scene, selection.mask, size=args.size, source=source, camera=camera,
                              prompt=prompt) if preview is not None else None  # fmt: skip
    save_selection(selection, out)
    if image is not None:
        from gaussedit.io.images import save_png

        save_png(image, preview)
    sys.stdout.write(f"selected {selection.count} of {selection.total} Gaussians: {out}\n")
    logger.info("%s: %s%s", out, selection.description, f"; preview {preview}" if preview is not None else "")
    return 0


def _lift(args, registry, renderer, segmenter, scene, cameras, names, prompt, config):
    """The lifted first region (a :class:`Selection`) and the camera to preview it from (the clicked view).

    Raises:
        PluginFailure: the segmenter broke its output contract or raised (exit 1, one line naming it).
    """
    from gaussedit.contracts import ContractViolation
    from gaussedit.io.masks import load_view_masks
    from gaussedit.registry.failures import PluginFailure
    from gaussedit.scene.selection import Selection
    from gaussedit.select.lifting import select_from_masks, select_from_prompt

    if prompt is None:
        masks, used = load_view_masks(args.masks, names, cameras.width, cameras.height)
        lifted = select_from_masks(renderer, scene, cameras[torch.tensor(used)], masks, config)
        return Selection.from_mask(lifted.mask, scene, description=f"masks of {len(used)} views"), None
    try:
        lifted = select_from_prompt(renderer, segmenter, scene, cameras, args.view, prompt, config)
    except ContractViolation as violation:
        raise PluginFailure.raised(registry.info("segmenter", args.segmenter), violation, "output") from violation
    except GaussEditError:
        raise
    except Exception as exc:  # noqa: BLE001 - blamed on the plugin whose code raised, else re-raised as a bug
        culprit = registry.blame(exc)
        if culprit is None:
            raise
        raise PluginFailure.raised(culprit, exc, "run") from exc
    clicks = " ".join(args.click) + (f" box {args.box}" if args.box else "")
    description = f"{clicks.strip()} on view {args.view} ({segmenter.name})"
    return Selection.from_mask(lifted.mask, scene, description=description), cameras[args.view]


def selection_preview(scene, mask: torch.Tensor, *, size: int = 256, source=None, camera=None,
                      prompt=None) -> torch.Tensor:  # fmt: skip
    """(H, W, 3) float image in [0, 1]: ``scene`` from ``camera`` (else a size x size orbit view about its up axis
    at 20° elevation) with the rows of ``mask`` pulled towards :data:`TINT` and the others halfway to white, on
    white; a ``prompt``'s points are marked (green on the object, red off it) and its box outlined."""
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
    if camera is None:
        up = detect_scene_up(source, scene)
        center, extent = robust_bounds(scene)
        camera = orbit_views(1, center=center, radius=float(extent.norm()) * 1.1, elevation_deg=20.0, fov_deg=50.0,
                             width=size, height=size, up_axis=up.axis)  # fmt: skip
    background = torch.ones(1, 3, dtype=scene.dtype)
    with torch.no_grad():
        images, _, _ = render_gaussians(renderer, shown, camera, backgrounds=background)
    image = images[0, ..., :3].clamp(0, 1).float().cpu()
    return _mark_prompt(image, prompt) if prompt is not None else image


def _mark_prompt(image: torch.Tensor, prompt) -> torch.Tensor:
    """``image`` with a dot at each of ``prompt``'s points and its box outlined (a copy)."""
    image = image.clone()
    h, w = image.shape[:2]
    radius = max(2, min(h, w) // 100)
    ys, xs = torch.meshgrid(torch.arange(h) + 0.5, torch.arange(w) + 0.5, indexing="ij")
    for (x, y), positive in zip(prompt.points.tolist(), prompt.labels.tolist()):
        near = (xs - x) ** 2 + (ys - y) ** 2
        image[near <= (radius + 1) ** 2] = 1.0
        image[near <= radius**2] = torch.tensor((0.1, 0.75, 0.2) if positive else (0.85, 0.1, 0.1))
    if prompt.box is not None:
        x0, y0, x1, y1 = (int(v) for v in prompt.box.tolist())
        x1, y1 = min(x1, w) - 1, min(y1, h) - 1
        colour = torch.tensor((0.1, 0.4, 0.9))
        image[y0, x0 : x1 + 1] = colour
        image[y1, x0 : x1 + 1] = colour
        image[y0 : y1 + 1, x0] = colour
        image[y0 : y1 + 1, x1] = colour
    return image
