"""Operations across the 16 lanes of a :data:`~gaussedit_cpu.simd.VEC` row (the element-wise ones are in
:mod:`gaussedit_cpu.simd`): :func:`lane_sum` adds the 16 lanes in a fixed tree (:func:`store_lane_sums8` eight
rows' at once, the same bits), :func:`mask_bits` and :func:`bits_mask` convert masks to and from 16-bit integers,
:func:`trailing_zeros` counts them, and :func:`load_cols` / :func:`store_cols` move 16 rows of an (M, k) array to
and from k rows of lanes. The same rules hold: no fast-math flags, so every lane gives the scalar code's bits."""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from gaussedit_cpu.simd import _I32, _MASK_IR, _VEC_IR, F32, MASK, VEC, WIDTH, _is_f32_array


@intrinsic
def load_cols(typingctx, arr, row, k):
    """Rows ``row .. row + 15`` of a C-contiguous (M, k) float32 or int32 array as k rows of lanes: column c of
    those 16 array rows is the c-th value returned (one contiguous load of 16 k values, then shuffles; int32
    values converted to float32, exact below 2^24)."""
    ok_arr = (
        isinstance(arr, types.Array) and arr.ndim == 2 and arr.layout == "C"
        and arr.dtype in (types.float32, types.int32)
    )  # fmt: skip
    if not (ok_arr and isinstance(row, types.Integer) and isinstance(k, types.IntegerLiteral)):
        return None
    n_cols = k.literal_value
    is_int = arr.dtype == types.int32

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        wide = ir.VectorType(_I32 if is_int else ir.FloatType(), WIDTH * n_cols)
        offset = builder.mul(args[1], ir.Constant(args[1].type, n_cols))
        block = builder.load(builder.bitcast(builder.gep(ary.data, [offset]), wide.as_pointer()), align=4)
        cols = []
        for c in range(n_cols):
            col = builder.shuffle_vector(
                block, block, ir.Constant(ir.VectorType(_I32, WIDTH), [j * n_cols + c for j in range(WIDTH)])
            )
            cols.append(builder.sitofp(col, _VEC_IR) if is_int else col)
        return context.make_tuple(builder, sig.return_type, cols)

    return types.UniTuple(VEC, n_cols)(arr, row, k), codegen


def _interleave(builder, cols):
    """One vector holding ``cols[c][j]`` at element ``j * len(cols) + c`` (the columns of 16 rows, row-major)."""
    n_cols = len(cols)
    total = WIDTH * n_cols
    parts = list(cols)
    while len(parts) > 1:  # concatenate pairwise: element e of the whole is element e of the concatenation
        merged = []
        for a in range(0, len(parts) - 1, 2):
            x, y = parts[a], parts[a + 1]
            if x.type.count != y.type.count:  # pad y to x's width
                y = builder.shuffle_vector(
                    y, y, ir.Constant(ir.VectorType(_I32, x.type.count), list(range(y.type.count)) + [0] * (x.type.count - y.type.count))
                )
            merged.append(builder.shuffle_vector(x, y, ir.Constant(ir.VectorType(_I32, 2 * x.type.count), list(range(2 * x.type.count)))))
        if len(parts) % 2:
            merged.append(parts[-1])
        parts = merged
    whole = parts[0]
    order = [c * WIDTH + j for j in range(WIDTH) for c in range(n_cols)]  # concatenation index of (row j, col c)
    return builder.shuffle_vector(whole, whole, ir.Constant(ir.VectorType(_I32, total), order))


@intrinsic
def store_cols(typingctx, arr, row, cols):
    """``arr[row + j, c] = cols[c][j]`` for a C-contiguous (M, k) float32 or int32 array, k = len(cols) (int32:
    the lanes converted with truncation, exact for integral values)."""
    ok_arr = (
        isinstance(arr, types.Array) and arr.ndim == 2 and arr.layout == "C"
        and arr.dtype in (types.float32, types.int32)
    )  # fmt: skip
    if not (ok_arr and isinstance(row, types.Integer) and isinstance(cols, types.UniTuple) and cols.dtype == VEC):
        return None
    n_cols = cols.count
    to_int = arr.dtype == types.int32

    def codegen(context, builder, sig, args):
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        vals = cgutils.unpack_tuple(builder, args[2], n_cols)
        whole = _interleave(builder, vals)
        if to_int:
            whole = builder.fptosi(whole, ir.VectorType(_I32, whole.type.count))
        offset = builder.mul(args[1], ir.Constant(args[1].type, n_cols))
        ptr = builder.bitcast(builder.gep(ary.data, [offset]), whole.type.as_pointer())
        builder.store(whole, ptr, align=4)
        return context.get_dummy_value()

    return types.none(arr, row, cols), codegen


@intrinsic
def mask_bits(typingctx, m):
    """The lanes of a mask as the bits of an int64 (lane j is bit j)."""
    if m != MASK:
        return None

    def codegen(context, builder, sig, args):
        return builder.zext(builder.bitcast(args[0], ir.IntType(WIDTH)), ir.IntType(64))

    return types.int64(m), codegen


