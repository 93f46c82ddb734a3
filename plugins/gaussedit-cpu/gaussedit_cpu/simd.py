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

:func:`lane_index` is (0, 1, ..., 15); :func:`select` is :func:`where` that also takes a boolean and scalars, so
that one function body serves a single value and 16 lanes. Operations across lanes (lane sums in a fixed tree,
masks to and from 16-bit integers, 16 rows of an (M, k) array to and from k rows of lanes) are in
:mod:`gaussedit_cpu.simd_lanes`.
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


__all__ = [
    "VEC", "MASK", "WIDTH", "where", "select", "load", "store", "store_where", "load_cols", "store_cols",
    "splat", "lane_index", "floor", "ceil", "sqrt",
    "fma", "pow2_from_shifted", "float_bits", "bits_float", "mask_bits", "bits_mask", "trailing_zeros", "lane_sum", "store_lane_sums8",
]  # fmt: skip
