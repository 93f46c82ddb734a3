"""How well an edit preserves everything outside its regions (issue 26): PSNR and SSIM of the original's and the
edited scene's renders with the edited regions masked out.

A region is a pair of row masks: the original scene's rows it replaced and the edited scene's rows it added (from
a layer, :func:`regions_from_layers`; or the rows whose centres an ROI holds in each scene,
:func:`regions_from_roi`). On every view, a region covers the pixels where its rows are seen in either scene: the
scene rendered with the region's rows white and the rest black (on black), above :data:`COVER_THRESHOLD`, in the
original or the edited render. Then

* ``outside``: PSNR (``10 log10(1 / MSE)``, colours in [0, 1]) and SSIM (scikit-image's, Gaussian windows of
  sigma 1.5, ``data_range=1``, its per-pixel map averaged) over the pixels no region covers, all views together;
  for SSIM the covered pixels of the edited render take the original's values, so a window at a region's edge sees
  no difference from inside it;
* per region: the same over its **surroundings**, the pixels within :data:`RING_PIXELS` of what it covers that no
  region covers (what an edit of that region disturbed near it).

An edit that leaves every other Gaussian bit-identical has MSE 0 outside (PSNR reported as null with
``"identical": true``) unless its new Gaussians cover pixels outside the masks; the mock edits give exactly that.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.scene.gaussians import Gaussians, rgb_to_sh_dc

COVER_THRESHOLD = 0.02
"""A pixel is covered by a region when the region's rows add more than this to its brightness (of 1)."""

RING_PIXELS = 8
"""A region's surroundings: pixels within this many of what it covers (a square neighbourhood)."""


@dataclass(frozen=True)
class Region:
    """One edited region: its rows in the original (replaced) and in the edited scene (added)."""

    name: str
    original_rows: Tensor
    edited_rows: Tensor


def regions_from_roi(roi: Any, original: Gaussians, edited: Gaussians, name: str = "region") -> list[Region]:
    """The region an ROI spec (or ROI) names: the rows whose centres it holds in each scene."""
    from gaussedit.scene.roi import roi_from_mapping
    from gaussedit.scene.selection import Selection

    region = roi_from_mapping(roi)
    if isinstance(region, Selection):  # a selection names rows of the original only
        inside_original = region.select_rows(original.means, lambda: _fingerprint(original))
        bounds = _box_of(original.means[inside_original])
        return [Region(name, inside_original.cpu(), _inside(bounds, edited.means).cpu())]
    return [Region(name, region.contains(original.means).cpu(), region.contains(edited.means).cpu())]


def regions_from_layers(layers: list[tuple[str, Any]], original: Gaussians, edited: Gaussians) -> list[Region]:
    """One region per layer, applied in order to ``original`` to give ``edited``: each layer's removed rows (of
    the original, followed through the layers before it) and its added rows (where they end up in ``edited``).

    Raises:
        ConfigError: the layers do not give ``edited`` from ``original``.
    """
    from gaussedit.scene.fingerprint import scene_fingerprint

    n = len(original)
    origin = torch.arange(n)  # the original row of each current row (-1 for an added one)
    owner = torch.full((n,), -1)  # the layer that added each current row
    scene = original
    removed_of: list[Tensor] = []
    for k, (_, layer) in enumerate(layers):
        keep = layer.keep_in(scene)
        gone = origin[~keep]
        removed_of.append(gone[gone >= 0])
        scene = layer.assemble(scene, keep)
        origin = torch.cat([origin[keep], torch.full((layer.added_count,), -1)])
        owner = torch.cat([owner[keep], torch.full((layer.added_count,), k)])
    if len(scene) != len(edited) or scene_fingerprint(scene) != scene_fingerprint(edited):
        raise ConfigError("the layers applied to the original do not give the edited scene; pass the layers of this "
                          "edit, in the order they were made")  # fmt: skip
    regions = []
    for k, (label, _) in enumerate(layers):
        rows = torch.zeros(n, dtype=torch.bool)
        rows[removed_of[k]] = True
        regions.append(Region(label, rows, owner == k))
    return regions


