"""One tile row as one SIMD value: 16 float32 lanes (LLVM ``<16 x float>``) for the numba kernels.

The compositing kernels of :mod:`gaussedit_cpu.kernels` hold a 16-pixel tile row in a :data:`VEC` value and
write the per-pixel arithmetic as ordinary expressions: ``+ - * /``, unary minus, ``< <= > >=`` (giving a
:data:`MASK`), ``& | ~`` on masks, ``min``/``max`` and :func:`where`, with float32 scalars broadcast. Every
operation is one IEEE instruction per lane without fast-math flags (no reassociation, no contraction into FMA),
exactly the scalar operation numba would emit for one lane: ``-x`` is ``-0.0 - x``, ``min(a, b)`` is
``b if b < a else a`` and ``max(a, b)`` is ``b if b > a else a`` (numba's ``min``/``max``). So a lane of a row
gives the bits the scalar code gives, and LLVM may not reorder anything, however it compiles the kernel.

On CPUs with AVX-512 a row is one zmm register (the renderer's machine has it); elsewhere LLVM splits it into
two ymm (AVX2) or four xmm halves, with the same results. Explicit vectors, rather than loops left to LLVM's
auto-vectorizer, also make the vector width independent of the CPU's tuning (LLVM prefers 256-bit loops on
recent Intel cores).

Horizontal operations: :func:`lane_sum` adds the 16 lanes in a fixed tree (:func:`store_lane_sums8` eight
rows' at once, the same bits), :func:`mask_bits` and :func:`bits_mask` convert masks to and from 16-bit integers,
:func:`lane_index` is (0, 1, ..., 15). :func:`load_cols` and :func:`store_cols` move 16 rows of a (M, k) array to
and from k rows of lanes; :func:`select` is :func:`where` that also takes a boolean and scalars, so that one
function body serves a single value and 16 lanes.
"""

from __future__ import annotations

import operator

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.imputils import lower_builtin
from numba.core.typing.templates import AbstractTemplate, infer_global, signature
from numba.extending import intrinsic, models, overload, register_model

WIDTH = 16
"""Lanes of a row."""


class _Vec(types.Type):
    """numba type of a row: 16 float32 lanes in a vector register (LLVM ``<16 x float>``)."""

    def __init__(self) -> None:
        super().__init__(name="Vec16xf32")


class _Mask(types.Type):
    """numba type of a lane mask: 16 booleans (LLVM ``<16 x i1>``)."""

    def __init__(self) -> None:
        super().__init__(name="Mask16")


VEC = _Vec()
MASK = _Mask()
F32 = types.float32
_VEC_IR = ir.VectorType(ir.FloatType(), WIDTH)
_MASK_IR = ir.VectorType(ir.IntType(1), WIDTH)
_I32 = ir.IntType(32)


@register_model(_Vec)
class _VecModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _VEC_IR)


@register_model(_Mask)
class _MaskModel(models.PrimitiveModel):
    def __init__(self, dmm, fe_type):
        super().__init__(dmm, fe_type, _MASK_IR)


def _splat(builder, value, ty):
    """``value`` of numba type ``ty`` as a row: unchanged for VEC, broadcast for a float32 scalar."""
    if ty == VEC:
        return value
    undef = ir.Constant(_VEC_IR, ir.Undefined)
    one = builder.insert_element(undef, value, ir.Constant(_I32, 0))
    return builder.shuffle_vector(one, undef, ir.Constant(ir.VectorType(_I32, WIDTH), [0] * WIDTH))


def _operands(args):
    """(a, b) is a row and a row or float32 scalar, in either order."""
    return len(args) == 2 and VEC in args and all(t in (VEC, F32) for t in args)


# ---------------------------------------------------------------- arithmetic and comparisons


