"""Numba kernels of the ``cpu`` renderer: tile binning, forward compositing, backward compositing, reduction.

All floating-point work is float32. Arrays are C-contiguous numpy views of torch tensors. Camera-Gaussian pairs
are flattened to ``C * N`` rows; a tile ``t = camera * T + ty * tiles_x + tx`` owns the 16x16 pixels starting
at ``(16 tx, 16 ty)`` (clipped to the image) and the Gaussians ``flat_ids[offsets[t]:offsets[t + 1]]``, front
to back (:func:`bin_tiles`: gsplat's binning, less the tiles whose pixel centres a Gaussian cannot reach).

Parallelism is over tiles (``prange``): a tile's pixels and its gradient slots (one per tile-Gaussian
intersection) belong to one thread, so there are no write races and no atomics; the slots are summed per
Gaussian afterwards (:func:`reduce_slots`, in parallel over Gaussians, each in list order). Within a tile the
loops run Gaussian-major: each Gaussian visits the rows of the tile its pixel box reaches (and, forward, that
still hold a compositing pixel; backward, whose pixels' last contribution is not in front of it), a row at a
time as one 16-lane value (:mod:`gaussedit_cpu.simd`: a zmm register on AVX-512). The per-Gaussian parts of
the exponent (``a dx^2``, ``b dx``) are computed once per tile; ``dy`` is one scalar per row. Per pixel the
Gaussians arrive in front-to-back order (forward) or back-to-front order (backward), so the arithmetic of every
pixel is gsplat's ``rasterize_to_pixels`` forward and backward: the skip rules (power < 0, alpha < 1/255), the
clamp (alpha <= 0.999) and the stop rule (T (1 - alpha) <= 1e-4) are applied per pixel as in gsplat. The
backward pass needs the colour behind each Gaussian only dotted with d loss / d colour, so it keeps that dot
product per pixel (one field, any channel count) instead of the colour.

``exp`` is :func:`fast_exp` (a branch-free polynomial within 1.1 ulp of the correctly rounded value, evaluated
with a short dependency chain: the compositing loops wait on it), because libm's ``expf`` does not vectorize;
the backward pass evaluates the same expression, so both passes make the same decisions for every pixel.

Same bits however the code was compiled: no kernel here (nor in :mod:`gaussedit_cpu.projection`) allows a
fast-math flag: no reassociation, no contraction into FMA left to the compiler, no ``nsz``/``arcp``/``afn``.
Where a multiply-add is wanted it is written as an explicit :func:`gaussedit_cpu.simd.fma` (``llvm.fma``, one
IEEE rounding, the same bits on every target). The row values' operations are single IEEE instructions
(:mod:`gaussedit_cpu.simd`), the sums over a slot's rows run row after row, and its 16 lanes are added in one
fixed tree (:func:`gaussedit_cpu.simd.lane_sum`). The parallel loops have no cross-iteration reduction (a
tile, or a Gaussian in the projection and the reduction, belongs to one iteration), so neither the thread
count nor the schedule changes a result. This matters because numba compiles a called ``@njit`` function
twice: once on its own, and once more as a copy linked into each caller's LLVM module and optimised again with
it, and that copy is what the caller's cache entry holds. A process that compiles the kernels calls the
stand-alone version (the JIT resolves the ``linkonce_odr`` symbol to the first definition it loaded); a process
that loads ``rasterize_bwd`` from the cache runs the caller's copy. The gradient sums once allowed ``reassoc``
so that they vectorized, and the two LLVM optimisations of the same source chose different summation orders:
the means2d and conic gradients (hence the mean, quaternion and scale gradients) differed in the last bits
between a cold-cache and a warm-cache process. (The CPU target is not the cause: numba's cache index is keyed
by the host CPU name and features, so a cache is only ever loaded on the kind of CPU that wrote it.)
tests/e2e/test_numba_cache_determinism.py compares the bytes of an edit run with an empty cache and with a warm
one; tests/render/test_render_exact.py compares the kernels' outputs with a numpy evaluation of the same
operations one at a time, bit for bit.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from gaussedit_cpu import simd
from gaussedit_cpu.threads import GAUSSIAN_CHUNK, chunk_size

F32 = np.float32
ZERO = F32(0.0)
HALF = F32(0.5)
ONE = F32(1.0)
TWO = F32(2.0)
ALPHA_MIN = F32(1.0 / 255.0)
ALPHA_MAX = F32(0.999)
T_STOP = F32(1e-4)
NEG_HALF = F32(-0.5)
LN_255 = F32(math.log(255.0))
LN_2 = F32(math.log(2.0))
LOG_BOUND_ERR = F32(4e-5)
LOG2E = F32(1.4426950408889634)
NEG_LN2_HI = F32(-0.693359375)  # ln 2 = LN2_HI + LN2_LO, LN2_HI with few mantissa bits (Cody-Waite)
NEG_LN2_LO = F32(2.12194440e-4)
EXP_SHIFT = F32(1.5 * 2**23)  # x + EXP_SHIFT rounds x to an integer held in the low mantissa bits
EXP_Q0, EXP_Q1, EXP_Q2 = F32(5.0000001201e-1), F32(1.6666665459e-1), F32(4.1665795894e-2)
EXP_Q3, EXP_Q4, EXP_Q5 = F32(8.3334519073e-3), F32(1.3981999507e-3), F32(1.9875691500e-4)
POWER_MAX = F32(24.0)
"""The exponent's clamp before ``exp``. Lanes far from a Gaussian's centre have powers up to thousands; their
exp(-power) and opacity exp(-power) would be subnormal (or near it), and every IEEE operation with a subnormal
result or operand costs a microcode assist on x86 (about 100 cycles: it made the compositing loops 1.8x slower
on real scenes). Any lane with power > 24 has alpha = opacity exp(-power) < opacity 3.8e-11, below the 1/255
threshold for every opacity below 1e8 (valid ones are at most 1), so it is skipped with or without the clamp:
the renders and gradients keep their bits (tests/render/test_render_exact.py evaluates without it)."""
EXP_LO = F32(-87.0)
EXP_HI = F32(88.0)
TILE = 16
"""Tile edge in pixels."""
TILE_BITS = 4  # TILE == 1 << TILE_BITS
MAX_TILE_LIST = 1 << 24
"""Longest tile list the kernels handle: positions inside a list are kept exactly in float32 lane state."""
WIDTH = simd.WIDTH
"""Lanes of a row value: one tile row."""
LANES = TILE * TILE
"""Pixels of a tile: 16 rows of 16 lanes."""
SPAN_REL = F32(1.002)  # the pixel boxes use a slightly enlarged ellipse: they only need to be supersets
SPAN_ABS = F32(0.002)
SPAN_PAD = F32(0.01)
BOX_LIMIT = F32(2**24)
INV_TILE = F32(1.0 / TILE)
BIN_CHUNKS = 8
"""Fixed chunks of each camera's depth order that the binning counts and fills in parallel."""


