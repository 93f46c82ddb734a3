"""Shared constants and per-pixel arithmetic of the ``cpu`` kernels: float32 constants, the tile geometry,
:func:`fast_exp` and the exponent and alpha of a tile row (forward and backward evaluate the same expressions, so
both passes make the same decisions for every pixel). See :mod:`gaussedit_cpu.kernels` for the whole picture."""

from __future__ import annotations

import numpy as np
from numba import njit

from gaussedit_cpu import simd

F32 = np.float32
ZERO = F32(0.0)
HALF = F32(0.5)
ONE = F32(1.0)
TWO = F32(2.0)
ALPHA_MIN = F32(1.0 / 255.0)
ALPHA_MAX = F32(0.999)
T_STOP = F32(1e-4)
NEG_HALF = F32(-0.5)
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