def _register_binary(op, emit, result):
    @infer_global(op)
    class _Template(AbstractTemplate):
        def generic(self, args, kws):
            if not kws and _operands(args):
                return signature(result, *args)

    for sig in ((VEC, VEC), (VEC, F32), (F32, VEC)):

        @lower_builtin(op, *sig)
        def _lower(context, builder, sig, args):
            a, b = (_splat(builder, v, t) for v, t in zip(args, sig.args))
            return emit(builder, a, b)


for _ops, _emit in (
    ((operator.add, operator.iadd), lambda b, x, y: b.fadd(x, y)),
    ((operator.sub, operator.isub), lambda b, x, y: b.fsub(x, y)),
    ((operator.mul, operator.imul), lambda b, x, y: b.fmul(x, y)),
    ((operator.truediv, operator.itruediv), lambda b, x, y: b.fdiv(x, y)),
):
    for _op in _ops:  # x += y is x = x + y: rows are values
        _register_binary(_op, _emit, VEC)
_register_binary(operator.lt, lambda b, x, y: b.fcmp_ordered("<", x, y), MASK)
_register_binary(operator.le, lambda b, x, y: b.fcmp_ordered("<=", x, y), MASK)
_register_binary(operator.gt, lambda b, x, y: b.fcmp_ordered(">", x, y), MASK)
_register_binary(operator.ge, lambda b, x, y: b.fcmp_ordered(">=", x, y), MASK)


@infer_global(operator.neg)
class _NegTemplate(AbstractTemplate):
    def generic(self, args, kws):
        if not kws and len(args) == 1 and args[0] == VEC:
            return signature(VEC, VEC)


@lower_builtin(operator.neg, VEC)
def _lower_neg(context, builder, sig, args):
    return builder.fsub(ir.Constant(_VEC_IR, [-0.0] * WIDTH), args[0])  # numba's scalar -x


def _register_mask_binary(op, emit):
    @infer_global(op)
    class _Template(AbstractTemplate):
        def generic(self, args, kws):
            if not kws and len(args) == 2 and args[0] == MASK and args[1] == MASK:
                return signature(MASK, MASK, MASK)

    @lower_builtin(op, MASK, MASK)
    def _lower(context, builder, sig, args):
        return emit(builder, args[0], args[1])


_register_mask_binary(operator.and_, lambda b, x, y: b.and_(x, y))
_register_mask_binary(operator.or_, lambda b, x, y: b.or_(x, y))


@infer_global(operator.invert)
class _InvertTemplate(AbstractTemplate):
    def generic(self, args, kws):
        if not kws and len(args) == 1 and args[0] == MASK:
            return signature(MASK, MASK)


@lower_builtin(operator.invert, MASK)
def _lower_invert(context, builder, sig, args):
    return builder.not_(args[0])


# ---------------------------------------------------------------- min, max, where


@intrinsic
def _vmin(typingctx, a, b):
    if not _operands((a, b)):
        return None

    def codegen(context, builder, sig, args):
        x, y = (_splat(builder, v, t) for v, t in zip(args, sig.args))
        return builder.select(builder.fcmp_ordered("<", y, x), y, x)

    return VEC(a, b), codegen


@intrinsic
def _vmax(typingctx, a, b):
    if not _operands((a, b)):
        return None

    def codegen(context, builder, sig, args):
        x, y = (_splat(builder, v, t) for v, t in zip(args, sig.args))
        return builder.select(builder.fcmp_ordered(">", y, x), y, x)

    return VEC(a, b), codegen


@overload(min)
def _ol_min(a, b):
    if _operands((a, b)):
        return lambda a, b: _vmin(a, b)


@overload(max)
def _ol_max(a, b):
    if _operands((a, b)):
        return lambda a, b: _vmax(a, b)


@intrinsic
def where(typingctx, mask, a, b):
    """Lane-wise ``a if mask else b`` (a, b rows or float32 scalars)."""
    if mask != MASK or not all(t in (VEC, F32) for t in (a, b)):
        return None

    def codegen(context, builder, sig, args):
        x, y = (_splat(builder, v, t) for v, t in zip(args[1:], sig.args[1:]))
        return builder.select(args[0], x, y)

    return VEC(mask, a, b), codegen


