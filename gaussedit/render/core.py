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
   giving colours (C, H, W, D) and alphas (C, H, W, 1) without background (or blended over it, for a renderer
   whose :meth:`TileRasterizer.blends_backgrounds` says so);
5. background ``+ (1 - alpha) * bg`` and, for "ED", depth / max(alpha, 1e-10).

Frozen rows (``frozen_rows=K``): the first K Gaussians need no gradients (the edit engine's untouched part G_n,
placed first). Their projection and colours are computed without autograd and concatenated with the others', so
the backward pass never goes through them, and :attr:`Splats.frozen_rows` tells the compositing backward that
their rows may be skipped. :meth:`TileRasterizer.rasterize_with_prefix` also composites the frozen prefix alone
from that same projection (the edit engine's context render of G_n). Both give, bit for bit, what separate
``rasterize`` calls give (docs/renderers.md).
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from gaussedit.protocols import FROZEN_ROWS, MASK_WEIGHTS, PREFIX_RENDER, RENDER_MODES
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
        frozen_rows: the first K of the N Gaussians need no gradients: whatever a compositing backward returns
            for their rows of ``projection``, ``colors`` and ``opacities`` is discarded (those rows were computed
            without autograd, or from detached inputs), so it may skip computing them and return zeros there.
            They still take part in every pixel's compositing (transmittance, the colour behind).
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
    frozen_rows: int = 0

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


def frozen_count(frozen_rows: int, n: int) -> int:
    """``frozen_rows`` checked against the N Gaussians (0 <= K <= N; :class:`RenderInputError` otherwise)."""
    k = int(frozen_rows)
    if not 0 <= k <= n:
        raise RenderInputError(f"frozen_rows {frozen_rows} must be between 0 and the number of Gaussians ({n})")
    return k


def detach_rows(t: Tensor, k: int, dim: int = 0) -> Tensor:
    """``t`` with its first ``k`` rows along ``dim`` cut from the autograd graph: a copy (same values) when ``t``
    requires grad and ``k`` > 0, else ``t`` itself."""
    if k <= 0 or not t.requires_grad or not torch.is_grad_enabled():
        return t
    dim = dim % t.ndim
    if k >= t.shape[dim]:
        return t.detach()
    return torch.cat([t.narrow(dim, 0, k).detach(), t.narrow(dim, k, t.shape[dim] - k)], dim=dim)


def color_row_dim(colors: Tensor, sh_degree: int | None) -> int:
    """The Gaussian axis of ``colors``: 0 for (N, D) / (N, K, 3), 1 for per-view (C, N, D) / (C, N, K, 3)."""
    return colors.ndim - (2 if sh_degree is None else 3)


def view_colors(colors: Tensor, means: Tensor, viewmats: Tensor, sh_degree: int | None) -> Tensor:
    """Step 2 of the module docstring: (C, N, D) colours per view (plain colours broadcast, or SH evaluated)."""
    if sh_degree is None:
        return colors if colors.ndim == 3 else colors[None].expand(viewmats.shape[0], -1, -1)
    return sh_colors(int(sh_degree), means, colors, viewmats)


def cat_projections(head: Projection, tail: Projection) -> Projection:
    """The projection of rows [head; tail] from the projections of the two parts (per-camera arrays joined)."""
    return Projection(
        means2d=torch.cat([head.means2d, tail.means2d], dim=1),
        conics=torch.cat([head.conics, tail.conics], dim=1),
        depths=torch.cat([head.depths, tail.depths], dim=1),
        radii=torch.cat([head.radii, tail.radii], dim=1),
        valid=torch.cat([head.valid, tail.valid], dim=1),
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
    frozen_rows: int = 0,
    view_cols: Tensor | None = None,
) -> Splats:
    """Steps 2-3 of the module docstring: per-view colours (with the depth channel) and opacities.

    ``frozen_rows``: the first K rows get their colours and opacities without autograd (recorded in
    :attr:`Splats.frozen_rows`). ``view_cols``: the (C, N, D) colours of step 2 when the caller already has them
    (e.g. computed in two parts, :meth:`TileRasterizer.rasterize`); ``colors`` is then not evaluated again.
    """
    c = viewmats.shape[0]
    n = means.shape[0]
    k = frozen_count(frozen_rows, n)
    if view_cols is None:
        cdim = color_row_dim(colors, sh_degree)
        view_cols = view_colors(detach_rows(colors, k, cdim), detach_rows(means, k), viewmats, sh_degree)
    cols = view_cols
    depth = proj.depths[..., None]
    if render_mode in ("RGB+D", "RGB+ED"):
        cols = torch.cat([cols, depth.to(cols.dtype)], dim=-1)
        if backgrounds is not None:
            backgrounds = torch.cat([backgrounds, backgrounds.new_zeros(c, 1)], dim=-1)
    elif render_mode in ("D", "ED"):
        cols = depth.to(means.dtype)
        if backgrounds is not None:
            backgrounds = backgrounds.new_zeros(c, 1)
    opacities = detach_rows(opacities, k, -1)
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
        frozen_rows=k,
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
    frozen_rows: int = 0,
) -> Splats:
    """Steps 1-3 with the torch projection: validate, project, colour (arguments as ``rasterize``). The first
    ``frozen_rows`` rows enter the projection and the colours detached (one call, so the values are those of
    ``frozen_rows=0`` bit for bit)."""
    check_inputs(
        means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds, render_mode
    )
    k = frozen_count(frozen_rows, means.shape[0])
    means, quats, scales = (detach_rows(t, k) for t in (means, quats, scales))
    opacities, colors = detach_rows(opacities, k, -1), detach_rows(colors, k, color_row_dim(colors, sh_degree))
    proj = project_gaussians(
        means, quats, scales, opacities, viewmats, Ks, int(width), int(height),
        eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
    )  # fmt: skip
    return make_splats(
        proj, means, opacities, colors, viewmats, int(width), int(height), tile_size=tile_size,
        sh_degree=sh_degree, backgrounds=backgrounds, render_mode=render_mode, frozen_rows=k,
    )  # fmt: skip


