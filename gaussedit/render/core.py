"""The renderer skeleton shared by every tile rasterizer: validation, projection, colours, and output assembly.

A concrete renderer subclasses :class:`TileRasterizer` and implements only :meth:`TileRasterizer.composite`,
the O(pixels x overlaps) front-to-back alpha compositing of projected 2D Gaussians. Everything else is plain
torch here, so that all renderers agree bit for bit on what they composite:

1. :meth:`TileRasterizer.project`: by default the torch
   :func:`~gaussedit.render.projection.project_gaussians` (means2d, conics, depths, radii); a renderer may
   override it with a faster implementation of the same mathematics;
2. colours: plain (N, D) / (C, N, D), or SH evaluated per view (``clamp_min(SH + 0.5, 0)``);
3. the render mode appends the depth as an extra channel ("D"/"ED" render only the depth);
4. compositing (the subclass: tile binning as in :mod:`gaussedit.render.tiles`, then front-to-back blending),
   giving colours (C, H, W, D) and alphas (C, H, W, 1) without background;
5. background ``+ (1 - alpha) * bg`` and, for "ED", depth / max(alpha, 1e-10).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from gaussedit.protocols import RENDER_MODES
from gaussedit.render.budget import check_image_size
from gaussedit.render.errors import RenderInputError
from gaussedit.render.projection import Projection, project_gaussians
from gaussedit.render.sh import sh_colors
from gaussedit.render.tiles import tile_grid


@dataclass
class Splats:
    """Projected, coloured Gaussians of C cameras, ready to composite.

    Attributes:
        projection: the projected Gaussians (means2d, conics, depths, radii, valid).
        colors: (C, N, D) per-view colours to composite (depth appended for the +D modes; differentiable).
        opacities: (C, N) opacities (differentiable).
        backgrounds: (C, D) background colours (zeros for the depth channel) or None.
        width, height, tile_size, tiles_x, tiles_y: the image and tile grid.
    """

    projection: Projection
    colors: Tensor
    opacities: Tensor
    backgrounds: Tensor | None
    width: int
    height: int
    tile_size: int
    tiles_x: int
    tiles_y: int

    @property
    def num_cameras(self) -> int:
        return int(self.opacities.shape[0])


def check_inputs(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    sh_degree: int | None,
    backgrounds: Tensor | None,
    render_mode: str,
) -> None:
    """Raise :class:`RenderInputError` (one line) when the rasterize arguments are inconsistent."""
    if render_mode not in RENDER_MODES:
        raise RenderInputError(f"render_mode {render_mode!r} is unknown; use one of {', '.join(RENDER_MODES)}")
    if means.ndim != 2 or means.shape[1] != 3:
        raise RenderInputError(f"means has shape {tuple(means.shape)}; expected (N, 3)")
    n = means.shape[0]
    for name, t, shape in (("quats", quats, (n, 4)), ("scales", scales, (n, 3))):
        if tuple(t.shape) != shape:
            raise RenderInputError(f"{name} has shape {tuple(t.shape)}; expected {shape} for {n} Gaussians")
    if viewmats.ndim != 3 or viewmats.shape[1:] != (4, 4):
        raise RenderInputError(f"viewmats has shape {tuple(viewmats.shape)}; expected (C, 4, 4)")
    c = viewmats.shape[0]
    if tuple(Ks.shape) != (c, 3, 3):
        raise RenderInputError(f"Ks has shape {tuple(Ks.shape)}; expected ({c}, 3, 3) to match viewmats")
    if tuple(opacities.shape) not in ((n,), (c, n)):
        raise RenderInputError(f"opacities has shape {tuple(opacities.shape)}; expected ({n},) or ({c}, {n})")
    if int(width) <= 0 or int(height) <= 0:
        raise RenderInputError(f"image size {width}x{height} must be positive")
    check_image_size(int(width), int(height), cameras=c, channels=colors.shape[-1] + ("D" in render_mode))
    if sh_degree is None:
        if colors.ndim not in (2, 3) or colors.shape[-2] != n or (colors.ndim == 3 and colors.shape[0] != c):
            raise RenderInputError(
                f"colors has shape {tuple(colors.shape)}; expected ({n}, D) or ({c}, {n}, D) "
                "(pass sh_degree for SH coefficients)"
            )
    else:
        if colors.ndim not in (3, 4) or colors.shape[-3] != n or (colors.ndim == 4 and colors.shape[0] != c):
            raise RenderInputError(
                f"colors has shape {tuple(colors.shape)}; expected SH coefficients ({n}, K, 3) or ({c}, {n}, K, 3)"
            )
    if backgrounds is not None:
        d = colors.shape[-1]
        if tuple(backgrounds.shape) != (c, d):
            raise RenderInputError(
                f"backgrounds has shape {tuple(backgrounds.shape)}; expected ({c}, {d}), one colour per camera"
            )


def make_splats(
    proj: Projection,
    means: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    width: int,
    height: int,
    *,
    tile_size: int,
    sh_degree: int | None,
    backgrounds: Tensor | None,
    render_mode: str,
) -> Splats:
    """Steps 2-3 of the module docstring: per-view colours (with the depth channel) and opacities."""
    c = viewmats.shape[0]
    n = means.shape[0]
    if sh_degree is None:
        cols = colors if colors.ndim == 3 else colors[None].expand(c, -1, -1)
    else:
        cols = sh_colors(int(sh_degree), means, colors, viewmats)
    depth = proj.depths[..., None]
    if render_mode in ("RGB+D", "RGB+ED"):
        cols = torch.cat([cols, depth.to(cols.dtype)], dim=-1)
        if backgrounds is not None:
            backgrounds = torch.cat([backgrounds, backgrounds.new_zeros(c, 1)], dim=-1)
    elif render_mode in ("D", "ED"):
        cols = depth.to(means.dtype)
        if backgrounds is not None:
            backgrounds = backgrounds.new_zeros(c, 1)
    ops = opacities if opacities.ndim == 2 else opacities[None].expand(c, n)
    tiles_x, tiles_y = tile_grid(width, height, tile_size)
    return Splats(
        projection=proj,
        colors=cols,
        opacities=ops,
        backgrounds=backgrounds,
        width=width,
        height=height,
        tile_size=tile_size,
        tiles_x=tiles_x,
        tiles_y=tiles_y,
    )


def prepare_splats(
    means: Tensor,
    quats: Tensor,
    scales: Tensor,
    opacities: Tensor,
    colors: Tensor,
    viewmats: Tensor,
    Ks: Tensor,
    width: int,
    height: int,
    *,
    tile_size: int,
    sh_degree: int | None = None,
    backgrounds: Tensor | None = None,
    render_mode: str = "RGB",
    near_plane: float = 0.01,
    far_plane: float = 1e10,
    eps2d: float = 0.3,
) -> Splats:
    """Steps 1-3 with the torch projection: validate, project, colour (arguments as ``rasterize``)."""
    check_inputs(
        means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds, render_mode
    )
    proj = project_gaussians(
        means, quats, scales, opacities, viewmats, Ks, int(width), int(height),
        eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
    )  # fmt: skip
    return make_splats(
        proj, means, opacities, colors, viewmats, int(width), int(height), tile_size=tile_size,
        sh_degree=sh_degree, backgrounds=backgrounds, render_mode=render_mode,
    )  # fmt: skip


def finish_render(
    splats: Splats, render_colors: Tensor, render_alphas: Tensor, render_mode: str
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Step 5 of the module docstring: background, expected depth, and the ``meta`` dict."""
    if splats.backgrounds is not None:
        bg = splats.backgrounds.to(render_colors.dtype)
        render_colors = render_colors + bg[:, None, None, :] * (1.0 - render_alphas)
    if render_mode in ("ED", "RGB+ED"):
        depth = render_colors[..., -1:] / render_alphas.clamp_min(1e-10)
        render_colors = torch.cat([render_colors[..., :-1], depth], dim=-1)
    proj = splats.projection
    meta = {
        "radii": proj.radii,
        "means2d": proj.means2d,
        "depths": proj.depths,
        "conics": proj.conics,
        "opacities": splats.opacities,
        "width": splats.width,
        "height": splats.height,
        "tile_size": splats.tile_size,
        "tile_width": splats.tiles_x,
        "tile_height": splats.tiles_y,
        "n_cameras": splats.num_cameras,
    }
    return render_colors, render_alphas, meta


