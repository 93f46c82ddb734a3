"""Figures of an edit on held-out views: silhouettes, colours, and the Janus marker count.

Held-out views are :func:`~gaussedit.cameras.orbit.orbit_views` orbits (fixed, evenly spaced azimuths), which the
random training sampler never draws exactly. Silhouettes are taken from the render alphas of the edited
Gaussians G_e alone (``alpha > 0.5``) and compared with an analytic silhouette (a sphere's, by ray casting).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext


@dataclass
class EvaluationConfig:
    """Figures computed on held-out views after the edit and written to the run report.

    Attributes:
        janus_marker: count, on the 4 side views around the ROI (azimuths 0, 90, 180 and 270 degrees, 0 = the
            ROI's +x side), how many show the mock denoisers' marker colour (the Janus ablation's figure).
        rings: number of 4-view sets, the k-th rotated by 90k/rings degrees; the report gives each count and
            their mean. Note that a rotated set can see a one-sided marker from two views.
        elevation_deg: elevation of the side views.
        marker_tolerance: max RGB distance of a pixel to the marker colour.
        marker_min_fraction: a view "shows the marker" when at least this fraction of its object pixels does.
        resolution: pixels per (square) evaluation view.
        metrics: measure the edit as the paper does (``docs/evaluation.md``): CLIP directional similarity between
            the input and the edited scene (prompts ``prompt_original`` -> the local prompt without the concept
            token) and DINO similarity of the edited views to ``reference`` (an image file; "" = the input scene's
            views), on ``metric_views`` orbit views around the ROI; written to the report under ``metrics``.
        metric_views: views of the metrics.
        prompt_original: what the input shows ("a blue cube"), for CLIP directional similarity.
        reference: reference image for DINO similarity ("" = the input scene's views).
        encoders: the encoders file or built-in name (``[clip]`` and ``[dino]``; default the mocks).
    """

    __pydantic_config__ = {"extra": "forbid"}

    janus_marker: bool = False
    metrics: bool = False
    metric_views: int = 8
    prompt_original: str = ""
    reference: str = ""
    encoders: str = "mock-encoders"
    rings: int = 1
    elevation_deg: float = 10.0
    marker_tolerance: float = 0.3
    marker_min_fraction: float = 0.03
    resolution: int = 64


def pixel_rays(cameras: Cameras) -> tuple[Tensor, Tensor]:
    """World-space rays through every pixel centre.

    Returns:
        origins (C, 3) camera centres and directions (C, H, W, 3) unit vectors, float64; pixel (u, v) is sampled
        at (u + 0.5, v + 0.5) (OpenCV intrinsics, world-to-camera viewmats).
    """
    c2w = torch.linalg.inv(cameras.viewmats.detach().double())
    Ks = cameras.Ks.detach().double()
    v, u = torch.meshgrid(
        torch.arange(cameras.height, dtype=torch.float64) + 0.5,
        torch.arange(cameras.width, dtype=torch.float64) + 0.5,
        indexing="ij",
    )
    x = (u[None] - Ks[:, 0, 2, None, None]) / Ks[:, 0, 0, None, None]
    y = (v[None] - Ks[:, 1, 2, None, None]) / Ks[:, 1, 1, None, None]
    d_cam = torch.stack([x, y, torch.ones_like(x)], dim=-1)  # (C, H, W, 3)
    d_world = torch.einsum("cij,chwj->chwi", c2w[:, :3, :3], d_cam)
    return c2w[:, :3, 3], torch.nn.functional.normalize(d_world, dim=-1)


def sphere_silhouette(cameras: Cameras, center: Tensor, radius: float) -> Tensor:
    """(C, H, W) bool: pixels whose ray hits the sphere ``|p - center| <= radius`` in front of the camera."""
    origins, dirs = pixel_rays(cameras)
    to_c = center.detach().double().reshape(1, 1, 1, 3) - origins[:, None, None, :]
    along = (to_c * dirs).sum(-1)
    dist2 = (to_c * to_c).sum(-1) - along**2
    return (dist2 <= radius**2) & (along > 0)


def iou(pred: Tensor, target: Tensor) -> float:
    """Intersection over union of two boolean masks of one shape (1.0 when both are empty)."""
    union = (pred | target).sum()
    if int(union) == 0:
        return 1.0
    return float((pred & target).sum()) / float(union)


def mean_object_colour(renders: Tensor, alphas: Tensor, mask: Tensor | None = None) -> Tensor:
    """Alpha-weighted mean un-premultiplied colour of the object pixels.

    Args:
        renders: (C, H, W, 3) renders over a **black** background (premultiplied colour).
        alphas: (C, H, W, 1) accumulated opacity.
        mask: (C, H, W) bool pixels to average over; default ``alpha > 0.5``.

    Returns:
        (3,) float64 colour; NaN when no pixel is selected.
    """
    a = alphas[..., 0].detach().double()
    m = (a > 0.5) if mask is None else mask
    weights = a * m
    total = weights.sum()
    if float(total) == 0:
        return torch.full((3,), float("nan"), dtype=torch.float64)
    # sum(premultiplied) / sum(alpha) over the mask: the opacity-weighted mean of the true colour.
    return (renders.detach().double() * m[..., None]).sum(dim=(0, 1, 2)) / total


@dataclass(frozen=True)
class MarkerCount:
    """How many side views show the marker.

    Attributes:
        azimuths_deg: the view azimuths (degrees, 0 = the ROI centre's +x side).
        fractions: per view, the fraction of object pixels in the marker colour.
        shows: per view, whether ``fraction >= min_fraction``.
    """

    azimuths_deg: list[float]
    fractions: list[float]
    shows: list[bool]

    @property
    def count(self) -> int:
        return int(sum(self.shows))

    def as_dict(self) -> dict[str, Any]:
        return {
            "azimuths_deg": self.azimuths_deg,
            "marker_fraction": [round(f, 6) for f in self.fractions],
            "shows_marker": self.shows,
            "views_with_marker": self.count,
        }


def count_marker_views(
    images: Tensor,
    alphas: Tensor,
    azimuths_deg: list[float],
    *,
    marker_rgb: tuple[float, float, float] | Tensor,
    tolerance: float,
    min_fraction: float,
) -> MarkerCount:
    """Count views (B,H,W,3 renders of G_e over a solid background, alphas B,H,W,1) that show the marker."""
    from gaussedit.guidance.mock import marker_fraction

    fractions = marker_fraction(images, alphas, marker_rgb, tolerance).tolist()
    return MarkerCount(list(azimuths_deg), fractions, [f >= min_fraction for f in fractions])


def janus_figures(ctx: "EditContext") -> dict[str, Any]:
    """The Janus ablation's figure for an edit ctx: on each ring of 4 side views around the ROI, how many show
    the mock denoisers' marker colour (``evaluation.janus_marker``; see EvaluationConfig)."""
    from gaussedit.cameras.orbit import orbit_views
    from gaussedit.guidance.mock import marker_rgb_for
    from gaussedit.guidance.mock_vocab import parse_prompt

    ev = ctx.config.evaluation
    marker = marker_rgb_for(parse_prompt(ctx.prompts.local.text).rgb)
    p = ctx.config.edit.preview
    rings = []
    for k in range(ev.rings):
        start = 90.0 * k / ev.rings
        cams = orbit_views(
            4, center=ctx.roi.center.to(ctx.dtype), radius=p.radius_factor * ctx.roi.radius_scale,
            elevation_deg=ev.elevation_deg, fov_deg=p.fov_deg, width=ev.resolution, height=ev.resolution,
            up_axis=ctx.up_axis, azimuth_start_deg=start,
        )  # fmt: skip
        images, alphas = ctx.render_views(ctx.edited(), cams)
        azimuths = [start + 90.0 * j for j in range(4)]
        rings.append(
            count_marker_views(
                images,
                alphas,
                azimuths,
                marker_rgb=marker,
                tolerance=ev.marker_tolerance,
                min_fraction=ev.marker_min_fraction,
            )  # fmt: skip
        )
    counts = [r.count for r in rings]
    return {
        "janus": {
            "marker_rgb": list(marker),
            "side_views_per_ring": 4,
            "views_with_marker": counts,
            "mean_views_with_marker": sum(counts) / len(counts),
            "rings": [r.as_dict() for r in rings],
        }
    }


def edit_metrics(ctx: "EditContext") -> dict[str, Any]:
    """The paper's figures of an edit (``evaluation.metrics``): CLIP directional similarity from the input scene to
    the edited one, DINO similarity of the edited views to the reference (see :mod:`gaussedit.evaluation`)."""
    from gaussedit.evaluation import evaluate_scenes
    from gaussedit.guidance.prompts import to_category_prompt

    ev = ctx.config.evaluation
    prompt_edit = to_category_prompt(
        ctx.prompts.local.text, ctx.config.prompt.concept_token, ctx.prompts.category
    )
    if ctx.concept is not None:
        prompt_edit = to_category_prompt(prompt_edit, ctx.concept.token, ctx.prompts.category)
    figures = evaluate_scenes(
        ctx.input_scene, ctx.scene(), prompt_original=ev.prompt_original, prompt_edit=prompt_edit,
        reference=ev.reference or None, views=ev.metric_views, encoders=ev.encoders,
        center=ctx.roi.center.float(), radius=ctx.config.edit.preview.radius_factor * ctx.roi.radius_scale,
    )  # fmt: skip
    return {"metrics": figures}
