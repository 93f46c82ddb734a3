"""Numba kernels of the ``cpu`` renderer: tile binning, forward compositing, backward compositing, reduction,
mask weights.

They live in :mod:`gaussedit_cpu.binning`, :mod:`gaussedit_cpu.forward`, :mod:`gaussedit_cpu.backward` (the
reduction with the backward) and :mod:`gaussedit_cpu.weights` (the forward's weights summed over pixel masks), over the shared constants and per-pixel arithmetic of
:mod:`gaussedit_cpu.tile_math`; this module gathers their names (``kernels.rasterize_fwd``, ...) and says how they
fit together.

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
fixed tree (:func:`gaussedit_cpu.simd_lanes.lane_sum`). The parallel loops have no cross-iteration reduction (a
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

from gaussedit_cpu.backward import (  # noqa: F401 (the kernels' public names, in one place)
    BW_BG,
    BW_FIELDS,
    BW_G,
    BW_LAST,
    BW_T,
    BW_TFVA,
    rasterize_bwd,
    reduce_slots,
)
from gaussedit_cpu.binning import (  # noqa: F401 (the kernels' public names, in one place)
    BIN_CHUNKS,
    BOX_LIMIT,
    INV_TILE,
    LN_2,
    LN_255,
    LOG_BOUND_ERR,
    SPAN_ABS,
    SPAN_PAD,
    SPAN_REL,
    TileBins,
    bin_gaussians,
    bin_tiles,
    sortable_depth_keys,
    stable_argsort_u32,
)
from gaussedit_cpu.forward import (  # noqa: F401 (the kernels' public names, in one place)
    FW_ACC,
    FW_FIELDS,
    FW_LAST,
    FW_T,
    rasterize_fwd,
    rasterize_fwd_prefix,
)
from gaussedit_cpu.weights import (  # noqa: F401 (the kernels' public names, in one place)
    MW_FIELDS,
    MW_IN,
    MW_OUT,
    MW_T,
    mask_weight_slots,
    reduce_weight_slots,
)
from gaussedit_cpu.tile_math import (  # noqa: F401 (the kernels' public names, in one place)
    ALPHA_MAX,
    ALPHA_MIN,
    EXP_HI,
    EXP_LO,
    EXP_Q0,
    EXP_Q1,
    EXP_Q2,
    EXP_Q3,
    EXP_Q4,
    EXP_Q5,
    EXP_SHIFT,
    F32,
    HALF,
    LANES,
    LOG2E,
    MAX_TILE_LIST,
    NEG_HALF,
    NEG_LN2_HI,
    NEG_LN2_LO,
    ONE,
    POWER_MAX,
    T_STOP,
    TILE,
    TILE_BITS,
    TWO,
    WIDTH,
    ZERO,
    fast_exp,
)