def preservation(renderer: Any, original: Gaussians, edited: Gaussians, cameras: Any, regions: list[Region],
                 original_images: Tensor, edited_images: Tensor) -> dict[str, Any]:  # fmt: skip
    """The report's ``preservation`` entry (module docstring).

    Args:
        original_images, edited_images: (C, H, W, 3) float32 renders of the two scenes from ``cameras``.
    """
    covers = []
    for region in regions:
        a = _cover(renderer, original, region.original_rows, cameras)
        b = _cover(renderer, edited, region.edited_rows, cameras)
        covers.append(a | b)
    covered = torch.stack(covers).any(0) if covers else torch.zeros(original_images.shape[:3], dtype=torch.bool)
    # covered pixels take the original's values before SSIM, so a window at a region's edge sees no difference
    # from inside the region
    ssim_map = _ssim_maps(original_images, torch.where(covered[..., None], original_images, edited_images))
    out: dict[str, Any] = {
        "cover_threshold": COVER_THRESHOLD,
        "ring_pixels": RING_PIXELS,
        "outside": _figures(original_images, edited_images, ssim_map, ~covered),
        "regions": {},
    }
    for region, cover in zip(regions, covers):
        ring = _dilate(cover, RING_PIXELS) & ~covered
        out["regions"][region.name] = {"covered_share": round(float(cover.float().mean()), 6),
                                       "surroundings": _figures(original_images, edited_images, ssim_map, ring)}  # fmt: skip
    return out


def _figures(a: Tensor, b: Tensor, ssim_map: Tensor, keep: Tensor) -> dict[str, Any]:
    pixels = int(keep.sum())
    if pixels == 0:
        return {"pixels": 0, "psnr_db": None, "ssim": None, "mse": None, "identical": None}
    diff = (a - b)[keep]
    mse = float((diff.double() ** 2).mean())
    psnr = None if mse == 0 else 10 * math.log10(1.0 / mse)
    return {"pixels": pixels, "psnr_db": None if psnr is None else round(psnr, 4), "mse": mse,
            "ssim": round(float(ssim_map[keep].double().mean()), 6), "identical": mse == 0}  # fmt: skip


def _ssim_maps(a: Tensor, b: Tensor) -> Tensor:
    """(C, H, W) per-pixel SSIM of each view pair (scikit-image, colour channels averaged)."""
    from skimage.metrics import structural_similarity

    maps = []
    for x, y in zip(a.numpy(), b.numpy()):
        _, full = structural_similarity(x, y, channel_axis=-1, data_range=1.0, gaussian_weights=True, sigma=1.5,
                                        use_sample_covariance=False, full=True)  # fmt: skip
        maps.append(full.mean(axis=-1))
    return torch.from_numpy(np.stack(maps).astype(np.float32))


@torch.no_grad()
def _cover(renderer: Any, scene: Gaussians, rows: Tensor, cameras: Any) -> Tensor:
    """(C, H, W) bool: where ``rows`` of ``scene`` show (indicator render, white on black)."""
    from gaussedit.render import render_gaussians

    if not bool(rows.any()):
        return torch.zeros(len(cameras), cameras.height, cameras.width, dtype=torch.bool)
    rgb = torch.where(rows.to(scene.device)[:, None], 1.0, 0.0).to(scene.dtype).expand(len(scene), 3)
    indicator = Gaussians(scene.means, scene.log_scales, scene.quats, scene.opacity_logits, rgb_to_sh_dc(rgb),
                          torch.zeros_like(scene.sh_rest))  # fmt: skip
    black = torch.zeros(len(cameras), 3, dtype=scene.dtype, device=scene.device)
    renders, _, _ = render_gaussians(renderer, indicator, cameras, backgrounds=black)
    return (renders[..., 0] > COVER_THRESHOLD).to("cpu")


def _dilate(mask: Tensor, pixels: int) -> Tensor:
    """(C, H, W) bool grown by a (2 pixels + 1)² square."""
    grown = torch.nn.functional.max_pool2d(mask[:, None].float(), 2 * pixels + 1, stride=1, padding=pixels)
    return grown[:, 0] > 0


def _box_of(means: Tensor) -> tuple[Tensor, Tensor]:
    return means.min(0).values, means.max(0).values


def _inside(bounds: tuple[Tensor, Tensor], means: Tensor) -> Tensor:
    lo, hi = (b.to(means) for b in bounds)
    return ((means >= lo) & (means <= hi)).all(-1)


def _fingerprint(scene: Gaussians) -> str:
    from gaussedit.scene.fingerprint import scene_fingerprint

    return scene_fingerprint(scene)


__all__ = ["COVER_THRESHOLD", "RING_PIXELS", "Region", "preservation", "regions_from_layers", "regions_from_roi"]
