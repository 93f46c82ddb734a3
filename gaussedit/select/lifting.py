"""Selections from views: clicks (or a box) on one view, or masks on several, lifted to the scene's Gaussians.

**From masks** (:func:`select_from_masks`): the masks' alpha-blending weights decide the Gaussians the views show
(FlashSplat's majority, :mod:`gaussedit.render.mask_lifting`); :mod:`gaussedit.select.cleanup` then gives hidden
Gaussians the label of the nearest seen one and drops floaters.

**From a prompt on one view** (:func:`select_from_prompt`), the way SAGA and GaussianEditor carry one click to
every view:

1. the segmenter masks the object on the clicked view;
2. that mask alone is lifted: the Gaussians the clicked view shows of the object;
3. on every other view, those Gaussians are rendered (white, the rest black): where they are in front (> 0.5) is
   the object seen from there. Each such piece of at least :data:`MIN_PIECE_SHARE` of the image gives a positive
   point at its most interior pixel (the maximum of its distance transform); the prompt's own points, put in 3D by
   the clicked view's depth, are added where another view sees them unoccluded (negative points so too). The
   segmenter masks each view from those points; a view with no positive point gets an empty mask (the object is
   not in sight there);
4. all the masks are lifted together, then finished as above.

Views are rendered one at a time on ``background`` (white by default, as ``gaussedit render`` writes them), with
their depth and alpha (``RGB+ED``), so a segmenter sees what the user saw.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.contracts import check_segment_mask
from gaussedit.errors import ConfigError
from gaussedit.protocols import Renderer
from gaussedit.render import render_gaussians
from gaussedit.render.mask_lifting import (
    DEFAULT_MIN_VISIBILITY,
    DEFAULT_THRESHOLD,
    check_masks,
    mask_weights,
)
from gaussedit.scene.gaussians import Gaussians, rgb_to_sh_dc
from gaussedit.segment.protocol import SegmentPrompt, Segmenter
from gaussedit.select.cleanup import DEFAULT_FLOATER_SHARE, complete_hidden, drop_floaters

logger = logging.getLogger(__name__)

MIN_PIECE_SHARE = 0.001
"""A piece of the lifted selection smaller than this share of a view's pixels gives that view no point."""

VISIBLE_DEPTH_SHARE = 0.03
"""A prompt point counts as seen from another view when its depth there is within this share of the view's own."""


@dataclass(frozen=True)
class LiftConfig:
    """How masks become a selection.

    Attributes:
        threshold: a Gaussian is selected when more than this share of its weight falls inside the masks.
        min_visibility: a Gaussian getting less than this share of its unoccluded weight is left undecided.
        complete_hidden: undecided Gaussians take the label of the nearest decided one along the scene
            (:mod:`gaussedit.select.cleanup`).
        floater_share: selected 3D pieces holding less than this share of the selection are dropped (0: none).
    """

    threshold: float = DEFAULT_THRESHOLD
    min_visibility: float = DEFAULT_MIN_VISIBILITY
    complete_hidden: bool = True
    floater_share: float = DEFAULT_FLOATER_SHARE

    def __post_init__(self) -> None:
        if not 0.0 <= self.threshold < 1.0:
            raise ConfigError(f"the lifting threshold is {self.threshold}; expected a share in [0, 1)")
        if not 0.0 <= self.min_visibility <= 1.0 or not 0.0 <= self.floater_share < 1.0:
            raise ConfigError("min_visibility must lie in [0, 1] and floater_share in [0, 1)")


@dataclass(frozen=True)
class RenderedViews:
    """The views a segmenter sees.

    Attributes:
        images: (C, H, W, 3) float32 in [0, 1] on the background.
        depths: (C, H, W) float32 expected depth along each camera's z (0 where nothing is).
        alphas: (C, H, W) float32 in [0, 1].
    """

    images: Tensor
    depths: Tensor
    alphas: Tensor


@dataclass(frozen=True)
class LiftedSelection:
    """A selection lifted from views.

    Attributes:
        mask: (N,) bool, the selected Gaussians.
        masks: (C, H, W) float32, the 2D masks that were lifted (one per view).
        seen: (N,) bool, the Gaussians the views decided (the rest were completed from their neighbours).
    """

    mask: Tensor
    masks: Tensor
    seen: Tensor


