"""Forward compositing of the ``cpu`` renderer: every 16x16 tile front to back, a tile row as one 16-lane value,
optionally with the frozen prefix's render in the same pass and the backgrounds blended. See
:mod:`gaussedit_cpu.kernels`."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from gaussedit_cpu import simd, simd_lanes
from gaussedit_cpu.tile_math import (
    ALPHA_MIN,
    F32,
    HALF,
    LANES,
    ONE,
    T_STOP,
    TILE,
    WIDTH,
    ZERO,
    _aligned_zeros,
    _alpha,
    _row_y,
    _tile_origin,
)

# Tile states: ONE flat float32 array per tile, fields of LANES values at constant offsets, each 16 rows of 16
# lanes, row-major (lane j of row r is pixel (x0 + j, y0 + r)). List positions are stored relative to the tile's
# first intersection, exact in float32 below 2^24.
FW_T, FW_LAST, FW_ACC = 0, LANES, 2 * LANES  # then channel k at FW_ACC + k * LANES
FW_FIELDS = 2


@njit(parallel=True, cache=True)
def rasterize_fwd(
    offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
    out_color, out_trans, out_last, out_alpha, backgrounds,
):  # fmt: skip
    """Front-to-back compositing of every 16x16 tile (gsplat's forward rules), over a background or none.

    Each Gaussian updates the rows of the tile its box reaches that still hold an unsaturated pixel, a row at a
    time as one 16-lane value (:mod:`gaussedit_cpu.simd`); per pixel the arithmetic and the skip/stop rules are
    gsplat's. A bit mask per row marks the pixels still compositing, one per tile the rows; the tile stops when
    none is left.

    Args:
        offsets, flat_ids: tile lists from :func:`bin_gaussians`.
        means2d: (C * N, 2) float32; conics: (C * N, 3) float32 (a, b, c); colors: (C * N, D) float32;
            opacities: (C * N,) float32; row_masks: (M,) uint16 row masks per list position (:class:`TileBins`).
        width, height, tiles_x: image size and tiles per row.
        out_color: (C, H, W, D) float32, written: sum of c alpha T, plus ``background (1 - alpha)`` when
            ``backgrounds`` has rows (the float32 operations of :func:`gaussedit.render.core.finish_render`'s
            blend, so the same bits as blending afterwards).
        out_trans: (C, H, W) float32, written: final transmittance.
        out_last: (C, H, W) int32, written: list position (into flat_ids) of the last contributing Gaussian,
            or -1.
        out_alpha: (C, H, W) float32, written: 1 - final transmittance.
        backgrounds: (C, D) float32 background colour per camera, or (0, D): none.
    """
    none = np.zeros((0, 1), dtype=np.float32)
    for t in prange(offsets.shape[0] - 1):
        _fwd_tile(
            t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
            out_color, out_trans, out_last, out_alpha, 1, 0, none, out_color, out_alpha, False, backgrounds, none,
        )  # fmt: skip


@njit(parallel=True, cache=True)
def rasterize_fwd_prefix(
    offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
    out_color, out_trans, out_last, out_alpha, n_per_cam, prefix, p_colors, p_color, p_alpha, backgrounds,
    p_backgrounds,
):  # fmt: skip
    """:func:`rasterize_fwd`, and in the same pass the render of the first ``prefix`` Gaussians of each camera
    alone with their own colours (the edit engine's context render of the untouched Gaussians).

    The prefix's tile lists are the full lists less the other Gaussians, in the same order, so each of its
    pixels sees the Gaussians, alphas and arithmetic of a separate :func:`rasterize_fwd` of the prefix: the
    same bits. A prefix Gaussian's alphas are computed once for both renders.

    Args:
        offsets ... out_alpha: as :func:`rasterize_fwd`.
        n_per_cam, prefix: Gaussians per camera (N) and the prefix K (camera-local index below K).
        p_colors: (C * K, D') float32 colours of the prefix; p_color (C, H, W, D') and p_alpha (C, H, W)
            float32, written: its render and alpha.
        backgrounds, p_backgrounds: (C, D) and (C, D') float32 backgrounds of the two renders, or no rows: none.
    """
    for t in prange(offsets.shape[0] - 1):
        _fwd_tile(
            t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
            out_color, out_trans, out_last, out_alpha, n_per_cam, prefix, p_colors, p_color, p_alpha, True,
            backgrounds, p_backgrounds,
        )  # fmt: skip


@njit(cache=True, inline="always")
def transmit_row(st, q, bits, power, alpha):
    """One row of one Gaussian through the transmittance row ``st[q : q + 16]`` (gsplat's skip and stop rules):
    returns its blending weights ``alpha T`` (0 where skipped or stopped), the lanes it was used on, and the
    row's pixels still compositing (``bits``, one bit per lane)."""
    t_now = simd.load(st, q)
    keep = ONE - alpha
    t_next = t_now * keep
    ok = simd_lanes.bits_mask(bits) & (power >= ZERO) & (alpha >= ALPHA_MIN)
    use = ok & (t_next > T_STOP)
    w = simd.where(use, alpha * t_now, ZERO)
    # T <- t_next where used, written as exact arithmetic (t_now * 1 is t_now) and a full-row store: a select of
    # the loaded row would become a masked store, and the next Gaussian's load of the row could not be
    # forwarded from it (a stall per row).
    simd.store(st, q, t_now * simd.where(use, keep, ONE))
    return w, use, bits & simd_lanes.mask_bits(use | ~ok)  # a pixel stops at the Gaussian taking T to <= 1e-4


@njit(cache=True, inline="always")
def _fwd_update(st, q, bits, power, alpha, fi, c0, c1, c2, colors, g, rgb, track_last):
    """One row of one Gaussian composited into a tile state (fields FW_T, FW_LAST, FW_ACC); returns the row's
    pixels still compositing."""
    w, use, bits = transmit_row(st, FW_T + q, bits, power, alpha)
    if track_last:  # LAST is only read at the end: a masked store
        simd.store_where(st, FW_LAST + q, use, fi)
    if rgb:
        simd.store(st, FW_ACC + q, simd.fma(w, c0, simd.load(st, FW_ACC + q)))
        simd.store(st, FW_ACC + LANES + q, simd.fma(w, c1, simd.load(st, FW_ACC + LANES + q)))
        simd.store(st, FW_ACC + 2 * LANES + q, simd.fma(w, c2, simd.load(st, FW_ACC + 2 * LANES + q)))
    else:
        for k in range(colors.shape[1]):
            acc = FW_ACC + k * LANES + q
            simd.store(st, acc, simd.fma(w, colors[g, k], simd.load(st, acc)))
    return bits


@njit(cache=True, inline="always")
def _fwd_state(rows, cols, n_dims):
    """A tile's forward state (T = 1, LAST = -1, colours 0), the per-row masks of compositing pixels, and the
    mask of rows that have one."""
    st = _aligned_zeros((FW_FIELDS + n_dims) * LANES)
    for p in range(LANES):
        st[FW_T + p] = ONE
        st[FW_LAST + p] = -ONE
    alive = np.zeros(TILE, dtype=np.int64)  # per row: bit j set while pixel j still composites
    for r in range(rows):
        alive[r] = (1 << cols) - 1
    return st, alive, (1 << rows) - 1


@njit(cache=True, inline="always")
def _fwd_tile(
    t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
    out_color, out_trans, out_last, out_alpha, n_per_cam, prefix, p_colors, p_color, p_alpha, with_prefix,
    backgrounds, p_backgrounds,
):  # fmt: skip
    """Tile t of :func:`rasterize_fwd` (and, ``with_prefix``, of the prefix render of :func:`rasterize_fwd_prefix`)."""
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    n_dims = colors.shape[1]
    rgb = n_dims == 3
    p_dims = p_colors.shape[1]
    p_rgb = p_dims == 3
    cam, x0, y0 = _tile_origin(t, tiles_x, n_tiles)
    rows = min(TILE, height - y0)
    cols = min(TILE, width - x0)
    st, alive, rows_on = _fwd_state(rows, cols, n_dims)
    p_st, p_alive, p_rows_on = _fwd_state(rows if with_prefix else 0, cols, p_dims if with_prefix else 0)
    cam_lo = cam * n_per_cam
    px = simd.lane_index() + F32(x0) + HALF
    start = offsets[t]
    for i in range(start, offsets[t + 1]):
        g = flat_ids[i]
        in_prefix = with_prefix and g - cam_lo < prefix
        todo = (rows_on | (p_rows_on if in_prefix else 0)) & np.int64(row_masks[i])
        if todo == 0:
            if rows_on == 0 and p_rows_on == 0:
                break
            continue
        mx = means2d[g, 0]
        my = means2d[g, 1]
        a = conics[g, 0]
        b = conics[g, 1]
        c = conics[g, 2]
        op = opacities[g]
        fi = F32(i - start)
        c0 = colors[g, 0]
        c1 = colors[g, 1] if n_dims > 1 else ZERO
        c2 = colors[g, 2] if n_dims > 2 else ZERO
        pg = cam * prefix + g - cam_lo  # the Gaussian's row in the prefix's colours
        dx = mx - px
        adx2 = a * dx * dx
        bdx = b * dx
        while todo != 0:
            r = simd_lanes.trailing_zeros(todo)
            todo &= todo - 1
            power, _, _, alpha = _alpha(adx2, bdx, c, op, my - _row_y(y0, r))
            q = r * WIDTH
            if (rows_on >> r) & 1:
                bits = _fwd_update(st, q, alive[r], power, alpha, fi, c0, c1, c2, colors, g, rgb, True)
                alive[r] = bits
                if bits == 0:
                    rows_on &= ~(1 << r)
            if in_prefix and (p_rows_on >> r) & 1:
                bits = _fwd_update(
                    p_st, q, p_alive[r], power, alpha, fi, p_colors[pg, 0], p_colors[pg, 1] if p_dims > 1 else ZERO,
                    p_colors[pg, 2] if p_dims > 2 else ZERO, p_colors, pg, p_rgb, False,
                )  # fmt: skip
                p_alive[r] = bits
                if bits == 0:
                    p_rows_on &= ~(1 << r)
    blend = backgrounds.shape[0] > 0
    p_blend = p_backgrounds.shape[0] > 0
    for r in range(rows):
        for j in range(cols):
            p = r * WIDTH + j
            out_trans[cam, y0 + r, x0 + j] = st[FW_T + p]
            alpha = ONE - st[FW_T + p]
            out_alpha[cam, y0 + r, x0 + j] = alpha
            rel = st[FW_LAST + p]
            out_last[cam, y0 + r, x0 + j] = np.int32(start + int(rel)) if rel >= ZERO else np.int32(-1)
            for k in range(n_dims):
                v = st[FW_ACC + k * LANES + p]
                out_color[cam, y0 + r, x0 + j, k] = v + backgrounds[cam, k] * (ONE - alpha) if blend else v
            if with_prefix:
                alpha = ONE - p_st[FW_T + p]
                p_alpha[cam, y0 + r, x0 + j] = alpha
                for k in range(p_dims):
                    v = p_st[FW_ACC + k * LANES + p]
                    p_color[cam, y0 + r, x0 + j, k] = v + p_backgrounds[cam, k] * (ONE - alpha) if p_blend else v
