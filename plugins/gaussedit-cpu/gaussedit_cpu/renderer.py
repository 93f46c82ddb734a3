"""The ``cpu`` renderer: numba kernels with hand-written backward passes, multi-threaded, float32.

Per call: the fused projection of :mod:`gaussedit_cpu.projection` (same mathematics as the shared torch
:func:`gaussedit.render.projection.project_gaussians`, used instead when camera gradients are requested),
SH colours in torch (shared code), then tile binning (:func:`gaussedit_cpu.kernels.bin_tiles`) and compositing
in :mod:`gaussedit_cpu.kernels`, wrapped in :class:`RasterizeToPixels` (a ``torch.autograd.Function`` whose
backward gives the gradients of means2d, conics, colours and opacities). Inputs of other float dtypes are cast
to float32 and their gradients cast back.

Frozen rows (``Splats.frozen_rows``, or ``frozen_rows=`` of :meth:`CpuRenderer.project`): the first K of the N
Gaussians need no gradients. The compositing backward computes no gradient terms, slots or sums for them (they
still take part in every pixel's transmittance and colour behind, so the other rows' gradients keep their
bits), skips the tiles whose list has no other Gaussian and stops each tile at its frontmost live one; the
fused projection's backward skips their rows. Their gradients are zeros.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gaussedit.registry.spec import ComponentSpec
from gaussedit.render.core import Splats, TileRasterizer
from gaussedit.render.errors import RenderInputError
from gaussedit.render.projection import Projection
from gaussedit_cpu import kernels
from gaussedit_cpu.projection import project_gaussians_fused
from gaussedit_cpu.threads import GAUSSIAN_CHUNK, numba_threads

logger = logging.getLogger(__name__)

MAX_PAIRS = 2**31 - 1
"""Camera-Gaussian pairs and intersections are indexed with int32."""


@dataclass
class CpuRendererConfig:
    """Config of the ``cpu`` renderer.

    The tile size is fixed at 16 pixels (gsplat's default): a tile row is one 16-lane SIMD vector.

    Attributes:
        num_threads: numba threads for the tile loops; None uses every core numba sees.
        chunk_size: tiles handed to a thread at a time (small values balance uneven tiles).
        one_pass_prefix: ``rasterize_with_prefix`` composites the frozen prefix in the same pass as all the
            Gaussians (:meth:`CpuRenderer.composite_one_pass`: same bits, the prefix's alphas shared, its time
            booked in the main render's; the default) instead of a second ``composite`` call (False). Read by
            :func:`build_renderer` (the registry's builder), which picks the class.
    """

    num_threads: int | None = None
    chunk_size: int = 2
    one_pass_prefix: bool = True


def _no_background(d: int) -> np.ndarray:
    """The kernels' "no background" argument for D channels."""
    return np.zeros((0, d), dtype=np.float32)


def _np(t: Tensor) -> np.ndarray:
    """A C-contiguous float32 numpy view (or copy) of a tensor, detached."""
    return t.detach().to(torch.float32).contiguous().numpy()


class RasterizeToPixels(torch.autograd.Function):
    """Composite binned 2D Gaussians with the numba kernels; differentiable in means2d, conics, colours, opacities.

    ``forward(means2d (C, N, 2), conics (C, N, 3), colors (C, N, D), opacities (C, N), bins, grid, threads,
    frozen=0, prefix_colors=None, backgrounds=None, prefix_backgrounds=None)`` returns colours (C, H, W, D) and
    alphas (C, H, W, 1), float32, blended over ``backgrounds`` ((C, D) float32 numpy, not differentiated) when
    given, else without background. ``bins`` is :func:`gaussedit_cpu.kernels.bin_tiles`'s :class:`~gaussedit_cpu.kernels.TileBins`,
    ``grid`` is ``(width, height, tile_size, tiles_x, tiles_y)``, ``threads`` is ``(num_threads, chunk_size)``.
    ``frozen``: the first K of each camera's N Gaussians need no gradient; the backward skips their gradient work
    and returns zeros for them (their alphas and colours still enter the other Gaussians' gradients exactly).
    ``prefix_colors`` (C, K, D'): also return, non-differentiable, the colours (C, H, W, D') and alphas of the
    first K Gaussians alone with these colours, composited in the same pass
    (:func:`gaussedit_cpu.kernels.rasterize_fwd_prefix`), over ``prefix_backgrounds`` when given.
    """

    @staticmethod
    def forward(
        ctx, means2d, conics, colors, opacities, bins, grid, threads, frozen=0, prefix_colors=None,
        backgrounds=None, prefix_backgrounds=None,
    ):  # fmt: skip
        width, height, tile_size, tiles_x, tiles_y = grid
        c, n, d = colors.shape
        bg = _no_background(d) if backgrounds is None else backgrounds
        m2d, con = _np(means2d).reshape(c * n, 2), _np(conics).reshape(c * n, 3)
        col, op = _np(colors).reshape(c * n, d), _np(opacities).reshape(c * n)
        out_color = np.empty((c, height, width, d), dtype=np.float32)
        out_trans = np.empty((c, height, width), dtype=np.float32)
        out_last = np.empty((c, height, width), dtype=np.int32)
        out_alpha = np.empty((c, height, width, 1), dtype=np.float32)
        prefix_out = ()
        with numba_threads(*threads):
            if prefix_colors is None:
                kernels.rasterize_fwd(
                    bins.offsets, bins.flat_ids, m2d, con, col, op, bins.rows, width, height, tiles_x,
                    out_color, out_trans, out_last, out_alpha[..., 0], bg,
                )  # fmt: skip
            else:
                k, dp = prefix_colors.shape[1:]
                p_color = np.empty((c, height, width, dp), dtype=np.float32)
                p_alpha = np.empty((c, height, width, 1), dtype=np.float32)
                kernels.rasterize_fwd_prefix(
                    bins.offsets, bins.flat_ids, m2d, con, col, op, bins.rows, width, height, tiles_x,
                    out_color, out_trans, out_last, out_alpha[..., 0], n, k,
                    _np(prefix_colors).reshape(c * k, dp), p_color, p_alpha[..., 0], bg,
                    _no_background(dp) if prefix_backgrounds is None else prefix_backgrounds,
                )  # fmt: skip
                prefix_out = (torch.from_numpy(p_color), torch.from_numpy(p_alpha))
                ctx.mark_non_differentiable(*prefix_out)
        ctx.grid, ctx.threads, ctx.shape, ctx.frozen = grid, threads, (c, n, d), int(frozen)
        ctx.arrays = (bins, m2d, con, col, op, out_trans, out_last, bg)
        ctx.dtypes = (means2d.dtype, conics.dtype, colors.dtype, opacities.dtype)
        ctx.set_materialize_grads(False)  # an output the loss does not use gets None, not a tensor of zeros
        return (torch.from_numpy(out_color), torch.from_numpy(out_alpha)) + prefix_out

    @staticmethod
    def backward(ctx, v_color, v_alpha, *prefix_grads):
        width, height, tile_size, tiles_x, tiles_y = ctx.grid
        c, n, d = ctx.shape
        bins, m2d, con, col, op, trans, last, bg = ctx.arrays
        v_col_np = _np(v_color) if v_color is not None else np.zeros((c, height, width, d), np.float32)
        v_alpha_np = _np(v_alpha[..., 0]) if v_alpha is not None else np.zeros((c, height, width), np.float32)
        slots = np.empty((bins.flat_ids.shape[0], 6 + d), dtype=np.float32)  # written for non-frozen pairs
        with numba_threads(*ctx.threads):
            kernels.rasterize_bwd(
                bins.offsets, bins.flat_ids, m2d, con, col, op, bins.rows, width, height, tiles_x,
                trans, last, v_col_np, v_alpha_np, slots, bins.slot_of, n, ctx.frozen, bg,
            )  # fmt: skip
        grads = (np.empty((c, n, 2), np.float32), np.empty((c, n, 3), np.float32), np.empty((c, n), np.float32))
        grads += (np.empty((c, n, d), np.float32),)
        with numba_threads(ctx.threads[0], GAUSSIAN_CHUNK):
            kernels.reduce_slots(bins.isect_start, slots, *grads, ctx.frozen)
        dt = ctx.dtypes
        v_means2d, v_conics, v_opacities, v_colors = (
            torch.from_numpy(a).to(t) for a, t in zip(grads, (dt[0], dt[1], dt[3], dt[2]))
        )
        return v_means2d, v_conics, v_colors, v_opacities, None, None, None, None, None, None, None


class CpuRenderer(TileRasterizer):
    """Fast tile-based CPU renderer (numba, multi-threaded over tiles, float32, hand-written backward).

    This class renders the frozen prefix of ``rasterize_with_prefix`` with a second ``composite`` call whatever
    ``config.one_pass_prefix`` says; :func:`build_renderer` (how the registry builds ``cpu``) returns the
    one-pass :class:`OnePassPrefixCpuRenderer` when it is set.
    """

    def __init__(self, config: CpuRendererConfig | None = None) -> None:
        self.config = config or CpuRendererConfig()
        if self.config.num_threads is not None and self.config.num_threads <= 0:
            raise RenderInputError(f"num_threads {self.config.num_threads} must be positive, or None for all cores")
        if self.config.chunk_size <= 0:
            raise RenderInputError(f"chunk_size {self.config.chunk_size} must be a positive number of tiles")
        self.tile_size = kernels.TILE

    def blends_backgrounds(self, splats: Splats) -> bool:
        """The kernels blend constant float32 backgrounds themselves (in the compositing pass, with the alpha
        gradient that implies), so the renders need no torch pass over their pixels for it; a background that
        needs a gradient, or float64 work, is left to :func:`~gaussedit.render.core.finish_render`."""
        bg = splats.backgrounds
        # (not the grad mode: the core decides before compositing, which may run under no_grad for a prefix)
        return bg is not None and not bg.requires_grad and splats.colors.dtype == torch.float32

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
        frozen_rows: int = 0,
    ) -> Projection:
        """Fused numba projection; the torch one when camera gradients are wanted (the fused one has none).

        ``frozen_rows``: the first K Gaussians need no gradients; the fused backward skips them (zeros).
        """
        _check_cpu(means)
        if torch.is_grad_enabled() and (viewmats.requires_grad or Ks.requires_grad):
            logger.debug("camera gradients requested: projecting with the torch reference code")
            return super().project(
                means, quats, scales, opacities, viewmats, Ks, width, height,
                eps2d=eps2d, near_plane=near_plane, far_plane=far_plane,
            )  # fmt: skip
        return project_gaussians_fused(
            means, quats, scales, opacities, viewmats, Ks, width, height,
            eps2d=eps2d, near_plane=near_plane, far_plane=far_plane, threads=self._threads,
            frozen_rows=frozen_rows,
        )  # fmt: skip

    def composite(self, splats: Splats) -> tuple[Tensor, Tensor]:
        return self._composite(splats, None)[0]

    def composite_one_pass(
        self, splats: Splats, prefix: Splats
    ) -> tuple[tuple[Tensor, Tensor], tuple[Tensor, Tensor]]:
        """:meth:`composite_with_prefix` in one pass per tile: ``prefix`` (the first ``K = splats.frozen_rows``
        Gaussians, with colours of its own) is rendered from ``splats``'s tile lists, less the other Gaussians,
        and shares their alphas (:func:`gaussedit_cpu.kernels.rasterize_fwd_prefix`); bit for bit the two
        ``composite`` calls. Used as ``composite_with_prefix`` when the config's ``one_pass_prefix`` is set."""
        k = splats.frozen_rows
        c, n = splats.opacities.shape
        same_grid = (prefix.width, prefix.height, prefix.tiles_x, prefix.tiles_y) == (
            splats.width, splats.height, splats.tiles_x, splats.tiles_y
        )  # fmt: skip
        if not 0 < k <= n or prefix.opacities.shape != (c, k) or not same_grid:
            return super().composite_with_prefix(splats, prefix)
        with torch.no_grad():
            prefix_colors = prefix.colors.to(torch.float32)
        main, prefix_out = self._composite(splats, prefix_colors, _background_array(self, prefix))
        return main, prefix_out

    def composite_mask_weights(self, splats: Splats, masks: Tensor) -> Tensor:
        """(C, N, 2) float64 weights inside and outside ``masks`` from one forward-only pass per tile
        (:func:`gaussedit_cpu.kernels.mask_weight_slots`: the compositing's own weights, no colours, no backward)."""
        bins = self._bin(splats)
        proj = splats.projection
        c, n = splats.opacities.shape
        slots = np.empty((bins.flat_ids.shape[0], 2), dtype=np.float32)
        weights = np.empty((c * n, 2), dtype=np.float64)
        with numba_threads(*self._threads):
            kernels.mask_weight_slots(
                bins.offsets, bins.flat_ids, _np(proj.means2d).reshape(c * n, 2), _np(proj.conics).reshape(c * n, 3),
                _np(splats.opacities).reshape(c * n), bins.rows, splats.width, splats.height, splats.tiles_x,
                _np(masks), bins.slot_of, slots,
            )  # fmt: skip
        with numba_threads(self._threads[0], GAUSSIAN_CHUNK):
            kernels.reduce_weight_slots(bins.isect_start, slots, weights)
        return torch.from_numpy(weights).reshape(c, n, 2)

    def _bin(self, splats: Splats) -> kernels.TileBins:
        """The tile lists of ``splats`` (:func:`gaussedit_cpu.kernels.bin_tiles`), checked against the kernels'
        int32 indexing."""
        proj = splats.projection
        _check_cpu(proj.means2d)
        c, n = splats.opacities.shape
        if c * n >= MAX_PAIRS:
            raise RenderInputError(
                f"{c} cameras x {n} Gaussians is too many for the cpu renderer (limit {MAX_PAIRS}); render fewer "
                "cameras per call"
            )
        c_n = c * n
        with numba_threads(*self._threads):
            bins = kernels.bin_tiles(
                _np(proj.means2d), proj.radii.contiguous().numpy(), _np(proj.depths),
                _np(proj.conics).reshape(c_n, 3), _np(splats.opacities).reshape(c_n), splats.tiles_x, splats.tiles_y,
            )  # fmt: skip
        offsets = bins.offsets
        if offsets[-1] >= MAX_PAIRS or (offsets.size > 1 and np.diff(offsets).max() >= kernels.MAX_TILE_LIST):
            raise RenderInputError(
                f"more tile intersections than the cpu renderer indexes exactly (at most {kernels.MAX_TILE_LIST} per "
                f"tile, {MAX_PAIRS} in all); render fewer cameras per call or use the 'torch' renderer"
            )
        return bins

    def _composite(self, splats: Splats, prefix_colors: Tensor | None, prefix_backgrounds: np.ndarray | None = None):
        bins = self._bin(splats)
        proj = splats.projection
        grid = (splats.width, splats.height, splats.tile_size, splats.tiles_x, splats.tiles_y)
        outs = RasterizeToPixels.apply(
            proj.means2d, proj.conics, splats.colors, splats.opacities, bins, grid, self._threads,
            getattr(splats, "frozen_rows", 0), prefix_colors, _background_array(self, splats), prefix_backgrounds,
        )
        out_dtype = splats.colors.dtype  # float32 unless the caller works in float64
        main = (outs[0].to(out_dtype), outs[1].to(out_dtype))
        if prefix_colors is None:
            return main, None
        return main, (outs[2].to(out_dtype), outs[3].to(out_dtype))

    @property
    def _threads(self) -> tuple[int | None, int]:
        return self.config.num_threads, self.config.chunk_size


def _background_array(renderer: CpuRenderer, splats: Splats) -> np.ndarray | None:
    """``splats.backgrounds`` as the kernels take it, when ``renderer`` blends them (else None)."""
    if not renderer.blends_backgrounds(splats):
        return None
    return _np(splats.backgrounds).reshape(splats.num_cameras, -1)


def _check_cpu(t: Tensor) -> None:
    if t.device.type != "cpu":
        raise RenderInputError(f"the cpu renderer got tensors on {t.device}; move the scene to the CPU or use 'gsplat'")


class OnePassPrefixCpuRenderer(CpuRenderer):
    """:class:`CpuRenderer` whose ``composite_with_prefix`` is :meth:`CpuRenderer.composite_one_pass`."""

    composite_with_prefix = CpuRenderer.composite_one_pass


def build_renderer(config: CpuRendererConfig) -> CpuRenderer:
    """The renderer for a config (:class:`OnePassPrefixCpuRenderer` when ``one_pass_prefix`` is set)."""
    return (OnePassPrefixCpuRenderer if config.one_pass_prefix else CpuRenderer)(config)


SPEC = ComponentSpec(
    kind="renderer",
    description="fast multi-threaded CPU rasterizer (numba tiles, hand-written backward; gsplat 1.5 conventions)",
    config=CpuRendererConfig,
    build=lambda cfg, ctx: build_renderer(cfg),
)