@njit(cache=True, inline="always")
def _tile_rect(mx, my, rx, ry, tiles_x, tiles_y):
    """Half-open tile rectangle (x0, y0, x1, y1) of a Gaussian (gsplat's ``isect_tiles`` rule, float32: the
    division by the tile size is a multiplication by its exact inverse)."""
    fx = mx * INV_TILE
    fy = my * INV_TILE
    frx = F32(rx) * INV_TILE
    fry = F32(ry) * INV_TILE
    tx = F32(tiles_x)
    ty = F32(tiles_y)
    # clamped as floats (exact: integral values), then converted
    x0 = int(min(max(simd.floor(fx - frx), ZERO), tx))
    y0 = int(min(max(simd.floor(fy - fry), ZERO), ty))
    x1 = int(min(max(simd.ceil(fx + frx), ZERO), tx))
    y1 = int(min(max(simd.ceil(fy + fry), ZERO), ty))
    return x0, y0, x1, y1


@njit(cache=True, inline="always")
def _log_bound(x):
    """An upper bound of ln(x) for a normal float32 x > 0, within 4e-5 of it: the exponent's multiple of ln 2
    plus 2 atanh((m - 1) / (m + 1)) of the mantissa m in [1, 2) to the s^7 term (whose remainder is below
    1.3e-5), plus the bound of the error. Cheap and branch free (libm's logf is most of the binning's time)."""
    bits = simd.float_bits(x)
    e = F32(((bits >> 23) & 255) - 127)
    m = simd.bits_float((bits & 0x7FFFFF) | 0x3F800000)
    s = (m - ONE) / (m + ONE)
    s2 = s * s
    ln_m = TWO * s * (ONE + s2 * (F32(1.0 / 3.0) + s2 * (F32(0.2) + s2 * F32(1.0 / 7.0))))
    return e * LN_2 + ln_m + LOG_BOUND_ERR


