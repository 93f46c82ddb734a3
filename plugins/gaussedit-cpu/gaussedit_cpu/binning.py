"""Tile binning of the ``cpu`` renderer: tile rectangles cut to the pixel boxes a Gaussian can reach, each camera's
depth order (stable radix sort), and the depth-sorted tile lists (CSR) with each intersection's rows and gradient
slot. See :mod:`gaussedit_cpu.kernels`."""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from gaussedit_cpu import simd
from gaussedit_cpu.threads import GAUSSIAN_CHUNK, chunk_size
from gaussedit_cpu.tile_math import (
    F32,
    HALF,
    ONE,
    TILE,
    TILE_BITS,
    TWO,
    ZERO,
)

LN_255 = F32(math.log(255.0))
LN_2 = F32(math.log(2.0))
LOG_BOUND_ERR = F32(4e-5)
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
