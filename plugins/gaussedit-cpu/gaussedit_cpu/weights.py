"""Per-Gaussian blending weights over pixel masks: the forward pass's weights ``w = alpha T``, summed inside and
outside a mask per Gaussian, with no colours, no backward and no autograd (the ``mask_weights`` renderer
capability, :meth:`gaussedit.render.core.TileRasterizer.mask_weights`). See :mod:`gaussedit_cpu.kernels`.

Every pixel sees the Gaussians, alphas and transmittance of :func:`gaussedit_cpu.forward.rasterize_fwd` (the same
row step, :func:`gaussedit_cpu.forward.transmit_row`), so the weights are the ones that render's colours are
blended with. One slot per tile-Gaussian intersection (as the backward's gradient slots: no races, no atomics),
each the fixed-order sum of its rows' lanes, then summed per Gaussian in list order: the same bits for any
thread count.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from gaussedit_cpu import simd, simd_lanes
from gaussedit_cpu.forward import transmit_row
from gaussedit_cpu.tile_math import (
    F32,
    HALF,
    LANES,
    ONE,
    TILE,
    WIDTH,
    ZERO,
    _aligned_zeros,
    _alpha,
    _row_y,
    _tile_origin,
)

# Tile state: transmittance, mask and 1 - mask, LANES values each (16 rows of 16 lanes, row-major).
MW_T, MW_IN, MW_OUT = 0, LANES, 2 * LANES
MW_FIELDS = 3


@njit(parallel=True, cache=True)
def mask_weight_slots(offsets, flat_ids, means2d, conics, opacities, row_masks, width, height, tiles_x, masks,
                      slot_of, slots):  # fmt: skip
    """Front-to-back pass over every 16x16 tile that sums each intersection's weights inside and outside a mask.

    Args:
        offsets, flat_ids, row_masks, slot_of: tile lists from :func:`gaussedit_cpu.kernels.bin_tiles`.
        means2d: (C * N, 2) float32; conics: (C * N, 3) float32 (a, b, c); opacities: (C * N,) float32.
        width, height, tiles_x: image size and tiles per row.
        masks: (C, H, W) float32 in [0, 1], one per camera.
        slots: (M, 2) float32, written: per intersection, at row ``slot_of[i]`` for list position i, the sum over
            its tile's pixels of ``w m`` and of ``w (1 - m)``.
    """
    for t in prange(offsets.shape[0] - 1):
        if offsets[t + 1] > offsets[t]:
            _weights_tile(t, offsets, flat_ids, means2d, conics, opacities, row_masks, width, height, tiles_x, masks,
                          slot_of, slots)  # fmt: skip


@njit(cache=True, inline="always")
def _weights_tile(t, offsets, flat_ids, means2d, conics, opacities, row_masks, width, height, tiles_x, masks,
                  slot_of, slots):  # fmt: skip
    """Tile t of :func:`mask_weight_slots`."""
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    cam, x0, y0 = _tile_origin(t, tiles_x, n_tiles)
    rows = min(TILE, height - y0)
    cols = min(TILE, width - x0)
    st = _aligned_zeros(MW_FIELDS * LANES)  # pixels outside the image: mask 0 and 1 - mask 0 (never composited)
    alive = np.zeros(TILE, dtype=np.int64)
    for p in range(LANES):
        st[MW_T + p] = ONE
    for r in range(rows):
        alive[r] = (1 << cols) - 1
        for j in range(cols):
            m = masks[cam, y0 + r, x0 + j]
            st[MW_IN + r * WIDTH + j] = m
            st[MW_OUT + r * WIDTH + j] = ONE - m
    rows_on = (1 << rows) - 1
    px = simd.lane_index() + F32(x0) + HALF
    stop = offsets[t + 1]
    for i in range(offsets[t], stop):
        si = slot_of[i]
        todo = rows_on & np.int64(row_masks[i])
        if todo == 0:
            slots[si, 0] = ZERO
            slots[si, 1] = ZERO
            continue
        g = flat_ids[i]
        a = conics[g, 0]
        b = conics[g, 1]
        c = conics[g, 2]
        op = opacities[g]
        my = means2d[g, 1]
        dx = means2d[g, 0] - px
        adx2 = a * dx * dx
        bdx = b * dx
        w_in = simd.splat(ZERO)
        w_out = simd.splat(ZERO)
        while todo != 0:
            r = simd_lanes.trailing_zeros(todo)
            todo &= todo - 1
            power, _, _, alpha = _alpha(adx2, bdx, c, op, my - _row_y(y0, r))
            q = r * WIDTH
            w, _, bits = transmit_row(st, MW_T + q, alive[r], power, alpha)
            w_in = simd.fma(w, simd.load(st, MW_IN + q), w_in)
            w_out = simd.fma(w, simd.load(st, MW_OUT + q), w_out)
            alive[r] = bits
            if bits == 0:
                rows_on &= ~(1 << r)
        slots[si, 0] = simd_lanes.lane_sum(w_in)
        slots[si, 1] = simd_lanes.lane_sum(w_out)


@njit(parallel=True, cache=True)
def reduce_weight_slots(isect_start, slots, weights):
    """Per pair p, the sum of its slots ``isect_start[p] .. isect_start[p + 1] - 1`` in list order, in float64.

    Shape:
        isect_start: (C * N + 1,) int64; slots: (M, 2) float32; weights: (C * N, 2) float64, written.
    """
    for p in prange(weights.shape[0]):
        s_in = 0.0
        s_out = 0.0
        for k in range(isect_start[p], isect_start[p + 1]):
            s_in += np.float64(slots[k, 0])
            s_out += np.float64(slots[k, 1])
        weights[p, 0] = s_in
        weights[p, 1] = s_out