@njit(cache=True, inline="always")
def _pixel_box(mx, my, a, b, c, op):
    """Pixel range (x_lo, x_hi, y_lo, y_hi), inclusive, of the pixel centres a Gaussian can reach.

    The ellipse 0.5 d^T Q d <= ln(255 o), outside which alpha < 1/255, has half extents sqrt(2 lim Q^-1_xx)
    and sqrt(2 lim Q^-1_yy) with Q^-1 = [[c, -b], [-b, a]] / det(Q). The boxes only have to contain every pixel
    that passes gsplat's per-pixel test, so the bound is enlarged a little; degenerate conics get an unbounded
    box (clamped to +-2^24 pixels).
    """
    hx = BOX_LIMIT
    hy = BOX_LIMIT
    det = a * c - b * b
    if op > ZERO and det > ZERO and a > ZERO and c > ZERO:
        lim = (_log_bound(op) + LN_255) * SPAN_REL + SPAN_ABS
        k = TWO * max(lim, ZERO) / det
        hx = min(math.sqrt(k * c) + SPAN_PAD, BOX_LIMIT)
        hy = min(math.sqrt(k * a) + SPAN_PAD, BOX_LIMIT)
    mx = min(max(mx, -BOX_LIMIT), BOX_LIMIT)
    my = min(max(my, -BOX_LIMIT), BOX_LIMIT)
    # pixel j's centre j + 0.5 within hx of mx
    return (
        -int(simd.floor(hx + HALF - mx)), int(simd.floor(mx + hx - HALF)),
        -int(simd.floor(hy + HALF - my)), int(simd.floor(my + hy - HALF)),
    )  # fmt: skip


@njit(cache=True, nogil=True)
def sortable_depth_keys(depths):
    """uint32 keys whose unsigned order is the float order of float32 depths (sign-flip trick)."""
    bits = depths.view(np.uint32)
    keys = np.empty(depths.shape[0], dtype=np.uint32)
    for i in range(depths.shape[0]):
        b = bits[i]
        keys[i] = b ^ np.uint32(0xFFFFFFFF) if b >> np.uint32(31) else b | np.uint32(0x80000000)
    return keys


@njit(cache=True, nogil=True)
def stable_argsort_u32(keys, index):
    """Permutation of ``index`` sorting ``keys[index]`` ascending, stable (LSD radix sort, 4 x 8 bits)."""
    k_src = np.empty(index.shape[0], dtype=np.uint32)
    for j in range(index.shape[0]):
        k_src[j] = keys[index[j]]
    return _radix_sort(k_src, index.copy())


@njit(cache=True, nogil=True)
def _radix_sort(k_src, src):
    """``src`` reordered so that ``k_src`` is ascending, stable (LSD radix sort of the uint32 keys, 4 x 8 bits;
    the keys travel with the values, the four digit histograms come from one pass, and a digit that every key
    shares is skipped). Both arrays are used as scratch."""
    n = src.shape[0]
    dst = np.empty_like(src)
    k_dst = np.empty_like(k_src)
    hist = np.zeros((4, 256), dtype=np.int64)
    for j in range(n):
        k = k_src[j]
        hist[0, k & np.uint32(255)] += 1
        hist[1, (k >> np.uint32(8)) & np.uint32(255)] += 1
        hist[2, (k >> np.uint32(16)) & np.uint32(255)] += 1
        hist[3, k >> np.uint32(24)] += 1
    cursor = np.empty(256, dtype=np.int64)
    for digit in range(4):
        if hist[digit].max() == n:  # every key shares this byte: nothing to do
            continue
        total = 0
        for b in range(256):
            cursor[b] = total
            total += hist[digit, b]
        shift = np.uint32(8 * digit)
        for j in range(n):
            k = k_src[j]
            d = (k >> shift) & np.uint32(255)
            pos = cursor[d]
            dst[pos] = src[j]
            k_dst[pos] = k
            cursor[d] = pos + 1
        src, dst = dst, src
        k_src, k_dst = k_dst, k_src
    return src


