"""Backward compositing of the ``cpu`` renderer (back to front, one gradient slot per tile-Gaussian intersection)
and the reduction of the slots per Gaussian. See :mod:`gaussedit_cpu.kernels`."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from gaussedit_cpu import simd, simd_lanes
from gaussedit_cpu.tile_math import (
    ALPHA_MAX,
    ALPHA_MIN,
    F32,
    HALF,
    LANES,
    NEG_HALF,
    ONE,
    TILE,
    WIDTH,
    ZERO,
    _aligned_zeros,
    _alpha,
    _row_y,
    _tile_origin,
)

# backward: T (transmittance in front of the current Gaussian), LAST, T_final * d loss / d alpha, the colour
# behind dotted with d loss / d colour (sum_k B_k g_k), then d loss / d colour k at BW_G + k * LANES
BW_T, BW_LAST, BW_TFVA, BW_BG, BW_G = 0, LANES, 2 * LANES, 3 * LANES, 4 * LANES
BW_FIELDS = 4


@njit(cache=True, inline="always")
def _pass_a(st, q, fi, dy, adx2, bdx, c, op):
    """Pass A of one row: the forward's exact arithmetic (so that both passes take the same decisions) and the
    transmittance in front of the Gaussian, which becomes the row's T.

    Returns:
        (vis, m, ok, ra, t_now, fac): exp(-power), opacity * vis, the pixels it contributed to, 1 / (1 - alpha),
        the transmittance in front of it and its weight alpha T (0 where not ok).
    """
    power, vis, m, alpha = _alpha(adx2, bdx, c, op, dy)
    ok = (fi <= simd.load(st, BW_LAST + q)) & (power >= ZERO) & (alpha >= ALPHA_MIN)
    ra = ONE / (ONE - alpha)
    t_old = simd.load(st, BW_T + q)
    t_now = t_old * ra
    # T <- t_now where ok, as a full-row store of exact arithmetic (t_old * 1 is t_old): a select of the loaded
    # row would become a masked store that the next Gaussian's load of the row cannot forward from
    simd.store(st, BW_T + q, t_old * simd.where(ok, ra, ONE))
    return vis, m, ok, ra, t_now, simd.where(ok, alpha * t_now, ZERO)


@njit(cache=True, inline="always")
def _colour_dot(st, q, colors, g):
    """sum_k c_k g_k over the channels: the Gaussian's colour dotted with a row's d loss / d colour."""
    cg = colors[g, 0] * simd.load(st, BW_G + q)
    for k in range(1, colors.shape[1]):
        cg = simd.fma(colors[g, k], simd.load(st, BW_G + k * LANES + q), cg)
    return cg


@njit(cache=True, inline="always")
def _bwd_tile(
    t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
    trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds, rgb,
):  # fmt: skip
    """The backward pass of tile t (see :func:`rasterize_bwd`); ``rgb`` selects the three-channel code."""
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    n_dims = colors.shape[1]
    k_dims = slots.shape[1]
    flat_slots = slots.reshape(slots.shape[0] * k_dims)
    start = offsets[t]
    stop = offsets[t + 1]
    cam, x0, y0 = _tile_origin(t, tiles_x, n_tiles)
    cam_lo = cam * n_per_cam
    first = start  # the frontmost Gaussian of the list that needs gradients: nothing in front of it matters
    while first < stop and flat_ids[first] - cam_lo < frozen:
        first += 1
    if first == stop:
        return
    rows = min(TILE, height - y0)
    cols = min(TILE, width - x0)
    st = _aligned_zeros((BW_FIELDS + n_dims) * LANES + n_dims * WIDTH)
    acc_col = (BW_FIELDS + n_dims) * LANES  # per-channel colour-gradient sums of one Gaussian (not rgb)
    row_last = _aligned_zeros(WIDTH)  # per row: its pixels' latest last contribution
    for p in range(LANES):
        st[BW_LAST + p] = -ONE
    for r in range(TILE):
        row_last[r] = -ONE
    max_last = -1
    blend = backgrounds.shape[0] > 0
    for r in range(rows):
        for j in range(cols):
            p = r * WIDTH + j
            last = last_ids[cam, y0 + r, x0 + j]
            rel = F32(last - start) if last >= 0 else -ONE
            st[BW_LAST + p] = rel
            row_last[r] = max(row_last[r], rel)
            max_last = max(max_last, int(last))
            st[BW_T + p] = trans_final[cam, y0 + r, x0 + j]
            v_al = v_alpha[cam, y0 + r, x0 + j]
            if blend:  # colour + (1 - alpha) background: d colour / d alpha = -background
                dot = v_color[cam, y0 + r, x0 + j, 0] * backgrounds[cam, 0]
                for k in range(1, n_dims):
                    dot = dot + v_color[cam, y0 + r, x0 + j, k] * backgrounds[cam, k]
                v_al = v_al - dot
            st[BW_TFVA + p] = trans_final[cam, y0 + r, x0 + j] * v_al
            for k in range(n_dims):
                st[BW_G + k * LANES + p] = v_color[cam, y0 + r, x0 + j, k]
    for i in range(max(max_last + 1, start), stop):  # behind every pixel's last contribution
        if flat_ids[i] - cam_lo >= frozen:
            for k in range(k_dims):
                slots[slot_of[i], k] = ZERO
    row_last_v = simd.load(row_last, 0)
    px = simd.lane_index() + F32(x0) + HALF
    for i in range(min(stop - 1, max_last), first - 1, -1):
        g = flat_ids[i]
        grad = g - cam_lo >= frozen
        fi = F32(i - start)
        # rows with a pixel whose last contribution is this Gaussian or one behind it
        todo = simd_lanes.mask_bits(row_last_v >= fi) & np.int64(row_masks[i])
        if todo == 0:
            if grad:
                for k in range(k_dims):
                    slots[slot_of[i], k] = ZERO
            continue
        mx = means2d[g, 0]
        my = means2d[g, 1]
        a = conics[g, 0]
        b = conics[g, 1]
        c = conics[g, 2]
        op = opacities[g]
        dx = mx - px
        adx = a * dx
        adx2 = adx * dx
        bdx = b * dx
        if not grad:  # frozen: only the transmittance and the colour behind, for the Gaussians in front
            while todo != 0:
                r = simd_lanes.trailing_zeros(todo)
                todo &= todo - 1
                q = r * WIDTH
                fac = _pass_a(st, q, fi, my - _row_y(y0, r), adx2, bdx, c, op)[5]
                simd.store(st, BW_BG + q, simd.fma(fac, _colour_dot(st, q, colors, g), simd.load(st, BW_BG + q)))
            continue
        if rgb:
            sums = _grad_rows_rgb(st, todo, fi, y0, my, adx2, bdx, c, op, colors, g)
        else:
            for k in range(n_dims):
                simd.store(st, acc_col + k * WIDTH, simd.splat(ZERO))
            sums = _grad_rows(st, todo, fi, y0, my, adx2, bdx, c, op, colors, g, acc_col)
        s0, s1, s2, s_op = sums[0], sums[1], sums[2], sums[3]
        # per lane, d loss / d (mean x, mean y, conic a, b, c) is -(a dx s0 + b s1), -(b dx s0 + c s1),
        # -dx^2 s0 / 2, -dx s1, -s2 / 2, with s0 the row sum of opacity vis d loss / d alpha (= -d loss / d sigma)
        # and s1, s2 that times dy and dy^2 (dy is the same for the 16 lanes of a row)
        l_mx = -simd.fma(adx, s0, b * s1)
        l_my = -simd.fma(bdx, s0, c * s1)
        l_a = (dx * dx) * (s0 * NEG_HALF)
        l_b = -(dx * s1)
        l_c = s2 * NEG_HALF
        si = slot_of[i]
        if rgb:
            simd_lanes.store_lane_sums8(flat_slots, si * k_dims, l_mx, l_my, l_a, l_b, l_c, s_op, sums[4], sums[5])
            slots[si, 8] = simd_lanes.lane_sum(sums[6])
        else:
            slots[si, 0] = simd_lanes.lane_sum(l_mx)
            slots[si, 1] = simd_lanes.lane_sum(l_my)
            slots[si, 2] = simd_lanes.lane_sum(l_a)
            slots[si, 3] = simd_lanes.lane_sum(l_b)
            slots[si, 4] = simd_lanes.lane_sum(l_c)
            slots[si, 5] = simd_lanes.lane_sum(s_op)
            for k in range(n_dims):
                slots[si, 6 + k] = simd_lanes.lane_sum(simd.load(st, acc_col + k * WIDTH))


@njit(cache=True, inline="always")
def _grad_terms(st, q, vis, m, ok, ra, t_now, fac, cg):
    """A row's d loss / d alpha times opacity * vis (v_s), and d loss / d alpha masked to the pixels whose alpha
    depends on the Gaussian's parameters (v_al), from the colour behind (updated here) and the row's gradients.

    d loss / d alpha = T_final / (1 - alpha) d loss / d alpha_out + T c.g - (B.g) / (1 - alpha), with B the
    colour behind, c.g = ``cg`` and B.g the row's BW_BG field.
    """
    bg = simd.load(st, BW_BG + q)
    simd.store(st, BW_BG + q, simd.fma(fac, cg, bg))
    v_al = simd.fma(t_now, cg, ra * (simd.load(st, BW_TFVA + q) - bg))
    v_al = simd.where(ok & (m <= ALPHA_MAX), v_al, ZERO)  # alpha clamped at 0.999: no gradient
    return m * v_al, v_al


@njit(cache=True, inline="always")
def _grad_rows_rgb(st, todo, fi, y0, my, adx2, bdx, c, op, colors, g):
    """Pass A and the gradient terms of the rows in ``todo`` for three channels, added row after row (per lane,
    rows in increasing order): returns the lane sums (s0, s1, s2, s_op, colour 0, 1, 2) of
    opacity vis d loss / d alpha, times dy and dy^2, vis d loss / d alpha and alpha T d loss / d colour."""
    c0 = colors[g, 0]
    c1 = colors[g, 1]
    c2 = colors[g, 2]
    s0 = s1 = s2 = s_op = s_c0 = s_c1 = s_c2 = simd.splat(ZERO)
    while todo != 0:
        r = simd_lanes.trailing_zeros(todo)
        todo &= todo - 1
        q = r * WIDTH
        dy = my - _row_y(y0, r)
        vis, m, ok, ra, t_now, fac = _pass_a(st, q, fi, dy, adx2, bdx, c, op)
        g0 = simd.load(st, BW_G + q)
        g1 = simd.load(st, BW_G + LANES + q)
        g2 = simd.load(st, BW_G + 2 * LANES + q)
        s_c0 = simd.fma(fac, g0, s_c0)
        s_c1 = simd.fma(fac, g1, s_c1)
        s_c2 = simd.fma(fac, g2, s_c2)
        v_s, v_al = _grad_terms(st, q, vis, m, ok, ra, t_now, fac, simd.fma(c2, g2, simd.fma(c1, g1, c0 * g0)))
        s0 = s0 + v_s
        s1 = simd.fma(v_s, dy, s1)
        s2 = simd.fma(v_s, dy * dy, s2)
        s_op = simd.fma(vis, v_al, s_op)
    return s0, s1, s2, s_op, s_c0, s_c1, s_c2


@njit(cache=True, inline="always")
def _grad_rows(st, todo, fi, y0, my, adx2, bdx, c, op, colors, g, acc_col):
    """:func:`_grad_rows_rgb` for any number of channels: the colour sums are added to the rows of ``st`` at
    ``acc_col`` (one per channel); returns (s0, s1, s2, s_op)."""
    s0 = s1 = s2 = s_op = simd.splat(ZERO)
    while todo != 0:
        r = simd_lanes.trailing_zeros(todo)
        todo &= todo - 1
        q = r * WIDTH
        dy = my - _row_y(y0, r)
        vis, m, ok, ra, t_now, fac = _pass_a(st, q, fi, dy, adx2, bdx, c, op)
        for k in range(colors.shape[1]):
            ak = acc_col + k * WIDTH
            simd.store(st, ak, simd.fma(fac, simd.load(st, BW_G + k * LANES + q), simd.load(st, ak)))
        v_s, v_al = _grad_terms(st, q, vis, m, ok, ra, t_now, fac, _colour_dot(st, q, colors, g))
        s0 = s0 + v_s
        s1 = simd.fma(v_s, dy, s1)
        s2 = simd.fma(v_s, dy * dy, s2)
        s_op = simd.fma(vis, v_al, s_op)
    return s0, s1, s2, s_op


@njit(cache=True)
def _bwd_sums_rgb(
    t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
    trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds,
):  # fmt: skip
    """The backward pass and gradient sums of tile t for three channels (see :func:`rasterize_bwd`)."""
    _bwd_tile(
        t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
        trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds, True,
    )  # fmt: skip


@njit(cache=True)
def _bwd_sums(
    t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
    trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds,
):  # fmt: skip
    """:func:`_bwd_sums_rgb` for any number of channels."""
    _bwd_tile(
        t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
        trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds, False,
    )  # fmt: skip


@njit(parallel=True, cache=True)
def rasterize_bwd(
    offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
    trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds,
):  # fmt: skip
    """Back-to-front gradient of :func:`rasterize_fwd`, one gradient slot per tile-Gaussian intersection.

    Per pixel this is gsplat's backward: the transmittance is recovered by dividing by (1 - alpha) and the
    colour behind each Gaussian is accumulated on the way (here only its dot product with d loss / d colour,
    which is all the gradient needs). Pass A (alphas, skip decisions, transmittance) is the forward's
    arithmetic. The gradient terms are added row after row as 16-lane values and each slot is the sum of the
    lanes in a fixed order (:func:`simd_lanes.lane_sum`). Rows where every pixel's last contribution lies in front
    of the Gaussian are skipped.

    Frozen rows: a Gaussian whose camera-local index ``flat id - camera * n_per_cam`` is below ``frozen`` needs
    no gradient. It still updates the transmittance and the colour behind (so the other Gaussians' gradients
    are those of ``frozen = 0``, bit for bit), but computes no gradient terms and its slots are left unwritten;
    each tile stops at its frontmost Gaussian that needs gradients, and a tile of frozen Gaussians only is
    skipped.

    Args:
        offsets ... tiles_x: as :func:`rasterize_fwd`.
        trans_final: (C, H, W) float32 and last_ids: (C, H, W) int32 from the forward pass.
        v_color: (C, H, W, D) float32 gradient of the composited colours.
        v_alpha: (C, H, W) float32 gradient of the alphas (1 - final transmittance).
        slots: (M, 6 + D) float32, written for the Gaussians that need gradients: d loss / d (mean x, mean y,
            conic a, b, c, opacity, colour...) of each intersection (zero where a Gaussian reaches no pixel), at
            row ``slot_of[i]`` for list position i (:class:`TileBins`: each pair's slots are contiguous).
        n_per_cam, frozen: Gaussians per camera (N) and the frozen prefix K of each camera's N.
        backgrounds: the forward's (C, D) backgrounds, or (0, D): the alpha gradient of each pixel then also
            takes the blend's part, ``-sum_k background_k d loss / d colour_k`` (channels added in order).
    """
    rgb = colors.shape[1] == 3
    for t in prange(offsets.shape[0] - 1):
        if offsets[t + 1] == offsets[t]:
            continue
        if rgb:
            _bwd_sums_rgb(
                t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
                trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds,
            )  # fmt: skip
        else:
            _bwd_sums(
                t, offsets, flat_ids, means2d, conics, colors, opacities, row_masks, width, height, tiles_x,
                trans_final, last_ids, v_color, v_alpha, slots, slot_of, n_per_cam, frozen, backgrounds,
            )  # fmt: skip


@njit(parallel=True, cache=True)
def reduce_slots(isect_start, slots, v_means2d, v_conics, v_opacities, v_colors, frozen=0):
    """Per pair i, the sum of its slots ``isect_start[i] .. isect_start[i + 1] - 1`` in increasing order (those of
    its intersections in list order, :class:`TileBins`), in parallel over Gaussians (the same bits for any thread
    count), split into the four gradients. Frozen pairs (camera-local index below ``frozen``) and pairs without
    intersections get zeros.

    Shape:
        isect_start: (C * N + 1,) int64; slots: (M, 6 + D) float32. Written: v_means2d (C, N, 2), v_conics
        (C, N, 3), v_opacities (C, N), v_colors (C, N, D) float32.
    """
    n_cams, n = v_opacities.shape
    n_dims = slots.shape[1] - 6
    rgb = n_dims == 3
    for g in prange(n):
        for cam in range(n_cams):
            i = cam * n + g
            s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = ZERO
            if not rgb:
                for k in range(n_dims):
                    v_colors[cam, g, k] = ZERO
            if g >= frozen:
                for p in range(isect_start[i], isect_start[i + 1]):
                    s0 += slots[p, 0]
                    s1 += slots[p, 1]
                    s2 += slots[p, 2]
                    s3 += slots[p, 3]
                    s4 += slots[p, 4]
                    s5 += slots[p, 5]
                    if rgb:
                        s6 += slots[p, 6]
                        s7 += slots[p, 7]
                        s8 += slots[p, 8]
                    else:
                        for k in range(n_dims):
                            v_colors[cam, g, k] += slots[p, 6 + k]
            v_means2d[cam, g, 0] = s0
            v_means2d[cam, g, 1] = s1
            v_conics[cam, g, 0] = s2
            v_conics[cam, g, 1] = s3
            v_conics[cam, g, 2] = s4
            v_opacities[cam, g] = s5
            if rgb:
                v_colors[cam, g, 0] = s6
                v_colors[cam, g, 1] = s7
                v_colors[cam, g, 2] = s8
