"""The ``cpu`` compositing kernels give, bit for bit, their specification evaluated one IEEE operation at a time.

A plain numpy float32 re-implementation of ``kernels.rasterize_fwd`` and ``kernels.rasterize_bwd`` (each
pixel's operations in the kernels' order, multiply-adds as single roundings, the gradient terms added row after
row and the 16 lanes of a slot summed in the kernels' fixed tree) must reproduce the kernels' outputs exactly. No
compiler may reassociate, contract or otherwise reorder float arithmetic in these kernels (a fast-math flag,
an ``fmuladd`` left to the backend, a different reduction order): any of those changes the last bits of some
pixel or slot and fails here, whatever the numba cache holds. tests/e2e/test_numba_cache_determinism.py checks
the other half of "same seed, same bytes": a kernel compiled in the process and one loaded from the cache.

The reference uses the kernels' binning (:func:`gaussedit_cpu.kernels.bin_tiles`, integer logic) and float64 for
the exact product inside a multiply-add (float32 products are exact in float64).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gaussedit_cpu import kernels
from gaussedit_cpu.projection import project_gaussians_fused
from gaussedit_cpu.threads import numba_threads
from render_helpers import random_scene

F = np.float32
TILE = kernels.TILE
NO_BG = {d: np.zeros((0, d), F) for d in range(1, 9)}  # the kernels' "no background"
ALPHA_MIN, ALPHA_MAX, T_STOP = kernels.ALPHA_MIN, kernels.ALPHA_MAX, kernels.T_STOP


def fma(a, b, c):
    """float32 a * b + c with one rounding (the float64 product of two float32 values is exact)."""
    return (np.float64(a) * np.float64(b) + np.float64(c)).astype(F)


def vmin(a, b):
    """numba's min(a, b): b if b < a else a."""
    return np.where(b < a, b, a).astype(F)


def vmax(a, b):
    return np.where(b > a, b, a).astype(F)


def fast_exp(x):
    x = vmin(vmax(np.asarray(x, F), kernels.EXP_LO), kernels.EXP_HI)
    t = fma(x, kernels.LOG2E, kernels.EXP_SHIFT)
    n = (t - kernels.EXP_SHIFT).astype(F)
    r = fma(n, kernels.NEG_LN2_HI, x)
    r = fma(n, kernels.NEG_LN2_LO, r)
    r2 = (r * r).astype(F)
    q = fma(r2, fma(r, kernels.EXP_Q3, kernels.EXP_Q2), fma(r, kernels.EXP_Q1, kernels.EXP_Q0))
    q = fma((r2 * r2).astype(F), fma(r, kernels.EXP_Q5, kernels.EXP_Q4), q)
    bits = (t.view(np.uint32) << np.uint32(23)) + np.uint32(127 << 23)
    return ((fma(r2, q, r) + F(1.0)).astype(F) * bits.view(F)).astype(F)


def lane_sum(v):
    s8 = v[:8] + v[8:]
    s4 = s8[:4] + s8[4:]
    s2 = s4[:2] + s4[2:]
    return F(s2[0] + s2[1])


def tile_rows(box, x0, y0):
    """The rows of the tile a Gaussian's pixel box reaches (the row masks of binning._fill_tiles)."""
    if box[1] < x0 or box[0] > x0 + TILE - 1:
        return []
    return list(range(max(box[2] - y0, 0), min(box[3] - y0, TILE - 1) + 1))


def alpha_row(mx, my, a, b, c, op, x0, y0, r):
    px = (np.arange(TILE, dtype=F) + F(x0)).astype(F) + F(0.5)
    dx = (mx - px).astype(F)
    adx = (a * dx).astype(F)
    adx2 = (adx * dx).astype(F)
    bdx = (b * dx).astype(F)
    dy = F(my - F(F(y0 + r) + F(0.5)))
    power = fma(bdx, dy, (F(0.5) * (adx2 + F(F(c * dy) * dy))).astype(F))
    vis = fast_exp(-power)
    m = (op * vis).astype(F)
    return {"dx": dx, "adx": adx, "bdx": bdx, "dy": dy, "power": power, "vis": vis, "m": m, "alpha": vmin(ALPHA_MAX, m)}