@njit(parallel=True, cache=True)
def _tile_rects(means2d, radii, tiles_x, tiles_y, rects, conics, opacities, boxes, prune):
    """Tile rectangles of all camera-Gaussian pairs (empty for culled ones), in parallel over Gaussians.

    With ``prune``, also the pixel boxes (:func:`_pixel_box`, into ``boxes``) from the flattened (C * N) conics
    and opacities, and each rectangle is cut to the tiles whose pixel centres its box reaches (a Gaussian that
    reaches no pixel of a tile changes nothing there).
    """
    n_cams = radii.shape[0]
    n = radii.shape[1]
    for g in prange(n):
        for cam in range(n_cams):
            i = cam * n + g
            x0, y0, x1, y1 = 0, 0, 0, 0
            rx = radii[cam, g, 0]
            ry = radii[cam, g, 1]
            if rx > 0 or ry > 0:
                mx = means2d[cam, g, 0]
                my = means2d[cam, g, 1]
                x0, y0, x1, y1 = _tile_rect(mx, my, rx, ry, tiles_x, tiles_y)
                if prune:
                    bx0, bx1, by0, by1 = _pixel_box(mx, my, conics[i, 0], conics[i, 1], conics[i, 2], opacities[i])
                    boxes[i, 0] = bx0
                    boxes[i, 1] = bx1
                    boxes[i, 2] = by0
                    boxes[i, 3] = by1
                    x0 = max(x0, bx0 >> TILE_BITS)  # floor division by the tile size
                    x1 = min(x1, (bx1 >> TILE_BITS) + 1)
                    y0 = max(y0, by0 >> TILE_BITS)
                    y1 = min(y1, (by1 >> TILE_BITS) + 1)
                if x1 <= x0 or y1 <= y0:
                    x0, y0, x1, y1 = 0, 0, 0, 0
            rects[i, 0] = x0
            rects[i, 1] = y0
            rects[i, 2] = x1
            rects[i, 3] = y1


@njit(cache=True, nogil=True)
def _camera_order(rects, depths, cam, isect_start, area_start, order):
    """Camera ``cam``'s part of :func:`_depth_orders`: its pairs' ``isect_start`` (from ``area_start``) and its
    listed pairs, front to back, into ``order`` (a slice of the right length)."""
    n = depths.shape[1]
    lo = cam * n
    bits = depths[cam].view(np.uint32)
    keys = np.empty(order.shape[0], dtype=np.uint32)
    ids = np.empty(order.shape[0], dtype=np.int32)
    total = area_start
    k = 0
    for g in range(n):
        i = lo + g
        isect_start[i] = total
        area = (rects[i, 2] - rects[i, 0]) * (rects[i, 3] - rects[i, 1])
        total += area
        if area > 0:
            b = bits[g]  # uint32 keys in the float order of the depths (the sign-flip trick)
            keys[k] = b ^ np.uint32(0xFFFFFFFF) if b >> np.uint32(31) else b | np.uint32(0x80000000)
            ids[k] = i
            k += 1
    order[:] = _radix_sort(keys, ids)