class TileRasterizer(ABC):
    """A :class:`~gaussedit.protocols.Renderer` whose subclasses implement only :meth:`composite`."""

    tile_size: int = 16

    def rasterize(
        self,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        opacities: Tensor,
        colors: Tensor,
        viewmats: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        *,
        sh_degree: int | None = None,
        backgrounds: Tensor | None = None,
        render_mode: str = "RGB",
        near_plane: float = 0.01,
        far_plane: float = 1e10,
        eps2d: float = 0.3,
    ) -> tuple[Tensor, Tensor, dict[str, Any]]:
        """Render N Gaussians into C cameras; see :meth:`gaussedit.protocols.Renderer.rasterize`."""
        check_inputs(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds,
            render_mode,
        )  # fmt: skip
        width, height = int(width), int(height)
        proj = self.project(
            means, quats, scales, opacities, viewmats, Ks, width, height,
            eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
        )  # fmt: skip
        splats = make_splats(
            proj, means, opacities, colors, viewmats, width, height, tile_size=self.tile_size,
            sh_degree=sh_degree, backgrounds=backgrounds, render_mode=render_mode,
        )  # fmt: skip
        render_colors, render_alphas = self.composite(splats)
        return finish_render(splats, render_colors, render_alphas, render_mode)

    def project(
        self,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        opacities: Tensor,
        viewmats: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        *,
        eps2d: float,
        near_plane: float,
        far_plane: float,
    ) -> Projection:
        """Project the Gaussians (default: the torch :func:`~gaussedit.render.projection.project_gaussians`)."""
        return project_gaussians(
            means, quats, scales, opacities, viewmats, Ks, width, height,
            eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
        )  # fmt: skip

    @abstractmethod
    def composite(self, splats: Splats) -> tuple[Tensor, Tensor]:
        """Bin the splats into tiles and composite them front to back, without background.

        Returns:
            colors (C, H, W, D) = sum_i c_i alpha_i T_i and alphas (C, H, W, 1) = 1 - T_final, differentiable
            with respect to ``splats.projection.means2d``, ``.conics``, ``splats.colors`` and ``.opacities``.
        """