# ---------------------------------------------------------------- memory, constants, conversions


def _element_ptr(context, builder, arrty, arr, idx):
    ary = context.make_array(arrty)(context, builder, arr)
    return builder.bitcast(builder.gep(ary.data, [idx]), _VEC_IR.as_pointer())


def _is_f32_array(arr):
    return isinstance(arr, types.Array) and arr.dtype == types.float32 and arr.ndim == 1 and arr.layout == "C"


@intrinsic
def load(typingctx, arr, idx):
    """The row ``arr[idx : idx + 16]`` of a C-contiguous float32 array (unaligned load, no bounds check)."""
    if not (_is_f32_array(arr) and isinstance(idx, types.Integer)):
        return None

    def codegen(context, builder, sig, args):
        return builder.load(_element_ptr(context, builder, sig.args[0], args[0], args[1]), align=4)

    return VEC(arr, idx), codegen


@intrinsic
def store(typingctx, arr, idx, value):
    """``arr[idx : idx + 16] = value`` (unaligned store, no bounds check)."""
    if not (_is_f32_array(arr) and isinstance(idx, types.Integer) and value == VEC):
        return None

    def codegen(context, builder, sig, args):
        builder.store(args[2], _element_ptr(context, builder, sig.args[0], args[0], args[1]), align=4)
        return context.get_dummy_value()

    return types.none(arr, idx, value), codegen


@intrinsic
def store_where(typingctx, arr, idx, mask, value):
    """``arr[idx + j] = value[j]`` for the lanes j of ``mask`` (``llvm.masked.store``; the other lanes of memory
    are not touched). A later full-row load of the same lanes is not forwarded from such a store, so it suits
    rows that are written often and read once."""
    if not (_is_f32_array(arr) and isinstance(idx, types.Integer) and mask == MASK and value in (VEC, F32)):
        return None

    def codegen(context, builder, sig, args):
        ptr = _element_ptr(context, builder, sig.args[0], args[0], args[1])
        fn = cgutils.get_or_insert_function(
            builder.module,
            ir.FunctionType(ir.VoidType(), [_VEC_IR, ptr.type, _I32, _MASK_IR]),
            "llvm.masked.store.v16f32.p0",
        )
        builder.call(fn, [_splat(builder, args[3], sig.args[3]), ptr, ir.Constant(_I32, 4), args[2]])
        return context.get_dummy_value()

    return types.none(arr, idx, mask, value), codegen


@intrinsic
def splat(typingctx, x):
    """A row with every lane ``x`` (float32)."""
    if x != F32:
        return None

    def codegen(context, builder, sig, args):
        return _splat(builder, args[0], F32)

    return VEC(x), codegen


@intrinsic
def lane_index(typingctx):
    """The row (0.0, 1.0, ..., 15.0)."""

    def codegen(context, builder, sig, args):
        return ir.Constant(_VEC_IR, [float(j) for j in range(WIDTH)])

    return VEC(), codegen


@intrinsic
def floor(typingctx, x):
    """``floor`` of a float32 scalar or of every lane of a row (``llvm.floor``, exact)."""
    if x not in (F32, VEC):
        return None

    def codegen(context, builder, sig, args):
        ty = _VEC_IR if sig.args[0] == VEC else ir.FloatType()
        fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ty, [ty]), "llvm.floor." + ("v16f32" if ty is _VEC_IR else "f32")
        )
        return builder.call(fn, [args[0]])

    return x(x), codegen


def _unary_call(name):
    """An intrinsic applying ``llvm.<name>`` (exact IEEE) to a float32 scalar or to every lane of a row."""

    @intrinsic
    def fn(typingctx, x):
        if x not in (F32, VEC):
            return None

        def codegen(context, builder, sig, args):
            vec = sig.args[0] == VEC
            ty = _VEC_IR if vec else ir.FloatType()
            f = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ty, [ty]), f"llvm.{name}." + ("v16f32" if vec else "f32")
            )
            return builder.call(f, [args[0]])

        return x(x), codegen

    return fn