@njit(parallel=True, cache=True)
def _depth_orders(rects, depths):
    """The pairs with a non-empty rectangle, each camera's front to back (stable radix sort: ties by index).

    Returns:
        order (M',) int32 flat ids, camera after camera; their rectangles in that order (M', 4); cam_start
        (C + 1,): camera c's pairs are ``order[cam_start[c]:cam_start[c + 1]]``; isect_start (C * N + 1,):
        the intersections of the pairs before i (their rectangles' areas).
    """
    n_cams, n = depths.shape
    isect_start = np.empty(n_cams * n + 1, dtype=np.int64)
    cam_start = np.zeros(n_cams + 1, dtype=np.int64)
    area_start = np.zeros(n_cams + 1, dtype=np.int64)
    for cam in range(n_cams):
        listed = 0
        areas = 0
        for i in range(cam * n, (cam + 1) * n):
            area = (rects[i, 2] - rects[i, 0]) * (rects[i, 3] - rects[i, 1])
            areas += area
            listed += 1 if area > 0 else 0
        cam_start[cam + 1] = cam_start[cam] + listed
        area_start[cam + 1] = area_start[cam] + areas
    order = np.empty(cam_start[n_cams], dtype=np.int32)
    for cam in prange(n_cams):  # the cameras are independent: the same lists for any thread count
        _camera_order(rects, depths, cam, isect_start, area_start[cam], order[cam_start[cam] : cam_start[cam + 1]])
    isect_start[n_cams * n] = area_start[n_cams]
    m = order.shape[0]
    sorted_rects = np.empty((m, 4), dtype=np.int32)
    for k in range(m):
        i = order[k]
        for j in range(4):
            sorted_rects[k, j] = rects[i, j]
    return order, sorted_rects, cam_start, isect_start


@njit(parallel=True, cache=True)
def _count_tiles(sorted_rects, cam_start, tiles_x, n_tiles, counts):
    """counts[cam, c, t] = the intersections with tile t of the pairs in chunk c of camera cam's depth order
    (``BIN_CHUNKS`` chunks of equal length: a fixed split, so that the lists do not depend on the threads)."""
    n_cams, n_chunks = counts.shape[0], counts.shape[1]
    for job in prange(n_cams * n_chunks):
        cam = job // n_chunks
        c = job - cam * n_chunks
        lo = cam_start[cam]
        size = (cam_start[cam + 1] - lo + n_chunks - 1) // n_chunks
        for t in range(n_tiles):
            counts[cam, c, t] = 0
        for k in range(lo + c * size, min(lo + (c + 1) * size, cam_start[cam + 1])):
            for ty in range(sorted_rects[k, 1], sorted_rects[k, 3]):
                for tx in range(sorted_rects[k, 0], sorted_rects[k, 2]):
                    counts[cam, c, ty * tiles_x + tx] += 1


@njit(cache=True, nogil=True)
def _tile_cursors(counts, offsets):
    """Tile list offsets (CSR, camera-major) and each chunk's first write position in each tile: the chunks'
    pairs follow each other in every tile list, so each list is in depth order."""
    n_cams, n_chunks, n_tiles = counts.shape
    cursor = np.empty((n_cams, n_chunks, n_tiles), dtype=np.int64)
    total = 0
    for cam in range(n_cams):
        for t in range(n_tiles):
            offsets[cam * n_tiles + t] = total
            for c in range(n_chunks):
                cursor[cam, c, t] = total
                total += counts[cam, c, t]
    offsets[n_cams * n_tiles] = total
    return cursor


@njit(parallel=True, cache=True)
def _fill_tiles(order, sorted_rects, cam_start, tiles_x, cursor, flat_ids, isect_start, slot_of, boxes, rows):
    """Write each chunk of each camera's depth order into the tile lists at the chunk's cursors (a counting
    sort by tile, in parallel over chunks), for each list position its slot (pair i's intersections get the
    slots ``isect_start[i] .. isect_start[i + 1] - 1`` in increasing order of position) and the mask of the
    tile's rows that the pair's pixel box reaches (``boxes``; all rows when ``boxes`` is empty)."""
    n_cams, n_chunks, _ = cursor.shape
    for job in prange(n_cams * n_chunks):
        cam = job // n_chunks
        c = job - cam * n_chunks
        lo = cam_start[cam]
        size = (cam_start[cam + 1] - lo + n_chunks - 1) // n_chunks
        for k in range(lo + c * size, min(lo + (c + 1) * size, cam_start[cam + 1])):
            i = order[k]
            p = isect_start[i]
            by0 = -(1 << 30)
            by1 = 1 << 30
            if boxes.shape[0]:
                by0 = boxes[i, 2]
                by1 = boxes[i, 3]
            for ty in range(sorted_rects[k, 1], sorted_rects[k, 3]):
                r_lo = max(by0 - ty * TILE, 0)
                r_hi = min(by1 - ty * TILE, TILE - 1)
                mask = ((2 << r_hi) - 1) ^ ((1 << r_lo) - 1)
                for tx in range(sorted_rects[k, 0], sorted_rects[k, 2]):
                    t = ty * tiles_x + tx
                    pos = cursor[cam, c, t]
                    flat_ids[pos] = i
                    slot_of[pos] = p
                    rows[pos] = mask
                    p += 1
                    cursor[cam, c, t] = pos + 1


