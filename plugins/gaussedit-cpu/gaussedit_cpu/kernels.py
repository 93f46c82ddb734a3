"""Numba kernels of the ``cpu`` renderer: tile binning, forward compositing, backward compositing, reduction.

All floating-point work is float32. Arrays are C-contiguous numpy views of torch tensors. Camera-Gaussian pairs
are flattened to ``C * N`` rows; a tile ``t = camera * T + ty * tiles_x + tx`` owns the 16x16 pixels starting
at ``(16 tx, 16 ty)`` (clipped to the image) and the Gaussians ``flat_ids[offsets[t]:offsets[t + 1]]``, front
to back.

Parallelism is over tiles (``prange``): a tile's pixels and its gradient slots (one per tile-Gaussian
intersection) belong to one thread, so there are no write races and no atomics; the slots are summed per
Gaussian afterwards (:func:`reduce_slots`). Within a tile the loops run Gaussian-major: each Gaussian visits
only the rows and 8-column halves its alpha >= 1/255 ellipse can reach, as one contiguous run of lanes with
branch-free arithmetic that LLVM vectorizes (8 float32 lanes). Per pixel the Gaussians still arrive in
front-to-back order (forward) or back-to-front order (backward), so the arithmetic of every pixel is exactly
gsplat's ``rasterize_to_pixels`` forward and backward: the skip rules (power < 0, alpha < 1/255), the clamp
(alpha <= 0.999) and the stop rule (T (1 - alpha) <= 1e-4) are applied per pixel as in gsplat.

``exp`` is :func:`fast_exp` (a branch-free polynomial within 2 ulp of the correctly rounded value), because
libm's ``expf`` does not vectorize; the backward pass evaluates the same expression, so both passes make the
same decisions for every pixel.

Same bits however the code was compiled: no kernel here (nor in :mod:`gaussedit_cpu.projection`) allows a
fast-math flag: no reassociation, no contraction into FMA (LLVM fuses a multiply and an add only when the IR
allows it, and none does), no ``nsz``/``arcp``/``afn``. The parallel loops have no cross-iteration reduction
(a tile, or a Gaussian in the projection, belongs to one iteration; :func:`reduce_slots` adds the slots on
one thread in list order), so neither the thread count nor the schedule changes a result. This matters
because numba compiles a called ``@njit`` function twice: once on its own, and once more as a copy linked
into each caller's LLVM module and optimised again with it, and that copy is what the caller's cache entry
holds. A process that compiles the kernels calls the stand-alone version (the JIT resolves the
``linkonce_odr`` symbol to the first definition it loaded); a process that loads ``rasterize_bwd`` from the
cache runs the caller's copy. The gradient sums used to allow ``reassoc`` so that they vectorized, and the
two LLVM optimisations of the same source chose different summation orders: the means2d and conic
gradients (hence the mean, quaternion and scale gradients) differed in the last bits between a cold-cache
and a warm-cache process, so "same seed, same bytes" held only after ``python -m gaussedit_cpu.warmup``.
(The CPU target is not the cause: numba's cache index is keyed by the host CPU name and features, so a
cache is only ever loaded on the kind of CPU that wrote it.) The sums are now exact float32 arithmetic in an
order fixed by the block size: an elementwise loop stores every lane's terms, and :func:`_column_sum` adds
the rows of 8 lanes as vectors (:func:`_row_add`, one IEEE addition per lane, which no compiler may
reorder), then the lanes in a fixed tree (:func:`_row_sum`). tests/e2e/test_numba_cache_determinism.py
compares the bytes of an edit run with an empty cache and with a warm one.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic, models, register_model

F32 = np.float32
ZERO = F32(0.0)
HALF = F32(0.5)
ONE = F32(1.0)
TWO = F32(2.0)
ALPHA_MIN = F32(1.0 / 255.0)
ALPHA_MAX = F32(0.999)
T_STOP = F32(1e-4)
LN_255 = F32(math.log(255.0))
LOG2E = F32(1.4426950408889634)
LN2_HI = F32(0.693359375)
LN2_LO = F32(-2.12194440e-4)
EXP_LO = F32(-87.0)
EXP_HI = F32(88.0)
TILE = 16
"""Tile edge in pixels."""
MAX_TILE_LIST = 1 << 24
"""Longest tile list the kernels handle: positions inside a list are kept exactly in float32 lane state."""
HALF_TILE = TILE // 2
LANES = TILE * TILE
"""Pixels of a tile, stored as two 8-column halves, each row-major (see :func:`_lane`)."""
SPAN_REL = F32(1.002)  # the lane blocks use a slightly enlarged ellipse: they only need to be supersets
# The small O(N) and O(intersections) kernels (binning, extents, reduction) run on one thread: each costs about a
# millisecond, less than waking a second thread on a busy machine.
SPAN_ABS = F32(0.002)
SPAN_PAD = F32(0.01)


@njit(cache=True, inline="always")
def _tile_rect(mx, my, rx, ry, tiles_x, tiles_y):
    """Half-open tile rectangle (x0, y0, x1, y1) of a Gaussian (gsplat's ``isect_tiles`` rule, float32)."""
    size = F32(TILE)
    fx = mx / size
    fy = my / size
    frx = F32(rx) / size
    fry = F32(ry) / size
    x0 = min(max(math.floor(fx - frx), 0), tiles_x)
    y0 = min(max(math.floor(fy - fry), 0), tiles_y)
    x1 = min(max(math.ceil(fx + frx), 0), tiles_x)
    y1 = min(max(math.ceil(fy + fry), 0), tiles_y)
    return x0, y0, x1, y1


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
    n = index.shape[0]
    src = index.copy()
    dst = np.empty_like(src)
    count = np.empty(257, dtype=np.int64)
    for shift in range(0, 32, 8):
        count[:] = 0
        for i in range(n):
            count[((keys[src[i]] >> np.uint32(shift)) & np.uint32(255)) + 1] += 1
        if count[1:].max() == n:  # every key shares this byte: nothing to do
            continue
        for b in range(256):
            count[b + 1] += count[b]
        for i in range(n):
            d = (keys[src[i]] >> np.uint32(shift)) & np.uint32(255)
            dst[count[d]] = src[i]
            count[d] += 1
        src, dst = dst, src
    return src


@njit(cache=True, nogil=True)
def _tile_rects(means2d, radii, tiles_x, tiles_y, rects):
    """Tile rectangles of all camera-Gaussian pairs (empty for culled ones)."""
    n = means2d.shape[1]
    for i in range(means2d.shape[0] * n):
        cam = i // n
        g = i - cam * n
        x0, y0, x1, y1 = 0, 0, 0, 0
        if radii[cam, g, 0] > 0 or radii[cam, g, 1] > 0:
            x0, y0, x1, y1 = _tile_rect(
                means2d[cam, g, 0], means2d[cam, g, 1], radii[cam, g, 0], radii[cam, g, 1], tiles_x, tiles_y
            )
        rects[i, 0] = x0
        rects[i, 1] = y0
        rects[i, 2] = x1
        rects[i, 3] = y1


@njit(cache=True, nogil=True)
def _bin_camera(rects, depths, cam, n, tiles_x, n_tiles, offsets, total):
    """Count one camera's intersections per tile; returns its depth order and its tiles' write cursors."""
    lo = cam * n
    r = rects[lo : lo + n]
    visible = np.nonzero((r[:, 2] > r[:, 0]) & (r[:, 3] > r[:, 1]))[0]
    order = stable_argsort_u32(sortable_depth_keys(depths[cam]), visible) + lo
    counts = np.zeros(n_tiles, dtype=np.int64)
    for k in range(order.shape[0]):
        i = order[k]
        for ty in range(rects[i, 1], rects[i, 3]):
            for tx in range(rects[i, 0], rects[i, 2]):
                counts[ty * tiles_x + tx] += 1
    cursor = np.empty(n_tiles, dtype=np.int64)
    for t in range(n_tiles):
        offsets[cam * n_tiles + t] = total
        cursor[t] = total
        total += counts[t]
    return order, cursor, total


@njit(cache=True, nogil=True)
def _fill_camera(order, rects, tiles_x, cursor, flat_ids):
    """Write one camera's pairs into the tile lists, in depth order (a counting sort by tile)."""
    for k in range(order.shape[0]):
        i = order[k]
        for ty in range(rects[i, 1], rects[i, 3]):
            for tx in range(rects[i, 0], rects[i, 2]):
                t = ty * tiles_x + tx
                flat_ids[cursor[t]] = i
                cursor[t] += 1


def bin_gaussians(means2d, radii, depths, tiles_x, tiles_y):
    """Depth-sorted per-tile lists (CSR) of the visible camera-Gaussian pairs (one thread: about 3 ms at 50k).

    Each camera's pairs are sorted front to back (stable radix sort), counted per tile and written into the
    tile lists in that order.

    Args:
        means2d: (C, N, 2) float32; radii: (C, N, 2) int32 (0 for culled); depths: (C, N) float32.
        tiles_x, tiles_y: tile grid (tiles of ``TILE`` pixels).

    Returns:
        offsets (C * T + 1,) int64 and flat_ids (M,) int32 indices into the flattened (C * N) pairs; each
        tile's list is sorted by depth, ties by Gaussian index (like a stable sort, and gsplat's radix sort).
    """
    n_cams, n = means2d.shape[:2]
    n_tiles = tiles_x * tiles_y
    rects = np.empty((n_cams * n, 4), dtype=np.int32)
    _tile_rects(means2d, radii, tiles_x, tiles_y, rects)
    offsets = np.zeros(n_cams * n_tiles + 1, dtype=np.int64)
    total = 0
    work = []
    for cam in range(n_cams):
        order, cursor, total = _bin_camera(rects, depths, cam, n, tiles_x, n_tiles, offsets, total)
        work.append((order, cursor))
    offsets[-1] = total
    flat_ids = np.empty(total, dtype=np.int32)
    for order, cursor in work:
        _fill_camera(order, rects, tiles_x, cursor, flat_ids)
    return offsets, flat_ids


@intrinsic
def _exp2i(typingctx, n):
    """2^n for an integral float32 n in [-126, 127], assembled from exponent bits in int32 (vectorizes)."""
    if n != types.float32:
        return None

    def codegen(context, builder, sig, args):
        i32 = ir.IntType(32)
        k = builder.fptosi(args[0], i32)
        k = builder.shl(builder.add(k, ir.Constant(i32, 127)), ir.Constant(i32, 23))
        return builder.bitcast(k, ir.FloatType())

    return types.float32(types.float32), codegen


@njit(cache=True, inline="always")
def fast_exp(x):
    """float32 exp(x), within 2 ulp on [-87, 88] (clamped outside); branch free so that loops vectorize.

    Cody-Waite range reduction x = n ln2 + r, a degree-7 polynomial for exp(r) (Cephes' ``expf``
    coefficients) and 2^n from its exponent bits.
    """
    x = min(max(x, EXP_LO), EXP_HI)
    n = np.floor(x * LOG2E + HALF)
    r = x - n * LN2_HI - n * LN2_LO
    p = F32(1.9875691500e-4)
    p = p * r + F32(1.3981999507e-3)
    p = p * r + F32(8.3334519073e-3)
    p = p * r + F32(4.1665795894e-2)
    p = p * r + F32(1.6666665459e-1)
    p = p * r + F32(5.0000001201e-1)
    p = p * (r * r) + r + ONE
    return p * _exp2i(n)


@njit(cache=True, nogil=True)
def gaussian_extents(conics, opacities, extents):
    """Half extents (hx, hy) in pixels of every Gaussian's alpha >= 1/255 ellipse, slightly enlarged.

    The ellipse 0.5 d^T Q d <= ln(255 o) has half extents sqrt(2 lim Q^-1_xx) and sqrt(2 lim Q^-1_yy) with
    Q^-1 = [[c, -b], [-b, a]] / det(Q). The lane blocks only have to contain every pixel that passes gsplat's
    per-pixel test, so the bound is enlarged a little; degenerate conics get an unbounded extent.

    Shape:
        conics (M, 3), opacities (M,) float32; extents (M, 2) float32, written.
    """
    for g in range(conics.shape[0]):
        a = conics[g, 0]
        b = conics[g, 1]
        c = conics[g, 2]
        op = opacities[g]
        hx = F32(1e30)
        hy = F32(1e30)
        det = a * c - b * b
        if op > ZERO and det > ZERO and a > ZERO and c > ZERO:
            lim = (math.log(op) + LN_255) * SPAN_REL + SPAN_ABS
            k = TWO * max(lim, ZERO) / det
            hx = math.sqrt(k * c) + SPAN_PAD
            hy = math.sqrt(k * a) + SPAN_PAD
        extents[g, 0] = hx
        extents[g, 1] = hy


@njit(cache=True, inline="always")
def _lane_block(mx, my, hx, hy, x0, y0):
    """Rows [r_lo, r_hi] and column halves [h_lo, h_hi] of the tile at (x0, y0) a Gaussian can reach.

    (hx, hy) are its half extents from :func:`gaussian_extents`; returns r_lo > r_hi when it misses every
    pixel centre of the tile.
    """
    ry_lo = max(ZERO, my - F32(y0) - hy - HALF)
    ry_hi = min(F32(TILE - 1), my - F32(y0) + hy - HALF)
    rx_lo = max(ZERO, mx - F32(x0) - hx - HALF)
    rx_hi = min(F32(TILE - 1), mx - F32(x0) + hx - HALF)
    if not (ry_lo <= ry_hi) or not (rx_lo <= rx_hi):
        return 1, 0, 0, 0
    c_lo = int(math.ceil(rx_lo))
    c_hi = int(math.floor(rx_hi))
    if c_lo > c_hi:
        return 1, 0, 0, 0
    return int(math.ceil(ry_lo)), int(math.floor(ry_hi)), c_lo // HALF_TILE, c_hi // HALF_TILE


@njit(cache=True, inline="always")
def _trim_rows(flags, threshold, h, r_lo, r_hi):
    """Shrink rows [r_lo, r_hi] of half h to those whose (half, row) flag is >= threshold."""
    base = h * TILE
    while r_lo <= r_hi and flags[base + r_lo] < threshold:
        r_lo += 1
    while r_hi >= r_lo and flags[base + r_hi] < threshold:
        r_hi -= 1
    return r_lo, r_hi


@njit(cache=True, inline="always")
def _tile_origin(t, tiles_x, n_tiles):
    """Camera index and pixel origin (x0, y0) of flat tile index t."""
    cam = t // n_tiles
    ty = (t - cam * n_tiles) // tiles_x
    tx = t - cam * n_tiles - ty * tiles_x
    return cam, tx * TILE, ty * TILE


@njit(cache=True, inline="always")
def _lane(r, j):
    """Lane of tile pixel (row r, column j): two 8-column halves, each stored row-major."""
    return (j // HALF_TILE) * (TILE * HALF_TILE) + r * HALF_TILE + j % HALF_TILE


@njit(cache=True, inline="always")
def _lane_centres(x0, y0, st, off_x, off_y):
    """Pixel centres of every lane of the tile at (x0, y0), into two fields of a state array."""
    for r in range(TILE):
        for j in range(TILE):
            p = _lane(r, j)
            st[off_x + p] = F32(x0 + j) + HALF
            st[off_y + p] = F32(y0 + r) + HALF


# Per-tile lane state: ONE flat float32 array per tile, one field of LANES values at a constant offset each, so
# that LLVM sees a single base pointer with constant distances and vectorizes the lane loops without runtime
# alias checks (which otherwise cost more than the arithmetic of a block). List positions are stored relative
# to the tile's first intersection, exact in float32 below 2^24.
def _off(field: int) -> np.uint64:
    return np.uint64(field * LANES)


FW_X, FW_Y, FW_T, FW_ALIVE, FW_LAST, FW_W, FW_ACC = (_off(k) for k in range(7))
FW_FIELDS = 7  # then channels k >= 1 at FW_ACC + k * LANES
BW_X, BW_Y, BW_LAST, BW_T, BW_TFIN, BW_VA, BW_OK, BW_TNOW, BW_RA, BW_FAC, BW_VIS, BW_VAL = (
    _off(k) for k in range(12)
)
# per-lane gradient terms of the current Gaussian, summed by _column_sum
BW_SMX, BW_SMY, BW_SA, BW_SB, BW_SC, BW_SOP, BW_SC0, BW_SC1, BW_SC2 = (_off(12 + k) for k in range(9))
BW_FIELDS = 21  # then per channel k: colour gradient at field BW_FIELDS + 2 k, colour behind at + 1
BW_G0, BW_B0, BW_G1, BW_B1, BW_G2, BW_B2 = (_off(BW_FIELDS + k) for k in range(6))


@njit(parallel=True, cache=True)
def rasterize_fwd(
    offsets, flat_ids, means2d, conics, colors, opacities, extents, width, height, tiles_x,
    out_color, out_trans, out_last,
):  # fmt: skip
    """Front-to-back compositing of every 16x16 tile (gsplat's forward rules, no background).

    Each Gaussian updates only the rows and 8-column halves of the tile its ellipse can reach, and of those
    only the rows that still hold an unsaturated pixel, as one contiguous run of lanes, branch free; per pixel
    the arithmetic and the skip/stop rules are gsplat's.

    Args:
        offsets, flat_ids: tile lists from :func:`bin_gaussians`.
        means2d: (C * N, 2) float32; conics: (C * N, 3) float32 (a, b, c); colors: (C * N, D) float32;
            opacities: (C * N,) float32; extents: (C * N, 2) float32 from :func:`gaussian_extents`.
        width, height, tiles_x: image size and tiles per row.
        out_color: (C, H, W, D) float32, written: sum of c alpha T.
        out_trans: (C, H, W) float32, written: final transmittance.
        out_last: (C, H, W) int32, written: list position (into flat_ids) of the last contributing Gaussian,
            or -1.
    """
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    n_dims = colors.shape[1]
    rgb = n_dims == 3
    for t in prange(offsets.shape[0] - 1):
        cam, x0, y0 = _tile_origin(t, tiles_x, n_tiles)
        rows = min(TILE, height - y0)
        cols = min(TILE, width - x0)
        st = np.zeros((FW_FIELDS - 1 + n_dims) * LANES, dtype=np.float32)
        _lane_centres(x0, y0, st, FW_X, FW_Y)
        for p in range(LANES):
            st[FW_T + np.uint64(p)] = ONE
            st[FW_LAST + np.uint64(p)] = -ONE
        for r in range(rows):
            for j in range(cols):
                st[FW_ALIVE + np.uint64(_lane(r, j))] = ONE
        row_alive = np.ones(2 * TILE, dtype=np.float32)  # (half, row) blocks with an unsaturated pixel
        start = offsets[t]
        for i in range(start, offsets[t + 1]):
            if (i - start) % 8 == 7:  # refresh the block flags; stop once every pixel is saturated
                n_alive = ZERO
                for blk in range(2 * TILE):
                    any_alive = ZERO
                    for jj in range(HALF_TILE):
                        any_alive = max(any_alive, st[FW_ALIVE + np.uint64(blk * HALF_TILE + jj)])
                    row_alive[blk] = any_alive
                    n_alive += any_alive
                if n_alive == ZERO:
                    break
            g = flat_ids[i]
            mx = means2d[g, 0]
            my = means2d[g, 1]
            a = conics[g, 0]
            b = conics[g, 1]
            c = conics[g, 2]
            op = opacities[g]
            fi = F32(i - start)
            r_lo, r_hi, h_lo, h_hi = _lane_block(mx, my, extents[g, 0], extents[g, 1], x0, y0)
            if r_lo > r_hi:
                continue
            c0 = colors[g, 0]
            c1 = colors[g, 1] if n_dims > 1 else ZERO
            c2 = colors[g, 2] if n_dims > 2 else ZERO
            for h in range(h_lo, h_hi + 1):
                b_lo, b_hi = _trim_rows(row_alive, HALF, h, r_lo, r_hi)
                if b_lo > b_hi:
                    continue
                lo = np.uint64(h * TILE * HALF_TILE + b_lo * HALF_TILE)
                n_lanes = np.uint64((b_hi - b_lo + 1) * HALF_TILE)
                for j in range(n_lanes):
                    q = lo + j
                    dx = mx - st[FW_X + q]
                    dy = my - st[FW_Y + q]
                    power = HALF * (a * dx * dx + c * dy * dy) + b * dx * dy
                    alpha = min(ALPHA_MAX, op * fast_exp(-power))
                    t_now = st[FW_T + q]
                    t_next = t_now * (ONE - alpha)
                    ok = (st[FW_ALIVE + q] > ZERO) & (power >= ZERO) & (alpha >= ALPHA_MIN)
                    use = ok & (t_next > T_STOP)
                    w = alpha * t_now if use else ZERO
                    st[FW_T + q] = t_next if use else t_now
                    st[FW_LAST + q] = fi if use else st[FW_LAST + q]
                    st[FW_ALIVE + q] = st[FW_ALIVE + q] if (use or not ok) else ZERO
                    st[FW_W + q] = w
                    if rgb:
                        st[FW_ACC + q] += w * c0
                        st[FW_ACC + np.uint64(LANES) + q] += w * c1
                        st[FW_ACC + np.uint64(2 * LANES) + q] += w * c2
                if not rgb:
                    for k in range(n_dims):
                        ck = colors[g, k]
                        acc = FW_ACC + np.uint64(k * LANES) + lo
                        for j in range(n_lanes):
                            st[acc + j] += st[FW_W + lo + j] * ck
        for r in range(rows):
            for j in range(cols):
                p = np.uint64(_lane(r, j))
                out_trans[cam, y0 + r, x0 + j] = st[FW_T + p]
                rel = st[FW_LAST + p]
                out_last[cam, y0 + r, x0 + j] = np.int32(start + int(rel)) if rel >= ZERO else np.int32(-1)
                for k in range(n_dims):
                    out_color[cam, y0 + r, x0 + j, k] = st[FW_ACC + np.uint64(k * LANES) + p]


class _Row(types.Type):
    """numba type of one row of 8 float32 lanes held in a vector register (LLVM ``<8 x float>``)."""

    def __init__(self) -> None:
        super().__init__(name="Row8xf32")


ROW_T = _Row()
_ROW_IR = ir.VectorType(ir.FloatType(), HALF_TILE)


@register_model(_Row)
class _RowModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _ROW_IR)


@intrinsic
def _row_load(typingctx, arr, idx):
    """The lanes ``arr[idx : idx + 8]`` of a float32 array as one row vector (an unaligned vector load)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.float32 and isinstance(idx, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        return builder.load(builder.bitcast(ptr, _ROW_IR.as_pointer()), align=4)

    return ROW_T(arr, idx), codegen


@intrinsic
def _row_add(typingctx, x, y):
    """Lane-wise float32 sum of two row vectors (eight IEEE additions, nothing reordered)."""
    if x != ROW_T or y != ROW_T:
        return None

    def codegen(context, builder, sig, args):
        return builder.fadd(args[0], args[1])

    return ROW_T(x, y), codegen


@intrinsic
def _row_sum(typingctx, x):
    """The lanes of a row vector added in the fixed order ((l0 + l4) + (l2 + l6)) + ((l1 + l5) + (l3 + l7))."""
    if x != ROW_T:
        return None

    def codegen(context, builder, sig, args):
        i32 = ir.IntType(32)

        def pick(v, lanes):
            return builder.shuffle_vector(v, v, ir.Constant(ir.VectorType(i32, len(lanes)), lanes))

        v = args[0]
        s4 = builder.fadd(pick(v, [0, 1, 2, 3]), pick(v, [4, 5, 6, 7]))
        s2 = builder.fadd(pick(s4, [0, 1]), pick(s4, [2, 3]))
        first = builder.extract_element(s2, ir.Constant(i32, 0))
        return builder.fadd(first, builder.extract_element(s2, ir.Constant(i32, 1)))

    return types.float32(x), codegen


@njit(cache=True, inline="always")
def _column_sum(st, f, n):
    """Sum of ``st[f : f + n]`` (n a positive multiple of 8) in an order fixed by n alone.

    The rows of 8 lanes are added one after the other, as vectors kept in a register (lane l sums lanes
    l, l + 8, l + 16, ... from the first row on), then the 8 lane totals by :func:`_row_sum`. These are
    ordinary float32 additions that no compiler may reorder: the same bits whatever compiled the code.
    """
    acc = _row_load(st, f)
    for r in range(1, np.int64(n) // HALF_TILE):
        acc = _row_add(acc, _row_load(st, f + np.uint64(r * HALF_TILE)))
    return _row_sum(acc)


@njit(cache=True, inline="always")
def _geometry_terms(st, q, op, mx, my, a, b, c, v_al):
    """Lane q's terms of d loss / d (mean x, mean y, conic a, b, c, opacity), into the BW_SMX..BW_SOP fields."""
    dx = mx - st[BW_X + q]
    dy = my - st[BW_Y + q]
    vis = st[BW_VIS + q]
    live = (st[BW_OK + q] > ZERO) & (op * vis <= ALPHA_MAX)
    v_al = v_al if live else ZERO
    v_sig = -op * vis * v_al
    st[BW_SMX + q] = v_sig * (a * dx + b * dy)
    st[BW_SMY + q] = v_sig * (b * dx + c * dy)
    st[BW_SA + q] = HALF * v_sig * dx * dx
    st[BW_SB + q] = v_sig * dx * dy
    st[BW_SC + q] = HALF * v_sig * dy * dy
    st[BW_SOP + q] = vis * v_al


@njit(cache=True)
def _bwd_sums_rgb(st, lo, n, mx, my, a, b, c, op, c0, c1, c2):
    """Gradient sums of one Gaussian over lanes [lo, lo + n) after pass A, for three channels.

    Updates the colours behind the lanes and returns d loss / d (mean x, mean y, conic a, b, c, opacity,
    colour 0, 1, 2) summed over the lanes. The per-lane terms are written to the ``BW_S*`` fields by one
    elementwise (vectorized) loop and summed by :func:`_column_sum`: nothing is reassociated (see the module
    docstring).
    """
    for j in range(n):
        q = lo + j
        fac = st[BW_FAC + q]
        t_now = st[BW_TNOW + q]
        ra = st[BW_RA + q]
        g0 = st[BW_G0 + q]
        g1 = st[BW_G1 + q]
        g2 = st[BW_G2 + q]
        st[BW_SC0 + q] = fac * g0
        st[BW_SC1 + q] = fac * g1
        st[BW_SC2 + q] = fac * g2
        v_al = st[BW_TFIN + q] * ra * st[BW_VA + q]
        v_al += (c0 * t_now - st[BW_B0 + q] * ra) * g0
        v_al += (c1 * t_now - st[BW_B1 + q] * ra) * g1
        v_al += (c2 * t_now - st[BW_B2 + q] * ra) * g2
        st[BW_B0 + q] += c0 * fac
        st[BW_B1 + q] += c1 * fac
        st[BW_B2 + q] += c2 * fac
        _geometry_terms(st, q, op, mx, my, a, b, c, v_al)
    return (
        _column_sum(st, BW_SMX + lo, n), _column_sum(st, BW_SMY + lo, n), _column_sum(st, BW_SA + lo, n),
        _column_sum(st, BW_SB + lo, n), _column_sum(st, BW_SC + lo, n), _column_sum(st, BW_SOP + lo, n),
        _column_sum(st, BW_SC0 + lo, n), _column_sum(st, BW_SC1 + lo, n), _column_sum(st, BW_SC2 + lo, n),
    )  # fmt: skip


@njit(cache=True)
def _bwd_sums(st, lo, n, mx, my, a, b, c, op, colors, g, slots, i):
    """:func:`_bwd_sums_rgb` for any number of channels: adds the colour gradients to ``slots[i, 6:]`` and
    returns the six geometric sums (the same fixed summation order)."""
    n_dims = colors.shape[1]
    for j in range(n):
        q = lo + j
        st[BW_VAL + q] = st[BW_TFIN + q] * st[BW_RA + q] * st[BW_VA + q]
    for k in range(n_dims):
        ck = colors[g, k]
        og = np.uint64((BW_FIELDS + 2 * k) * LANES)
        ob = og + np.uint64(LANES)
        for j in range(n):
            q = lo + j
            vk = st[og + q]
            fac = st[BW_FAC + q]
            st[BW_SC0 + q] = fac * vk
            st[BW_VAL + q] += (ck * st[BW_TNOW + q] - st[ob + q] * st[BW_RA + q]) * vk
            st[ob + q] += ck * fac
        slots[i, 6 + k] += _column_sum(st, BW_SC0 + lo, n)
    for j in range(n):
        q = lo + j
        _geometry_terms(st, q, op, mx, my, a, b, c, st[BW_VAL + q])
    return (
        _column_sum(st, BW_SMX + lo, n), _column_sum(st, BW_SMY + lo, n), _column_sum(st, BW_SA + lo, n),
        _column_sum(st, BW_SB + lo, n), _column_sum(st, BW_SC + lo, n), _column_sum(st, BW_SOP + lo, n),
    )  # fmt: skip


@njit(parallel=True, cache=True)
def rasterize_bwd(
    offsets, flat_ids, means2d, conics, colors, opacities, extents, width, height, tiles_x,
    trans_final, last_ids, v_color, v_alpha, slots,
):  # fmt: skip
    """Back-to-front gradient of :func:`rasterize_fwd`, one gradient slot per tile-Gaussian intersection.

    Per pixel this is gsplat's backward: the transmittance is recovered by dividing by (1 - alpha) and the
    colour behind each Gaussian is accumulated on the way. Pass A (alphas, skip decisions, transmittance) is
    exact float arithmetic identical to the forward pass; the gradient sums run in :func:`_bwd_sums_rgb` /
    :func:`_bwd_sums`, in a fixed order (:func:`_column_sum`). Rows where every pixel's last contribution lies
    in front of the Gaussian are skipped.

    Args:
        offsets ... tiles_x: as :func:`rasterize_fwd`.
        trans_final: (C, H, W) float32 and last_ids: (C, H, W) int32 from the forward pass.
        v_color: (C, H, W, D) float32 gradient of the composited colours.
        v_alpha: (C, H, W) float32 gradient of the alphas (1 - final transmittance).
        slots: (M, 6 + D) float32, written: d loss / d (mean x, mean y, conic a, b, c, opacity, colour...) of
            each intersection (zero where a Gaussian reaches no pixel).
    """
    n_tiles = tiles_x * ((height + TILE - 1) // TILE)
    n_dims = colors.shape[1]
    rgb = n_dims == 3
    for t in prange(offsets.shape[0] - 1):
        start = offsets[t]
        stop = offsets[t + 1]
        if stop == start:
            continue
        cam, x0, y0 = _tile_origin(t, tiles_x, n_tiles)
        rows = min(TILE, height - y0)
        cols = min(TILE, width - x0)
        st = np.zeros((BW_FIELDS + 2 * n_dims) * LANES, dtype=np.float32)
        _lane_centres(x0, y0, st, BW_X, BW_Y)
        for p in range(LANES):
            st[BW_LAST + np.uint64(p)] = -ONE
        row_last = np.full(2 * TILE, -ONE, dtype=np.float32)  # latest last contribution of each (half, row)
        max_last = -1
        for r in range(rows):
            for j in range(cols):
                p = _lane(r, j)
                up = np.uint64(p)
                last = last_ids[cam, y0 + r, x0 + j]
                rel = F32(last - start) if last >= 0 else -ONE
                st[BW_LAST + up] = rel
                row_last[p // HALF_TILE] = max(row_last[p // HALF_TILE], rel)
                max_last = max(max_last, int(last))
                st[BW_T + up] = trans_final[cam, y0 + r, x0 + j]
                st[BW_TFIN + up] = trans_final[cam, y0 + r, x0 + j]
                st[BW_VA + up] = v_alpha[cam, y0 + r, x0 + j]
                for k in range(n_dims):
                    st[np.uint64((BW_FIELDS + 2 * k) * LANES + p)] = v_color[cam, y0 + r, x0 + j, k]
        for i in range(max(max_last + 1, start), stop):  # behind every pixel's last contribution
            for k in range(slots.shape[1]):
                slots[i, k] = ZERO
        for i in range(min(stop - 1, max_last), start - 1, -1):
            g = flat_ids[i]
            mx = means2d[g, 0]
            my = means2d[g, 1]
            a = conics[g, 0]
            b = conics[g, 1]
            c = conics[g, 2]
            op = opacities[g]
            fi = F32(i - start)
            r_lo, r_hi, h_lo, h_hi = _lane_block(mx, my, extents[g, 0], extents[g, 1], x0, y0)
            if r_lo > r_hi:
                for k in range(slots.shape[1]):
                    slots[i, k] = ZERO
                continue
            s_mx = ZERO
            s_my = ZERO
            s_a = ZERO
            s_b = ZERO
            s_c = ZERO
            s_op = ZERO
            s_c0 = ZERO
            s_c1 = ZERO
            s_c2 = ZERO
            if not rgb:
                for k in range(n_dims):
                    slots[i, 6 + k] = ZERO
            for h in range(h_lo, h_hi + 1):
                b_lo, b_hi = _trim_rows(row_last, fi, h, r_lo, r_hi)
                if b_lo > b_hi:
                    continue
                lo = np.uint64(h * TILE * HALF_TILE + b_lo * HALF_TILE)
                n_lanes = np.uint64((b_hi - b_lo + 1) * HALF_TILE)
                for j in range(n_lanes):  # pass A: exactly the forward's arithmetic
                    q = lo + j
                    dx = mx - st[BW_X + q]
                    dy = my - st[BW_Y + q]
                    power = HALF * (a * dx * dx + c * dy * dy) + b * dx * dy
                    vis = fast_exp(-power)
                    alpha = min(ALPHA_MAX, op * vis)
                    ok = (fi <= st[BW_LAST + q]) & (power >= ZERO) & (alpha >= ALPHA_MIN)
                    ra = ONE / (ONE - alpha)
                    t_now = st[BW_T + q] * ra
                    st[BW_T + q] = t_now if ok else st[BW_T + q]
                    st[BW_OK + q] = ONE if ok else ZERO
                    st[BW_TNOW + q] = t_now
                    st[BW_RA + q] = ra
                    st[BW_FAC + q] = alpha * t_now if ok else ZERO
                    st[BW_VIS + q] = vis
                if rgb:
                    r9 = _bwd_sums_rgb(st, lo, n_lanes, mx, my, a, b, c, op, colors[g, 0], colors[g, 1], colors[g, 2])
                    s_c0 += r9[6]
                    s_c1 += r9[7]
                    s_c2 += r9[8]
                else:
                    r9 = _bwd_sums(st, lo, n_lanes, mx, my, a, b, c, op, colors, g, slots, i) + (ZERO, ZERO, ZERO)
                s_mx += r9[0]
                s_my += r9[1]
                s_a += r9[2]
                s_b += r9[3]
                s_c += r9[4]
                s_op += r9[5]
            slots[i, 0] = s_mx
            slots[i, 1] = s_my
            slots[i, 2] = s_a
            slots[i, 3] = s_b
            slots[i, 4] = s_c
            slots[i, 5] = s_op
            if rgb:
                slots[i, 6] = s_c0
                slots[i, 7] = s_c1
                slots[i, 8] = s_c2


@njit(cache=True, nogil=True)
def reduce_slots(flat_ids, slots, out):
    """``out[flat_ids[i]] += slots[i]`` for every intersection i (one thread, race free).

    Shape:
        flat_ids: (M,) int32; slots: (M, K) float32; out: (C * N, K) float32 zeros, accumulated in place.
    """
    k_dims = slots.shape[1]
    for i in range(flat_ids.shape[0]):
        g = flat_ids[i]
        for k in range(k_dims):
            out[g, k] += slots[i, k]