@intrinsic
def bits_mask(typingctx, bits):
    """The mask whose lane j is bit j of an integer (the inverse of :func:`mask_bits`)."""
    if not isinstance(bits, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(builder.trunc(args[0], ir.IntType(WIDTH)), _MASK_IR)

    return MASK(bits), codegen


@intrinsic
def trailing_zeros(typingctx, x):
    """Index of the lowest set bit of a non-zero int64 (``llvm.cttz``)."""
    if x != types.int64:
        return None

    def codegen(context, builder, sig, args):
        i64 = ir.IntType(64)
        fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(i64, [i64, ir.IntType(1)]), "llvm.cttz.i64"
        )
        return builder.call(fn, [args[0], ir.Constant(ir.IntType(1), 1)])

    return types.int64(x), codegen


@intrinsic
def lane_sum(typingctx, v):
    """The sum of the 16 lanes of a row in the fixed order: lanes j and j + 8 (8 sums), then j and j + 4 of
    those, then j and j + 2, then the two left: fifteen IEEE additions, nothing reordered."""
    if v != VEC:
        return None

    def codegen(context, builder, sig, args):
        def pick(x, lanes):
            return builder.shuffle_vector(x, x, ir.Constant(ir.VectorType(_I32, len(lanes)), lanes))

        s8 = builder.fadd(pick(args[0], [0, 1, 2, 3, 4, 5, 6, 7]), pick(args[0], [8, 9, 10, 11, 12, 13, 14, 15]))
        s4 = builder.fadd(pick(s8, [0, 1, 2, 3]), pick(s8, [4, 5, 6, 7]))
        s2 = builder.fadd(pick(s4, [0, 1]), pick(s4, [2, 3]))
        return builder.fadd(
            builder.extract_element(s2, ir.Constant(_I32, 0)), builder.extract_element(s2, ir.Constant(_I32, 1))
        )

    return F32(v), codegen


def _tree_sums8(builder, rows):
    """The lane sums of 8 rows as one <8 x float>: element k is the sum of row k in :func:`lane_sum`'s order."""

    def pair(x, y, width):
        # lanes [j, j + width) of each block of 2 width lanes of x and y, added to lanes [j + width, j + 2 width)
        n = x.type.count
        lo, hi = [], []
        for base in range(0, n, 2 * width):
            lo += list(range(base, base + width))
            hi += list(range(base + width, base + 2 * width))
        left = [k for k in lo] + [n + k for k in lo]
        right = [k for k in hi] + [n + k for k in hi]

        def interleave(idx):  # x's blocks then y's, block by block, so that the result keeps row order
            out = []
            half = len(idx) // 2
            blocks = len(lo) // width
            for b in range(blocks):
                out += idx[b * width : (b + 1) * width]
            for b in range(blocks):
                out += idx[half + b * width : half + (b + 1) * width]
            return out

        mask_l = ir.Constant(ir.VectorType(_I32, len(left)), interleave(left))
        mask_r = ir.Constant(ir.VectorType(_I32, len(right)), interleave(right))
        return builder.fadd(builder.shuffle_vector(x, y, mask_l), builder.shuffle_vector(x, y, mask_r))

    # level 1: row k's lanes j + (j + 8), 8 per row, two rows per vector
    level = [pair(rows[2 * k], rows[2 * k + 1], 8) for k in range(4)]
    # level 2: + (j + 4) within each row's 8, four rows per vector
    level = [pair(level[0], level[1], 4), pair(level[2], level[3], 4)]
    # level 3: + (j + 2), eight rows of two lanes in one vector
    both = pair(level[0], level[1], 2)
    # level 4: the two lanes of each row
    i32x8 = ir.VectorType(_I32, 8)
    even = builder.shuffle_vector(both, both, ir.Constant(i32x8, list(range(0, 16, 2))))
    odd = builder.shuffle_vector(both, both, ir.Constant(i32x8, list(range(1, 16, 2))))
    return builder.fadd(even, odd)


@intrinsic
def store_lane_sums8(typingctx, arr, idx, v0, v1, v2, v3, v4, v5, v6, v7):
    """``arr[idx + k] = lane_sum(v_k)`` for k = 0..7, bit for bit :func:`lane_sum`, computed together (one
    transposing tree of 24 vector operations instead of 8 of 8) and written with one store."""
    rows = (v0, v1, v2, v3, v4, v5, v6, v7)
    if not (_is_f32_array(arr) and isinstance(idx, types.Integer) and all(v == VEC for v in rows)):
        return None

    def codegen(context, builder, sig, args):
        sums = _tree_sums8(builder, list(args[2:]))
        ary = context.make_array(sig.args[0])(context, builder, args[0])
        ptr = builder.bitcast(builder.gep(ary.data, [args[1]]), sums.type.as_pointer())
        builder.store(sums, ptr, align=4)
        return context.get_dummy_value()

    return types.none(arr, idx, *rows), codegen