class TileBins(NamedTuple):
    """Tile lists of :func:`bin_tiles` (CSR), with what the kernels need besides.

    Attributes:
        offsets: (C * T + 1,) int64; flat_ids: (M,) int32 indices into the flattened (C * N) pairs, each tile's
            list sorted by depth, ties by index.
        boxes: (C * N, 4) int32 pixel boxes (:func:`_pixel_box`) of the listed pairs.
        isect_start: (C * N + 1,) int64 and slot_of: (M,) int32: the gradient slot of each list position, so
            that pair i's slots are ``isect_start[i] .. isect_start[i + 1] - 1``, in increasing order of position
            (for :func:`rasterize_bwd` and :func:`reduce_slots`).
        rows: (M,) uint16: per list position, the rows of its tile that the pair's pixel box reaches (bit r: row
            r; every pixel centre outside them gets alpha < 1/255).
    """

    offsets: np.ndarray
    flat_ids: np.ndarray
    boxes: np.ndarray
    isect_start: np.ndarray
    slot_of: np.ndarray
    rows: np.ndarray


def _bin(means2d, radii, depths, tiles_x, tiles_y, conics, opacities, prune):
    n_cams, n = means2d.shape[:2]
    n_tiles = tiles_x * tiles_y
    rects = np.empty((n_cams * n, 4), dtype=np.int32)
    boxes = np.empty((n_cams * n if prune else 0, 4), dtype=np.int32)
    with chunk_size(GAUSSIAN_CHUNK):
        _tile_rects(means2d, radii, tiles_x, tiles_y, rects, conics, opacities, boxes, prune)
    with chunk_size(1):  # a camera at a time
        order, sorted_rects, cam_start, isect_start = _depth_orders(rects, depths)
    counts = np.empty((n_cams, BIN_CHUNKS, n_tiles), dtype=np.int64)
    offsets = np.empty(n_cams * n_tiles + 1, dtype=np.int64)
    with chunk_size(1):
        _count_tiles(sorted_rects, cam_start, tiles_x, n_tiles, counts)
        cursor = _tile_cursors(counts, offsets)
        flat_ids = np.empty(offsets[-1], dtype=np.int32)
        slot_of = np.empty(offsets[-1], dtype=np.int32)
        rows = np.empty(offsets[-1], dtype=np.uint16)
        _fill_tiles(order, sorted_rects, cam_start, tiles_x, cursor, flat_ids, isect_start, slot_of, boxes, rows)
    return TileBins(offsets, flat_ids, boxes, isect_start, slot_of, rows)


def bin_gaussians(means2d, radii, depths, tiles_x, tiles_y):
    """Depth-sorted per-tile lists (CSR) of the visible camera-Gaussian pairs: gsplat's binning exactly.

    Each camera's pairs are sorted front to back (stable radix sort), counted per tile and written into the
    tile lists in that order.

    Args:
        means2d: (C, N, 2) float32; radii: (C, N, 2) int32 (0 for culled); depths: (C, N) float32.
        tiles_x, tiles_y: tile grid (tiles of ``TILE`` pixels).

    Returns:
        offsets (C * T + 1,) int64 and flat_ids (M,) int32 indices into the flattened (C * N) pairs; each
        tile's list is sorted by depth, ties by Gaussian index (like a stable sort, and gsplat's radix sort).
    """
    none = np.zeros((0, 3), dtype=np.float32)
    bins = _bin(means2d, radii, depths, tiles_x, tiles_y, none, none[:, 0], False)
    return bins.offsets, bins.flat_ids