sqrt = _unary_call("sqrt")
sqrt.__doc__ = "Correctly rounded square root of a float32 scalar or of every lane of a row."
ceil = _unary_call("ceil")
ceil.__doc__ = "``ceil`` of a float32 scalar or of every lane of a row (exact)."


def select(mask, a, b):
    """``a if mask else b`` for a boolean and scalars, or lane-wise (:func:`where`) for a mask and rows."""
    raise NotImplementedError("select is for numba-compiled code")


@intrinsic
def _select_scalar(typingctx, mask, a, b):
    if not (isinstance(mask, types.Boolean) and a == b and isinstance(a, (types.Float, types.Integer))):
        return None

    def codegen(context, builder, sig, args):
        return builder.select(context.cast(builder, args[0], sig.args[0], types.boolean), args[1], args[2])

    return a(mask, a, b), codegen


@overload(select)
def _ol_select(mask, a, b):
    if isinstance(mask, types.Boolean):
        return lambda mask, a, b: _select_scalar(mask, a, b)
    if mask == MASK:
        return lambda mask, a, b: where(mask, a, b)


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
def fma(typingctx, a, b, c):
    """``a * b + c`` rounded once (``llvm.fma``: IEEE fusedMultiplyAdd, the same bits on every target; not
    ``llvm.fmuladd``, which lets the compiler choose), on float32 scalars or lanes (scalars broadcast)."""
    if not all(t in (VEC, F32) for t in (a, b, c)):
        return None
    vec = VEC in (a, b, c)

    def codegen(context, builder, sig, args):
        ty = _VEC_IR if vec else ir.FloatType()
        xs = [_splat(builder, v, t) for v, t in zip(args, sig.args)] if vec else list(args)
        fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ty, [ty, ty, ty]), "llvm.fma." + ("v16f32" if vec else "f32")
        )
        return builder.call(fn, xs)

    return (VEC if vec else F32)(a, b, c), codegen


@intrinsic
def pow2_from_shifted(typingctx, t):
    """2^n from ``t = 1.5 * 2^23 + n`` (integral n in [-126, 127]): the low bits of t's mantissa hold n, moved
    into the exponent field by integer arithmetic (scalar or lanes)."""
    if t not in (F32, VEC):
        return None

    def codegen(context, builder, sig, args):
        vec = sig.args[0] == VEC
        ity = ir.VectorType(_I32, WIDTH) if vec else _I32

        def const(v):
            return ir.Constant(ity, [v] * WIDTH) if vec else ir.Constant(ity, v)

        k = builder.shl(builder.bitcast(args[0], ity), const(23))
        return builder.bitcast(builder.add(k, const(127 << 23)), _VEC_IR if vec else ir.FloatType())

    return t(t), codegen


@intrinsic
def float_bits(typingctx, x):
    """The IEEE bits of a float32 as an int32 (a bitcast)."""
    if x != F32:
        return None

    def codegen(context, builder, sig, args):
        return builder.bitcast(args[0], _I32)

    return types.int32(x), codegen


@intrinsic
def bits_float(typingctx, x):
    """The float32 with the given IEEE bits (the inverse of :func:`float_bits`)."""
    if not isinstance(x, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        v = context.cast(builder, args[0], sig.args[0], types.int32)
        return builder.bitcast(v, ir.FloatType())

    return F32(x), codegen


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


__all__ = [
    "VEC", "MASK", "WIDTH", "where", "select", "load", "store", "store_where", "load_cols", "store_cols",
    "splat", "lane_index", "floor", "ceil", "sqrt",
    "fma", "pow2_from_shifted", "float_bits", "bits_float", "mask_bits", "bits_mask", "trailing_zeros", "lane_sum", "store_lane_sums8",
]  # fmt: skip