def finish_render(
    splats: Splats, render_colors: Tensor, render_alphas: Tensor, render_mode: str, *, blended: bool = False
) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Step 5 of the module docstring: background, expected depth, and the ``meta`` dict. ``blended``: the
    compositing already blended ``splats.backgrounds`` (:meth:`TileRasterizer.blends_backgrounds`)."""
    if splats.backgrounds is not None and not blended:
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
    """A :class:`~gaussedit.protocols.Renderer` whose subclasses implement only :meth:`composite`.

    Attributes:
        tile_size: tile edge in pixels.
        capabilities: the three optional renderer extras (:data:`~gaussedit.protocols.RENDERER_CAPABILITIES`).
        rowwise_projection: whether :meth:`project` gives every Gaussian the same bits whatever the other rows
            are (a per-(camera, Gaussian) kernel such as ``cpu``'s fused one). Then the frozen prefix is projected
            in a no-grad call of its own (no backward work for it) and :meth:`rasterize_with_prefix` composites
            the prefix from that same projection. None (the default): True when a subclass overrides
            :meth:`project` and the cameras need no gradient; the torch projection is not row-wise bit for bit
            (its batched matmuls pick kernels by size), so the base class then enters the frozen rows into its
            one projection call detached, and renders the prefix with a call of its own.
    """

    tile_size: int = 16
    rowwise_projection: bool | None = None
    capabilities: frozenset[str] = frozenset({FROZEN_ROWS, PREFIX_RENDER, MASK_WEIGHTS})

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
        frozen_rows: int = 0,
    ) -> tuple[Tensor, Tensor, dict[str, Any]]:
        """Render N Gaussians into C cameras; see :meth:`gaussedit.protocols.Renderer.rasterize`.

        ``frozen_rows``: the first K Gaussians need no gradients. They get none (their projection and colours are
        computed without autograd), and the compositing backward may skip them (:attr:`Splats.frozen_rows`); the
        renders and the other rows' gradients are those of ``frozen_rows=0``, bit for bit.
        """
        check_inputs(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds,
            render_mode,
        )  # fmt: skip
        width, height = int(width), int(height)
        k = frozen_count(frozen_rows, means.shape[0])
        split = k > 0 and torch.is_grad_enabled() and self._rowwise(viewmats, Ks)
        proj, cols, _ = self._project_rows(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree=sh_degree,
            frozen_rows=k, split=split, eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
        )  # fmt: skip
        splats = make_splats(
            proj, means, opacities, colors, viewmats, width, height, tile_size=self.tile_size,
            sh_degree=sh_degree, backgrounds=backgrounds, render_mode=render_mode, frozen_rows=k, view_cols=cols,
        )  # fmt: skip
        blended = self.blends_backgrounds(splats)
        render_colors, render_alphas = self.composite(splats)
        return finish_render(splats, render_colors, render_alphas, render_mode, blended=blended)

    def rasterize_with_prefix(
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
        frozen_rows: int,
        sh_degree: int | None = None,
        backgrounds: Tensor | None = None,
        render_mode: str = "RGB",
        prefix_backgrounds: Tensor | None = None,
        prefix_render_mode: str = "RGB+ED",
        near_plane: float = 0.01,
        far_plane: float = 1e10,
        eps2d: float = 0.3,
    ) -> tuple[tuple[Tensor, Tensor, dict[str, Any]], tuple[Tensor, Tensor, dict[str, Any]]]:
        """Two renders from one projection of the frozen prefix: all N Gaussians (as :meth:`rasterize` with
        ``frozen_rows``), and the first ``frozen_rows`` alone, without gradients, in ``prefix_render_mode`` over
        ``prefix_backgrounds``. Each equals bit for bit what its own ``rasterize`` call gives.

        The prefix is projected and coloured once; :meth:`composite_with_prefix` composites both (by default
        re-binning the projection's first K rows for the prefix). Renderers without this method get the two
        ``rasterize`` calls from the edit engine instead (docs/renderers.md).

        Returns:
            ``(renders, alphas, meta)`` of all N, and ``(renders, alphas, meta)`` of the prefix, whose meta also
            holds ``"seconds"``: the wall time of the prefix's own work (for timing reports; 0.0 where
            :meth:`composite_with_prefix` composites both in one pass).
        """
        check_inputs(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree, backgrounds,
            render_mode,
        )  # fmt: skip
        width, height = int(width), int(height)
        n = means.shape[0]
        k = frozen_count(frozen_rows, n)
        cdim = color_row_dim(colors, sh_degree)
        head = (means[:k], quats[:k], scales[:k], opacities[..., :k], colors.narrow(cdim, 0, k))
        check_inputs(
            *head, viewmats, Ks, width, height, sh_degree, prefix_backgrounds, prefix_render_mode
        )  # fmt: skip
        common = {"sh_degree": sh_degree, "near_plane": near_plane, "far_plane": far_plane, "eps2d": eps2d}
        if k == 0 or not self._rowwise(viewmats, Ks):
            main = self.rasterize(
                means, quats, scales, opacities, colors, viewmats, Ks, width, height, backgrounds=backgrounds,
                render_mode=render_mode, frozen_rows=k, **common,
            )  # fmt: skip
            t0 = time.perf_counter()
            with torch.no_grad():
                prefix = self.rasterize(
                    *head, viewmats, Ks, width, height, backgrounds=prefix_backgrounds,
                    render_mode=prefix_render_mode, **common,
                )  # fmt: skip
            prefix[2]["seconds"] = time.perf_counter() - t0
            return main, prefix
        proj, cols, (head_proj, head_cols) = self._project_rows(
            means, quats, scales, opacities, colors, viewmats, Ks, width, height, sh_degree=sh_degree,
            frozen_rows=k, split=True, eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
        )  # fmt: skip
        splats = make_splats(
            proj, means, opacities, colors, viewmats, width, height, tile_size=self.tile_size,
            sh_degree=sh_degree, backgrounds=backgrounds, render_mode=render_mode, frozen_rows=k, view_cols=cols,
        )  # fmt: skip
        with torch.no_grad():
            prefix_splats = make_splats(
                head_proj, head[0], head[3], head[4], viewmats, width, height, tile_size=self.tile_size,
                sh_degree=sh_degree, backgrounds=prefix_backgrounds, render_mode=prefix_render_mode,
                frozen_rows=k, view_cols=head_cols,
            )  # fmt: skip
        seconds = 0.0
        blended = (self.blends_backgrounds(splats), self.blends_backgrounds(prefix_splats))
        if type(self).composite_with_prefix is TileRasterizer.composite_with_prefix:
            main_out = self.composite(splats)
            t0 = time.perf_counter()
            with torch.no_grad():
                prefix_out = self.composite(prefix_splats)
            seconds = time.perf_counter() - t0
        else:  # a renderer that composites both in one pass: the prefix's time is in the main render's
            main_out, prefix_out = self.composite_with_prefix(splats, prefix_splats)
        main = finish_render(splats, *main_out, render_mode, blended=blended[0])
        with torch.no_grad():
            prefix = finish_render(prefix_splats, *prefix_out, prefix_render_mode, blended=blended[1])
        prefix[2]["seconds"] = seconds
        return main, prefix

    @torch.no_grad()
    def mask_weights(
        self,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        opacities: Tensor,
        viewmats: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        masks: Tensor,
        *,
        near_plane: float = 0.01,
        far_plane: float = 1e10,
        eps2d: float = 0.3,
    ) -> tuple[Tensor, dict[str, Any]]:
        """Each Gaussian's blending weight summed over each camera's pixels inside and outside a mask; see the
        ``mask_weights`` extra of :class:`~gaussedit.protocols.Renderer`.

        Args:
            masks: (C, H, W) float values in [0, 1], one per camera (not checked for range here).

        Returns:
            weights: (C, N, 2) float64, ``(Σ_p w_ip m_p, Σ_p w_ip (1 - m_p))`` with ``w_ip = alpha_ip T_ip`` the
                weight of Gaussian i at pixel p in :meth:`rasterize`'s compositing.
            meta: the projection's ``conics`` (C, N, 3), ``means2d`` (C, N, 2) and ``radii`` (C, N, 2).
        """
        n = means.shape[0]
        check_inputs(means, quats, scales, opacities, means.new_zeros(n, 2), viewmats, Ks, width, height, None,
                     None, "RGB")  # fmt: skip
        width, height = int(width), int(height)
        masks = torch.as_tensor(masks)
        if tuple(masks.shape) != (viewmats.shape[0], height, width):
            raise RenderInputError(f"masks of shape {tuple(masks.shape)} for {viewmats.shape[0]} cameras of "
                                   f"{width}x{height}; expected ({viewmats.shape[0]}, {height}, {width})")  # fmt: skip
        proj = self.project(means, quats, scales, opacities, viewmats, Ks, width, height, eps2d=eps2d,
                            near_plane=near_plane, far_plane=far_plane)  # fmt: skip
        splats = make_splats(proj, means, opacities, means.new_zeros(n, 2), viewmats, width, height,
                             tile_size=self.tile_size, sh_degree=None, backgrounds=None, render_mode="RGB")  # fmt: skip
        weights = self.composite_mask_weights(splats, masks.to(torch.float32))
        return weights, {"conics": proj.conics, "means2d": proj.means2d, "radii": proj.radii}

    def composite_mask_weights(self, splats: Splats, masks: Tensor) -> Tensor:
        """(C, N, 2) float64 per-Gaussian weights inside and outside ``masks`` (C, H, W) float32 (used by
        :meth:`mask_weights`; ``splats`` carry no gradient).

        The default is exact for any :meth:`composite`: with two colour channels of zeros, the colours' gradient
        of ``Σ_p m_p C_p,0 + (1 - m_p) C_p,1`` is the two sums, one composite and its backward per call. A
        renderer may override it with a pass that needs no backward (``cpu``).
        """
        colors = torch.zeros_like(splats.colors, requires_grad=True)
        with torch.enable_grad():
            rendered, _ = self.composite(replace(splats, colors=colors, backgrounds=None))
            m = masks.to(rendered)
            objective = (rendered[..., 0] * m).sum() + (rendered[..., 1] * (1.0 - m)).sum()
            (grad,) = torch.autograd.grad(objective, colors)
        return grad.to(torch.float64)

    def blends_backgrounds(self, splats: Splats) -> bool:
        """Whether :meth:`composite` (and :meth:`composite_with_prefix`) return these splats' colours already
        blended over ``splats.backgrounds`` (``colour + (1 - alpha) background`` per pixel, differentiable as
        that expression is in the colours and alphas), so that :func:`finish_render` does not blend them again.
        Default False: compositing returns colours without background."""
        return False

    def _rowwise(self, viewmats: Tensor, Ks: Tensor) -> bool:
        """:attr:`rowwise_projection`, resolved for these cameras."""
        if self.rowwise_projection is not None:
            return bool(self.rowwise_projection)
        cameras_need_grad = torch.is_grad_enabled() and (viewmats.requires_grad or Ks.requires_grad)
        return type(self).project is not TileRasterizer.project and not cameras_need_grad

    def _project_rows(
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
        sh_degree: int | None,
        frozen_rows: int,
        split: bool,
        eps2d: float,
        near_plane: float,
        far_plane: float,
    ) -> tuple[Projection, Tensor, tuple[Projection, Tensor] | None]:
        """Steps 1-2 for all rows: (projection, view colours), and those of the frozen prefix alone when ``split``.

        ``split``: the prefix is projected and coloured under ``torch.no_grad()`` in calls of its own and the rest
        with autograd; both are joined (bit for bit the one-call values for a row-wise :meth:`project`).
        Otherwise one call, with the prefix rows detached.
        """
        k, n = frozen_rows, means.shape[0]
        cdim = color_row_dim(colors, sh_degree)
        kw = {"eps2d": eps2d, "near_plane": near_plane, "far_plane": far_plane}
        if not split:
            means, quats, scales = (detach_rows(t, k) for t in (means, quats, scales))
            opacities, colors = detach_rows(opacities, k, -1), detach_rows(colors, k, cdim)
            proj = self.project(means, quats, scales, opacities, viewmats, Ks, width, height, **kw)
            return proj, view_colors(colors, means, viewmats, sh_degree), None
        with torch.no_grad():
            head_proj = self.project(means[:k], quats[:k], scales[:k], opacities[..., :k], viewmats, Ks, width,
                                     height, **kw)  # fmt: skip
            head_cols = view_colors(colors.narrow(cdim, 0, k), means[:k], viewmats, sh_degree)
        if k == n:
            return head_proj, head_cols, (head_proj, head_cols)
        tail_proj = self.project(means[k:], quats[k:], scales[k:], opacities[..., k:], viewmats, Ks, width, height,
                                 **kw)  # fmt: skip
        tail_cols = view_colors(colors.narrow(cdim, k, n - k), means[k:], viewmats, sh_degree)
        proj = cat_projections(head_proj, tail_proj)
        return proj, torch.cat([head_cols, tail_cols], dim=1), (head_proj, head_cols)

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

    def composite_with_prefix(
        self, splats: Splats, prefix: Splats
    ) -> tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]]:
        """:meth:`composite` of ``splats`` and, without gradients, of ``prefix`` (used by
        :meth:`rasterize_with_prefix`).

        ``prefix`` holds the first ``K = splats.frozen_rows`` Gaussians of ``splats``: its projection's arrays are
        the first K rows of ``splats.projection``'s, bit for bit; its colours, backgrounds and channel count are
        its own (e.g. RGB+ED for the edit engine's context). The default makes two :meth:`composite` calls. A
        renderer may override it to share work, e.g. bin once (the prefix's tile lists are the full lists with
        the ids >= K dropped, in the same order) or composite both in one pass over each tile; the results must
        stay those of the two calls, bit for bit.
        """
        main = self.composite(splats)
        with torch.no_grad():
            return main, self.composite(prefix)

    @abstractmethod
    def composite(self, splats: Splats) -> tuple[Tensor, Tensor]:
        """Bin the splats into tiles and composite them front to back, without background (over
        ``splats.backgrounds`` where :meth:`blends_backgrounds` is True).

        Returns:
            colors (C, H, W, D) = sum_i c_i alpha_i T_i and alphas (C, H, W, 1) = 1 - T_final, differentiable
            with respect to ``splats.projection.means2d``, ``.conics``, ``splats.colors`` and ``.opacities``.
        """