def bin_tiles(means2d, radii, depths, conics, opacities, tiles_x, tiles_y):
    """:func:`bin_gaussians` without the tiles a pair reaches no pixel centre of, plus the pixel boxes, each
    intersection's rows and gradient slot: the renderer's binning (gsplat's lists, less the pairs that change
    nothing there; in parallel where it pays, the same lists for any thread count).

    Args:
        means2d, radii, depths, tiles_x, tiles_y: as :func:`bin_gaussians`.
        conics: (C * N, 3) and opacities: (C * N,) float32, flattened.

    Returns:
        a :class:`TileBins`.
    """
    return _bin(means2d, radii, depths, tiles_x, tiles_y, conics, opacities, True)


@njit(cache=True, inline="always")
def fast_exp(x):
    """float32 exp(x), within 1.1 ulp on [-87, 88] (clamped outside), of a float32 scalar or of every lane of a row.

    Cody-Waite range reduction x = n ln2 + r (n rounded to nearest by adding 1.5 * 2^23, whose mantissa then
    holds n for 2^n), exp(r) = 1 + r + r^2 q(r) with Cephes' ``expf`` coefficients for the degree-5 q, evaluated
    in Estrin's scheme, and 2^n from exponent bits. Branch free (libm's ``expf`` does not vectorize), and short
    in latency: the compositing loops wait on this chain. Multiply-adds are explicit ``fma`` (one rounding,
    the same bits on every CPU; no contraction is left to the compiler). A lane of a row gives the bits of the
    scalar version.
    """
    x = min(max(x, EXP_LO), EXP_HI)
    t = simd.fma(x, LOG2E, EXP_SHIFT)
    n = t - EXP_SHIFT
    r = simd.fma(n, NEG_LN2_HI, x)
    r = simd.fma(n, NEG_LN2_LO, r)
    r2 = r * r
    q = simd.fma(r2, simd.fma(r, EXP_Q3, EXP_Q2), simd.fma(r, EXP_Q1, EXP_Q0))
    q = simd.fma(r2 * r2, simd.fma(r, EXP_Q5, EXP_Q4), q)
    return (simd.fma(r2, q, r) + ONE) * simd.pow2_from_shifted(t)



@njit(cache=True, inline="always")
def _tile_origin(t, tiles_x, n_tiles):
    """Camera index and pixel origin (x0, y0) of flat tile index t."""
    cam = t // n_tiles
    ty = (t - cam * n_tiles) // tiles_x
    tx = t - cam * n_tiles - ty * tiles_x
    return cam, tx * TILE, ty * TILE


@njit(cache=True, inline="always")
def _aligned_zeros(n):
    """n float32 zeros starting on a 64-byte boundary, so that every row of a tile state is one cache line."""
    buf = np.zeros(n + WIDTH, dtype=np.float32)
    skip = (-(buf.ctypes.data >> 2)) & (WIDTH - 1)
    return buf[skip : skip + n]


@njit(cache=True, inline="always")
def _row_y(y0, r):
    """Pixel-centre y of row r of the tile at y0 (the x centres of a row are ``simd.lane_index() + x0 + 0.5``)."""
    return F32(y0 + r) + HALF


@njit(cache=True, inline="always")
def _power(adx2, bdx, c, dy):
    """The Gaussian's exponent ``0.5 (a dx^2 + c dy^2) + b dx dy`` on a row (dy = my - row centre), from
    ``adx2 = a dx dx`` and ``bdx = b dx`` computed once per Gaussian and tile. Forward and backward use this."""
    return simd.fma(bdx, dy, HALF * (adx2 + c * dy * dy))