def reference(bins, m2d, con, col, op, width, height, tiles_x, v_color, v_alpha, n, frozen):
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    d = col.shape[1]
    c_cams = (bins.offsets.shape[0] - 1) // n_tiles
    out_color = np.zeros((c_cams, height, width, d), F)
    out_trans = np.zeros((c_cams, height, width), F)
    out_last = np.zeros((c_cams, height, width), np.int32)
    slots = {}
    for t in range(bins.offsets.shape[0] - 1):
        cam, rest = divmod(t, n_tiles)
        y0, x0 = (rest // tiles_x) * TILE, (rest % tiles_x) * TILE
        rows, cols = min(TILE, height - y0), min(TILE, width - x0)
        start, stop = int(bins.offsets[t]), int(bins.offsets[t + 1])
        ids = bins.flat_ids[start:stop]
        # forward
        T = np.ones((TILE, TILE), F)
        last = np.full((TILE, TILE), -1.0, F)
        acc = np.zeros((d, TILE, TILE), F)
        alive = np.zeros((TILE, TILE), bool)
        alive[:rows, :cols] = True
        for i, g in enumerate(ids):
            for r in tile_rows(bins.boxes[g], x0, y0):
                s = alpha_row(*m2d[g], *con[g], op[g], x0, y0, r)
                keep = (F(1.0) - s["alpha"]).astype(F)
                t_next = (T[r] * keep).astype(F)
                ok = alive[r] & (s["power"] >= 0) & (s["alpha"] >= ALPHA_MIN)
                use = ok & (t_next > T_STOP)
                w = np.where(use, (s["alpha"] * T[r]).astype(F), F(0.0)).astype(F)
                T[r] = np.where(use, t_next, T[r])
                last[r] = np.where(use, F(i), last[r])
                alive[r] &= use | ~ok
                for k in range(d):
                    acc[k, r] = fma(w, col[g, k], acc[k, r])
        ys, xs = slice(y0, y0 + rows), slice(x0, x0 + cols)
        out_trans[cam, ys, xs] = T[:rows, :cols]
        out_last[cam, ys, xs] = np.where(last[:rows, :cols] >= 0, start + last[:rows, :cols].astype(np.int64), -1)
        out_color[cam, ys, xs] = np.moveaxis(acc[:, :rows, :cols], 0, -1)
        # backward
        last_b = np.full((TILE, TILE), -1.0, F)
        last_b[:rows, :cols] = last[:rows, :cols]
        row_last = last_b.max(axis=1)
        tb = np.zeros((TILE, TILE), F)
        tb[:rows, :cols] = T[:rows, :cols]
        tfva = np.zeros((TILE, TILE), F)
        tfva[:rows, :cols] = (T[:rows, :cols] * v_alpha[cam, ys, xs]).astype(F)
        gk = np.zeros((d, TILE, TILE), F)
        gk[:, :rows, :cols] = np.moveaxis(v_color[cam, ys, xs], -1, 0)
        bg = np.zeros((TILE, TILE), F)
        live = [i for i, g in enumerate(ids) if g - cam * n >= frozen]
        if not live:
            continue
        for i in range(len(ids) - 1, live[0] - 1, -1):
            g = ids[i]
            grad = g - cam * n >= frozen
            fi = F(i)
            sums = [np.zeros(TILE, F) for _ in range(4 + d)]  # s0, s1, s2, s_op, colours
            todo = [r for r in tile_rows(bins.boxes[g], x0, y0) if row_last[r] >= fi]
            for r in todo:
                s = alpha_row(*m2d[g], *con[g], op[g], x0, y0, r)
                ok = (fi <= last_b[r]) & (s["power"] >= 0) & (s["alpha"] >= ALPHA_MIN)
                ra = (F(1.0) / (F(1.0) - s["alpha"]).astype(F)).astype(F)
                t_now = (tb[r] * ra).astype(F)
                tb[r] = np.where(ok, t_now, tb[r])
                fac = np.where(ok, (s["alpha"] * t_now).astype(F), F(0.0)).astype(F)
                cg = (col[g, 0] * gk[0, r]).astype(F)
                for k in range(1, d):
                    cg = fma(col[g, k], gk[k, r], cg)
                if grad:
                    for k in range(d):
                        sums[4 + k] = fma(fac, gk[k, r], sums[4 + k])
                old_bg = bg[r].copy()
                bg[r] = fma(fac, cg, old_bg)
                if not grad:
                    continue
                v_al = fma(t_now, cg, (ra * (tfva[r] - old_bg).astype(F)).astype(F))
                v_al = np.where(ok & (s["m"] <= ALPHA_MAX), v_al, F(0.0)).astype(F)
                v_s = (s["m"] * v_al).astype(F)
                sums[0] = (sums[0] + v_s).astype(F)
                sums[1] = fma(v_s, s["dy"], sums[1])
                sums[2] = fma(v_s, F(s["dy"] * s["dy"]), sums[2])
                sums[3] = fma(s["vis"], v_al, sums[3])
            if not grad:
                continue
            s = alpha_row(*m2d[g], *con[g], op[g], x0, y0, 0)  # dx, adx, bdx do not depend on the row
            b, c = con[g, 1], con[g, 2]
            lanes = [
                -fma(s["adx"], sums[0], (b * sums[1]).astype(F)),
                -fma(s["bdx"], sums[0], (c * sums[1]).astype(F)),
                ((s["dx"] * s["dx"]).astype(F) * (sums[0] * F(-0.5)).astype(F)).astype(F),
                -(s["dx"] * sums[1]).astype(F),
                (sums[2] * F(-0.5)).astype(F),
                sums[3],
            ] + sums[4:]
            slots[start + i] = np.array([lane_sum(v.astype(F)) for v in lanes], F)
    return out_color, out_trans, out_last, slots


def _setup(d, n_cams, seed, n=130):
    scene = random_scene(n, seed=seed, width=40, height=27, n_cams=n_cams)
    scene.scales[::5] *= 3
    scene.opacities[::3] = 0.995  # opaque ones: some pixels stop (T <= 1e-4) and some alphas clamp at 0.999
    scene.scales[::3] *= 2
    proj = project_gaussians_fused(
        scene.means, scene.quats, scene.scales, scene.opacities, scene.viewmats, scene.Ks, 40, 27,
        eps2d=0.3, near_plane=0.01, far_plane=1e10,
    )  # fmt: skip
    c = n_cams
    rng = np.random.default_rng(seed)
    m2d = proj.means2d.detach().numpy().reshape(c * n, 2).copy()
    con = proj.conics.detach().numpy().reshape(c * n, 3).copy()
    op = np.ascontiguousarray(np.broadcast_to(scene.opacities.numpy(), (c, n)).reshape(c * n))
    col = rng.random((c * n, d)).astype(F)
    bins = kernels.bin_tiles(
        proj.means2d.detach().numpy(), proj.radii.numpy(), proj.depths.detach().numpy(), con, op, 3, 2
    )
    v_color = rng.standard_normal((c, 27, 40, d)).astype(F)
    v_alpha = rng.standard_normal((c, 27, 40)).astype(F)
    return bins, m2d, con, col, op, v_color, v_alpha, n


@pytest.mark.parametrize("d, n_cams, frozen", [(3, 1, 0), (3, 2, 40), (2, 1, 0), (4, 2, 70)])
def test_kernels_are_their_specification_bit_for_bit(d, n_cams, frozen):
    bins, m2d, con, col, op, v_color, v_alpha, n = _setup(d, n_cams, seed=d + n_cams)
    assert bins.flat_ids.shape[0] > 100
    out_color = np.empty((n_cams, 27, 40, d), F)
    out_trans = np.empty((n_cams, 27, 40), F)
    out_last = np.empty((n_cams, 27, 40), np.int32)
    slots = np.full((bins.flat_ids.shape[0], 6 + d), np.nan, F)
    with numba_threads(1, 1):
        kernels.rasterize_fwd(bins.offsets, bins.flat_ids, m2d, con, col, op, bins.rows, 40, 27, 3,
                              out_color, out_trans, out_last, np.empty_like(out_trans), NO_BG[d])  # fmt: skip
        kernels.rasterize_bwd(bins.offsets, bins.flat_ids, m2d, con, col, op, bins.rows, 40, 27, 3,
                              out_trans, out_last, v_color, v_alpha, slots, bins.slot_of, n, frozen,
                              NO_BG[d])  # fmt: skip
    ref_color, ref_trans, ref_last, ref_slots = reference(
        bins, m2d, con, col, op, 40, 27, 3, v_color, v_alpha, n, frozen
    )
    assert np.array_equal(out_last, ref_last)
    assert np.array_equal(out_trans.view(np.uint32), ref_trans.view(np.uint32))
    assert np.array_equal(out_color.view(np.uint32), ref_color.view(np.uint32))
    assert (out_trans < 1).mean() > 0.5 and (ref_trans < 1e-3).any()  # covered, some pixels stopped
    written = sorted(ref_slots)
    assert len(written) > 50
    got = slots[bins.slot_of[written]]
    want = np.stack([ref_slots[i] for i in written])
    assert np.abs(want).max() > 0
    # zero slots compare equal whatever their sign: the reduction adds them to +0
    assert np.array_equal(got == 0, want == 0)
    nonzero = want != 0
    assert np.array_equal(got[nonzero].view(np.uint32), want[nonzero].view(np.uint32))


def test_fast_exp_is_its_specification():
    from numba import njit

    @njit
    def apply(x, out):
        for i in range(x.shape[0]):
            out[i] = kernels.fast_exp(x[i])

    x = np.concatenate([np.linspace(-90.0, 90.0, 200_001, dtype=F), -np.abs(np.random.default_rng(0).standard_normal(
        50_000).astype(F)) * 8])  # fmt: skip
    out = np.empty_like(x)
    apply(x, out)
    assert np.array_equal(out.view(np.uint32), fast_exp(x).view(np.uint32))
    assert torch.isfinite(torch.from_numpy(out)).all()


@pytest.mark.parametrize("d, n_cams, frozen", [(3, 2, 40), (4, 1, 0)])
def test_backgrounds_blended_in_the_kernels_are_the_blend_afterwards_bit_for_bit(d, n_cams, frozen):
    """With backgrounds the forward writes colour + background (1 - alpha) (finish_render's float32 operations)
    and the backward's alpha gradient takes the blend's part: -sum_k background_k v_color_k, channels in order."""
    bins, m2d, con, col, op, v_color, v_alpha, n = _setup(d, n_cams, seed=7 + d)
    bg = np.random.default_rng(5).uniform(-0.5, 1.5, (n_cams, d)).astype(F)
    shape = (n_cams, 27, 40)
    out = [np.empty(shape + (d,), F), np.empty(shape, F), np.empty(shape, np.int32), np.empty(shape, F)]
    slots = np.full((bins.flat_ids.shape[0], 6 + d), np.nan, F)
    with numba_threads(1, 1):
        kernels.rasterize_fwd(bins.offsets, bins.flat_ids, m2d, con, col, op, bins.rows, 40, 27, 3, *out, bg)
        kernels.rasterize_bwd(bins.offsets, bins.flat_ids, m2d, con, col, op, bins.rows, 40, 27, 3,
                              out[1], out[2], v_color, v_alpha, slots, bins.slot_of, n, frozen, bg)  # fmt: skip
    dot = v_color[..., 0] * bg[:, None, None, 0]
    for k in range(1, d):
        dot = (dot + v_color[..., k] * bg[:, None, None, k]).astype(F)
    ref_color, ref_trans, _, ref_slots = reference(
        bins, m2d, con, col, op, 40, 27, 3, v_color, (v_alpha - dot).astype(F), n, frozen
    )
    alpha = (F(1) - ref_trans).astype(F)
    blended = (ref_color + (bg[:, None, None, :] * (F(1) - alpha)[..., None]).astype(F)).astype(F)
    assert np.array_equal(out[0].view(np.uint32), blended.view(np.uint32))
    assert np.array_equal(out[3].view(np.uint32), alpha.view(np.uint32))
    written = sorted(ref_slots)
    got, want = slots[bins.slot_of[written]], np.stack([ref_slots[i] for i in written])
    nonzero = want != 0
    assert np.array_equal(got == 0, want == 0) and nonzero.any()
    assert np.array_equal(got[nonzero].view(np.uint32), want[nonzero].view(np.uint32))
