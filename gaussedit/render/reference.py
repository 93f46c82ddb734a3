"""The ``torch`` renderer: a readable pure-torch reference rasterizer, the oracle for the fast ones.

Compositing follows gsplat 1.5's ``rasterize_to_pixels`` exactly, per pixel, in float arithmetic of the inputs'
dtype (float64 works, for gradient checks):

* a pixel at integer (x, y) has its centre at (x + 0.5, y + 0.5) and only sees the Gaussians binned to its tile,
  in their front-to-back order;
* with d = mean2d - centre, ``power = 0.5 (a dx² + c dy²) + b dx dy`` and ``alpha = min(0.999, o exp(-power))``;
  a Gaussian is skipped where power < 0 or alpha < 1/255;
* with T the transmittance before it, a Gaussian contributes ``alpha T`` unless ``T (1 - alpha) <= 1e-4``, in
  which case the pixel stops (that Gaussian and all behind it are dropped);
* the output is ``sum c alpha T`` and ``alpha_out = 1 - T_final``.

Tiles are processed in chunks of similar list length; each chunk evaluates a dense (tiles, pixels, list)
tensor, and when gradients are needed it is wrapped in :func:`torch.utils.checkpoint.checkpoint` so memory stays
bounded by one chunk. Autograd provides every gradient.

Frozen rows (``frozen_rows``, :attr:`~gaussedit.render.core.Splats.frozen_rows`) need nothing here: the shared code
in :mod:`gaussedit.render.core` gives their rows no autograd graph (this renderer's torch projection takes them
detached, in the same call as the others, so the values are those of ``frozen_rows=0`` bit for bit), and autograd
drops whatever it computes for them. The oracle stays the readable one; the fast renderers skip the work.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from gaussedit.registry.spec import ComponentSpec
from gaussedit.render.core import Splats, TileRasterizer
from gaussedit.render.errors import RenderInputError
from gaussedit.render.projection import ALPHA_THRESHOLD
from gaussedit.render.tiles import depth_order, isect_tiles, tile_bounds

MAX_ALPHA = 0.999
"""Alphas are clamped to this, so that transmittance never reaches 0."""

T_STOP = 1e-4
"""A pixel stops compositing before its transmittance falls to this."""


@dataclass
class TorchRendererConfig:
    """Config of the ``torch`` reference renderer.

    Attributes:
        tile_size: tile edge in pixels (gsplat's default 16).
        chunk_elements: budget of (tile pixel x list entry) pairs evaluated at once; bounds peak memory
            (about 40 bytes per pair).
    """

    tile_size: int = 16
    chunk_elements: int = 1 << 21


def composite_tile_chunk(
    means2d: Tensor, conics: Tensor, colors: Tensor, opacities: Tensor, pixels: Tensor, present: Tensor
) -> tuple[Tensor, Tensor]:
    """Composite B tiles of P pixels, each over its padded front-to-back list of L Gaussians.

    Shape:
        means2d: (B, L, 2); conics: (B, L, 3); colors: (B, L, D); opacities: (B, L); pixels: (B, P, 2) pixel
        centres; present: (B, L) bool, False for padding.
        Returns colors (B, P, D) and final transmittance (B, P).
    """
    delta = means2d[:, None, :, :] - pixels[:, :, None, :]  # (B, P, L, 2)
    dx, dy = delta[..., 0], delta[..., 1]
    a, b, c = (conics[:, None, :, k] for k in range(3))
    power = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    alpha = torch.clamp_max(opacities[:, None, :] * torch.exp(-power), MAX_ALPHA)
    live = (power >= 0) & (alpha >= ALPHA_THRESHOLD) & present[:, None, :]
    alpha = torch.where(live, alpha, torch.zeros_like(alpha))
    trans_after = torch.cumprod(1.0 - alpha, dim=-1)  # T after each Gaussian
    kept = trans_after > T_STOP  # a prefix of each pixel's list: T only decreases
    ones = torch.ones_like(trans_after[..., :1])
    trans_before = torch.cat([ones, trans_after[..., :-1]], dim=-1)
    weights = torch.where(kept, alpha * trans_before, torch.zeros_like(alpha))
    out = torch.einsum("bpl,bld->bpd", weights, colors)
    final_t = torch.where(kept, 1.0 - alpha, torch.ones_like(alpha)).prod(dim=-1)
    return out, final_t


def rasterize_to_pixels_torch(
    means2d: Tensor,
    conics: Tensor,
    colors: Tensor,
    opacities: Tensor,
    offsets: Tensor,
    flat_ids: Tensor,
    width: int,
    height: int,
    tile_size: int,
    tiles_x: int,
    tiles_y: int,
    *,
    chunk_elements: int = 1 << 21,
) -> tuple[Tensor, Tensor]:
    """Composite binned 2D Gaussians into C images (no background).

    Args:
        means2d: (C, N, 2) pixel centres of the Gaussians.
        conics: (C, N, 3) inverse 2D covariances (a, b, c).
        colors: (C, N, D) per-view colours.
        opacities: (C, N) opacities.
        offsets: (C * T + 1,) int64 CSR offsets of the tile lists (see :mod:`gaussedit.render.tiles`).
        flat_ids: (M,) int64 flattened camera-Gaussian indices of the tile lists.
        width, height, tile_size, tiles_x, tiles_y: image and tile grid.
        chunk_elements: how many (pixel, list entry) pairs to evaluate at once.

    Returns:
        colors (C, H, W, D) and alphas (C, H, W, 1).
    """
    c, n, d = colors.shape
    num_tiles = tiles_x * tiles_y
    p = tile_size * tile_size
    dtype, device = means2d.dtype, means2d.device
    flat = (means2d.reshape(c * n, 2), conics.reshape(c * n, 3), colors.reshape(c * n, d), opacities.reshape(-1))
    local = torch.arange(p, device=device)
    local_xy = torch.stack([local % tile_size, local // tile_size], dim=-1).to(dtype) + 0.5  # (P, 2)

    counts = offsets[1:] - offsets[:-1]
    busy = torch.nonzero(counts > 0)[:, 0]
    busy = busy[torch.argsort(counts[busy], stable=True)]  # similar list lengths share a chunk
    lengths = counts[busy].tolist()
    tile_ids, chunk_colors, chunk_trans = [], [], []
    start = 0
    while start < len(lengths):
        stop = start + 1
        while stop < len(lengths) and (stop - start + 1) * p * lengths[stop] <= chunk_elements:
            stop += 1
        tids = busy[start:stop]
        slot = torch.arange(lengths[stop - 1], device=device)
        present = slot[None, :] < counts[tids][:, None]
        entry = torch.where(present, offsets[tids][:, None] + slot[None, :], torch.zeros_like(slot)[None, :])
        gid = flat_ids[entry]
        origin = torch.stack([(tids % num_tiles) % tiles_x, (tids % num_tiles) // tiles_x], dim=-1).to(dtype)
        pixels = origin[:, None, :] * tile_size + local_xy[None]
        args = (flat[0][gid], flat[1][gid], flat[2][gid], flat[3][gid], pixels, present)
        if torch.is_grad_enabled() and any(t.requires_grad for t in args[:4]):
            out, trans = checkpoint(composite_tile_chunk, *args, use_reentrant=False)
        else:
            out, trans = composite_tile_chunk(*args)
        tile_ids.append(tids)
        chunk_colors.append(out)
        chunk_trans.append(trans)
        start = stop

    all_colors = colors.new_zeros(c * num_tiles, p, d)
    all_trans = colors.new_ones(c * num_tiles, p)
    if tile_ids:
        ids = torch.cat(tile_ids)
        all_colors = all_colors.index_copy(0, ids, torch.cat(chunk_colors))
        all_trans = all_trans.index_copy(0, ids, torch.cat(chunk_trans))
    image = _tiles_to_image(all_colors, c, tiles_x, tiles_y, tile_size, width, height)
    trans = _tiles_to_image(all_trans[..., None], c, tiles_x, tiles_y, tile_size, width, height)
    return image, 1.0 - trans


def _tiles_to_image(values: Tensor, c: int, tiles_x: int, tiles_y: int, tile_size: int, width: int, height: int):
    """(C * T, P, D) per-tile pixel values -> (C, H, W, D) image, cropping the overhang of border tiles."""
    d = values.shape[-1]
    img = values.reshape(c, tiles_y, tiles_x, tile_size, tile_size, d).permute(0, 1, 3, 2, 4, 5)
    img = img.reshape(c, tiles_y * tile_size, tiles_x * tile_size, d)
    return img[:, :height, :width]


class TorchRenderer(TileRasterizer):
    """Pure-torch reference renderer (slow, readable, differentiable by autograd, any float dtype)."""

    def __init__(self, config: TorchRendererConfig | None = None) -> None:
        self.config = config or TorchRendererConfig()
        if self.config.tile_size <= 0:
            raise RenderInputError(f"tile_size {self.config.tile_size} must be a positive number of pixels")
        if self.config.chunk_elements <= 0:
            raise RenderInputError(f"chunk_elements {self.config.chunk_elements} must be positive")
        self.tile_size = self.config.tile_size

    def composite(self, splats: Splats) -> tuple[Tensor, Tensor]:
        proj = splats.projection
        bounds = tile_bounds(proj.means2d, proj.radii, splats.tile_size, splats.tiles_x, splats.tiles_y)
        offsets, flat_ids = isect_tiles(bounds.cpu(), depth_order(proj.depths).cpu(), splats.tiles_x, splats.tiles_y)
        device = splats.colors.device
        dtype = proj.means2d.dtype
        return rasterize_to_pixels_torch(
            proj.means2d,
            proj.conics,
            splats.colors.to(dtype),
            splats.opacities.to(dtype),
            offsets.to(device),
            flat_ids.to(device),
            splats.width,
            splats.height,
            splats.tile_size,
            splats.tiles_x,
            splats.tiles_y,
            chunk_elements=self.config.chunk_elements,
        )


SPEC = ComponentSpec(
    kind="renderer",
    description="pure-torch reference rasterizer (gsplat 1.5 conventions; slow, the oracle for tests)",
    config=TorchRendererConfig,
    build=lambda cfg, ctx: TorchRenderer(cfg),
)