@njit(cache=True, inline="always")
def _alpha(adx2, bdx, c, op, dy):
    """(power, exp(-power), opacity exp(-power), alpha = min(0.999, opacity exp(-power))) of a row; the exp takes
    the power clamped at :data:`POWER_MAX` (the same alpha wherever it is used, no subnormal numbers elsewhere)."""
    power = _power(adx2, bdx, c, dy)
    vis = fast_exp(-min(power, POWER_MAX))
    m = op * vis
    return power, vis, m, min(ALPHA_MAX, m)


# Tile states: ONE flat float32 array per tile, fields of LANES values at constant offsets, each 16 rows of 16
# lanes, row-major (lane j of row r is pixel (x0 + j, y0 + r)). List positions are stored relative to the tile's
# first intersection, exact in float32 below 2^24.
FW_T, FW_LAST, FW_ACC = 0, LANES, 2 * LANES  # then channel k at FW_ACC + k * LANES
FW_FIELDS = 2
# backward: T (transmittance in front of the current Gaussian), LAST, T_final * d loss / d alpha, the colour
# behind dotted with d loss / d colour (sum_k B_k g_k), then d loss / d colour k at BW_G + k * LANES
BW_T, BW_LAST, BW_TFVA, BW_BG, BW_G = 0, LANES, 2 * LANES, 3 * LANES, 4 * LANES
BW_FIELDS = 4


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
def _fwd_update(st, q, bits, power, alpha, fi, c0, c1, c2, colors, g, rgb, track_last):
    """One row of one Gaussian composited into a tile state (fields FW_T, FW_LAST, FW_ACC); returns the row's
    pixels still compositing."""
    t_now = simd.load(st, FW_T + q)
    keep = ONE - alpha
    t_next = t_now * keep
    ok = simd.bits_mask(bits) & (power >= ZERO) & (alpha >= ALPHA_MIN)
    use = ok & (t_next > T_STOP)
    w = simd.where(use, alpha * t_now, ZERO)
    # T <- t_next where used, written as exact arithmetic (t_now * 1 is t_now) and a full-row store: a select of
    # the loaded row would become a masked store, and the next Gaussian's load of the row could not be
    # forwarded from it (a stall per row). LAST is only read at the end: a masked store.
    simd.store(st, FW_T + q, t_now * simd.where(use, keep, ONE))
    if track_last:
        simd.store_where(st, FW_LAST + q, use, fi)
    if rgb:
        simd.store(st, FW_ACC + q, simd.fma(w, c0, simd.load(st, FW_ACC + q)))
        simd.store(st, FW_ACC + LANES + q, simd.fma(w, c1, simd.load(st, FW_ACC + LANES + q)))
        simd.store(st, FW_ACC + 2 * LANES + q, simd.fma(w, c2, simd.load(st, FW_ACC + 2 * LANES + q)))
    else:
        for k in range(colors.shape[1]):
            acc = FW_ACC + k * LANES + q
            simd.store(st, acc, simd.fma(w, colors[g, k], simd.load(st, acc)))
    return bits & simd.mask_bits(use | ~ok)  # a pixel stops at the Gaussian that would take T to <= 1e-4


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
            r = simd.trailing_zeros(todo)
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
        todo = simd.mask_bits(row_last_v >= fi) & np.int64(row_masks[i])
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
                r = simd.trailing_zeros(todo)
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
            simd.store_lane_sums8(flat_slots, si * k_dims, l_mx, l_my, l_a, l_b, l_c, s_op, sums[4], sums[5])
            slots[si, 8] = simd.lane_sum(sums[6])
        else:
            slots[si, 0] = simd.lane_sum(l_mx)
            slots[si, 1] = simd.lane_sum(l_my)
            slots[si, 2] = simd.lane_sum(l_a)
            slots[si, 3] = simd.lane_sum(l_b)
            slots[si, 4] = simd.lane_sum(l_c)
            slots[si, 5] = simd.lane_sum(s_op)
            for k in range(n_dims):
                slots[si, 6 + k] = simd.lane_sum(simd.load(st, acc_col + k * WIDTH))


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
        r = simd.trailing_zeros(todo)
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
        r = simd.trailing_zeros(todo)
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
    lanes in a fixed order (:func:`simd.lane_sum`). Rows where every pixel's last contribution lies in front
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