def render_views(renderer: Renderer, scene: Gaussians, cameras: Cameras, background: Tensor | None = None) -> RenderedViews:
    """Render each camera (one at a time) with colour, expected depth and alpha; ``background`` (3,) in [0, 1]
    (white when None)."""
    bg = torch.ones(3) if background is None else torch.as_tensor(background, dtype=torch.float32).reshape(3)
    images, depths, alphas = [], [], []
    with torch.no_grad():
        for v in range(len(cameras)):
            renders, alpha, _ = render_gaussians(renderer, scene, cameras[v], backgrounds=bg[None].to(scene.dtype),
                                                 render_mode="RGB+ED")  # fmt: skip
            images.append(renders[0, ..., :3].clamp(0, 1).float().cpu())
            depths.append(renders[0, ..., 3].float().cpu() * (alpha[0, ..., 0].cpu() > 1e-3))
            alphas.append(alpha[0, ..., 0].float().cpu())
    return RenderedViews(torch.stack(images), torch.stack(depths), torch.stack(alphas))


def select_from_masks(renderer: Renderer, scene: Gaussians, cameras: Cameras, masks: Tensor,
                      config: LiftConfig | None = None) -> LiftedSelection:  # fmt: skip
    """Lift ``masks`` (C, H, W) in [0, 1], one per camera, to the Gaussians they show, then finish in 3D.

    Raises:
        ConfigError: masks of the wrong count, size or values.
    """
    config = config if config is not None else LiftConfig()
    masks = check_masks(masks, cameras)
    weights = mask_weights(renderer, scene, cameras, masks)
    seen = weights.seen(min_visibility=config.min_visibility)
    selected = weights.selected(config.threshold, min_visibility=config.min_visibility)
    if config.complete_hidden:
        selected = complete_hidden(scene, selected, seen)
    if config.floater_share > 0:
        selected = drop_floaters(scene, selected, min_share=config.floater_share)
    logger.info("lifted %d masks: %d of %d Gaussians selected (%d seen)", len(cameras), int(selected.sum()),
                len(scene), int(seen.sum()))  # fmt: skip
    return LiftedSelection(selected, masks, seen)


def select_from_prompt(renderer: Renderer, segmenter: Segmenter, scene: Gaussians, cameras: Cameras, view: int,
                       prompt: SegmentPrompt, config: LiftConfig | None = None, *,
                       background: Tensor | None = None) -> LiftedSelection:  # fmt: skip
    """The Gaussians of the object ``prompt`` points at on view ``view`` of ``cameras`` (module docstring).

    Raises:
        ConfigError: a view index out of range, a point outside the image, or a prompt that selects nothing.
    """
    config = config if config is not None else LiftConfig()
    if not 0 <= view < len(cameras):
        raise ConfigError(f"view {view} does not exist; the cameras have views 0 to {len(cameras) - 1}")
    prompt.check_inside(cameras.width, cameras.height, f"view {view}")
    views = render_views(renderer, scene, cameras, background)
    first = _segment(segmenter, views, view, prompt)
    if not bool((first > 0.5).any()):
        raise ConfigError(f"the prompt on view {view} selects nothing there (a click on the background?); click on "
                          "the object")  # fmt: skip
    initial = mask_weights(renderer, scene, cameras[view], first[None]).selected(
        config.threshold, min_visibility=config.min_visibility)
    if not bool(initial.any()):
        raise ConfigError(f"the mask on view {view} holds no Gaussian the view shows; click on the object")
    anchors = _prompt_points_in_3d(prompt, views.depths[view], cameras[view])
    coverage = _coverage(renderer, scene, initial, cameras)
    masks = []
    for v in range(len(cameras)):
        if v == view:
            masks.append(first)
            continue
        points, labels = _seeds(coverage[v])
        for world, label in anchors:
            pixel = _visible_pixel(world, cameras[v], views.depths[v])
            if pixel is not None:
                points.append(pixel)
                labels.append(label)
        if not any(labels):
            masks.append(torch.zeros(cameras.height, cameras.width))
            continue
        masks.append(_segment(segmenter, views, v, SegmentPrompt(torch.tensor(points), torch.tensor(labels))))
    return select_from_masks(renderer, scene, cameras, torch.stack(masks), config)


def _segment(segmenter: Segmenter, views: RenderedViews, v: int, prompt: SegmentPrompt) -> Tensor:
    mask = segmenter.segment(views.images[v], prompt, depth=views.depths[v], alpha=views.alphas[v])
    return check_segment_mask(mask, tuple(views.alphas.shape[1:]), getattr(segmenter, "name", "segmenter"))


def _coverage(renderer: Renderer, scene: Gaussians, selected: Tensor, cameras: Cameras) -> Tensor:
    """(C, H, W) float: where the selected Gaussians are in front, per view (the scene rendered white on them,
    black elsewhere, on black)."""
    rgb = torch.where(selected.to(scene.device)[:, None], 1.0, 0.0).to(scene.dtype).expand(len(scene), 3)
    indicator = Gaussians(scene.means, scene.log_scales, scene.quats, scene.opacity_logits, rgb_to_sh_dc(rgb),
                          scene.sh_rest[:, :0])  # fmt: skip
    out = []
    with torch.no_grad():
        for v in range(len(cameras)):
            renders, _, _ = render_gaussians(renderer, indicator, cameras[v])
            out.append(renders[0, ..., 0].float().cpu())
    return torch.stack(out)


def _seeds(coverage: Tensor) -> tuple[list[tuple[float, float]], list[bool]]:
    """Positive points: the most interior pixel of each piece of ``coverage > 0.5`` (module docstring)."""
    from scipy import ndimage

    front = coverage.numpy() > 0.5
    pieces, count = ndimage.label(front)
    points: list[tuple[float, float]] = []
    if count == 0:
        return points, []
    inside = ndimage.distance_transform_edt(front)
    least = max(4, int(MIN_PIECE_SHARE * front.size))
    for piece, (rows, cols) in enumerate(ndimage.find_objects(pieces), start=1):
        own = pieces[rows, cols] == piece
        if int(own.sum()) < least:
            continue
        depth = np.where(own, inside[rows, cols], -1.0)
        y, x = np.unravel_index(int(np.argmax(depth)), depth.shape)
        points.append((cols.start + x + 0.5, rows.start + y + 0.5))
    return points, [True] * len(points)


def _prompt_points_in_3d(prompt: SegmentPrompt, depth: Tensor, camera: Cameras) -> list[tuple[Tensor, bool]]:
    """The prompt's points on the object (depth > 0) as world points, with their labels."""
    K, viewmat = camera.Ks[0].double(), camera.viewmats[0].double()
    out = []
    for (x, y), label in zip(prompt.points.tolist(), prompt.labels.tolist()):
        z = float(depth[int(y), int(x)])
        if z <= 0:
            continue
        cam = torch.tensor([(x - K[0, 2]) / K[0, 0] * z, (y - K[1, 2]) / K[1, 1] * z, z, 1.0], dtype=torch.float64)
        out.append((torch.linalg.solve(viewmat, cam)[:3], bool(label)))
    return out


def _visible_pixel(world: Tensor, camera: Cameras, depth: Tensor) -> tuple[float, float] | None:
    """``world``'s pixel on ``camera`` when it is in the image and not hidden there (its depth matches)."""
    cam = camera.viewmats[0].double() @ torch.cat([world, world.new_ones(1)])
    z = float(cam[2])
    if z <= 0:
        return None
    K = camera.Ks[0].double()
    x, y = float(K[0, 0] * cam[0] / z + K[0, 2]), float(K[1, 1] * cam[1] / z + K[1, 2])
    if not (0 <= x < camera.width and 0 <= y < camera.height):
        return None
    seen = float(depth[int(y), int(x)])
    return (x, y) if seen > 0 and abs(seen - z) <= VISIBLE_DEPTH_SHARE * z else None


__all__ = ["LiftConfig", "LiftedSelection", "RenderedViews", "render_views", "select_from_masks",
           "select_from_prompt"]
