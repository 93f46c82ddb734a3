"""Torch implementations of ONNX operators: the op registry behind the torch twin (:mod:`gaussedit_onnx.twin`).

Every supported ONNX op type (default domain, ``""`` / ``"ai.onnx"``) maps to one small *converter* in
:data:`OPS`, registered with :func:`register`. A converter is called once per node evaluation as
``converter(node, inputs, ctx) -> list[Tensor]``:

- ``node``: the :class:`OnnxNode` record (name, op type, input/output names, decoded attributes);
- ``inputs``: the node's input values in ONNX order, ``None`` for an omitted optional input (an empty input name),
  the list as long as the node's input list (trailing optional inputs that the node leaves out are absent, so
  converters read optional inputs with :func:`opt`);
- ``ctx``: an :class:`OpContext` with the graph's default-domain opset, the compute dtype and the device.

It returns the node's outputs in ONNX order (it may return more than the node names; extra ones are dropped).

Conventions:

- Only torch ops touch float data, so everything is differentiable w.r.t. float inputs and initializers. Shape-like
  arguments (Reshape's shape, Slice's starts, Pad's pads, ...) are int64 tensors that flow through the graph like any
  value and are read with ``.tolist()`` where an op needs Python ints; index arrays (Resize, Pad's reflect mode) are
  computed with torch and are not differentiated.
- ``ctx.compute_dtype`` (float32 by default): float16, bfloat16 and float32 tensors are all evaluated in that
  dtype (constants, ``Cast(to=FLOAT16)``, ``ConstantOfShape`` values, ...); float64 stays float64; None evaluates in
  the graph's own dtypes. Integer and bool tensors keep their ONNX dtypes (int32 vs int64 matters to ONNX).
- Opset-dependent forms are handled inside the converter from ``ctx.opset`` (e.g. Squeeze's axes attribute before
  opset 13 and input from 13, Softmax's flattening before opset 13).
- Deterministic: ``RandomNormal``, ``RandomNormalLike``, ``RandomUniform`` and ``RandomUniformLike`` evaluate to
  ZEROS of the requested shape and dtype (not to the distribution's mean): the diffusers VAE-encoder export samples
  ``mean + std * randn`` inside the graph, and the twin then yields the posterior mean. ``Dropout`` is the identity.
- A converter may carry a ``twin_check(node, opset) -> str | None`` attribute (set by ``register(check=...)``) that
  the twin calls at construction: a returned string is the reason the node's attribute form is not supported.
  Converters raise :class:`OpUnsupported` for forms they only detect at run time.

Known approximations: ``TopK`` breaks ties like ``torch.topk`` (ONNX asks for the lower index first);
``ArgMax``/``ArgMin``/``ReduceMax``/``ReduceMin`` gradients follow torch (ties share the gradient).
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from onnx import TensorProto
from torch import Tensor

logger = logging.getLogger(__name__)

OpConverter = Callable[["OnnxNode", list[Tensor | None], "OpContext"], list[Tensor]]
"""Signature of a converter: (node, inputs, ctx) -> outputs."""

OPS: dict[str, OpConverter] = {}
"""The registry: ONNX op type (default domain) -> converter."""

RANDOM_OPS = ("RandomNormal", "RandomNormalLike", "RandomUniform", "RandomUniformLike")
"""Op types the twin evaluates to zeros (see the module docstring)."""

ONNX_TO_TORCH: dict[int, torch.dtype] = {
    TensorProto.FLOAT: torch.float32,
    TensorProto.DOUBLE: torch.float64,
    TensorProto.FLOAT16: torch.float16,
    TensorProto.BFLOAT16: torch.bfloat16,
    TensorProto.INT8: torch.int8,
    TensorProto.INT16: torch.int16,
    TensorProto.INT32: torch.int32,
    TensorProto.INT64: torch.int64,
    TensorProto.UINT8: torch.uint8,
    TensorProto.UINT16: torch.uint16,
    TensorProto.UINT32: torch.uint32,
    TensorProto.UINT64: torch.uint64,
    TensorProto.BOOL: torch.bool,
    TensorProto.COMPLEX64: torch.complex64,
    TensorProto.COMPLEX128: torch.complex128,
}
"""ONNX ``TensorProto.DataType`` -> torch dtype (the types the twin can hold)."""

_NARROW_FLOATS = (torch.float16, torch.bfloat16, torch.float32)


class OpUnsupported(Exception):
    """A node uses an attribute form or dtype the converter does not implement (the message says which).

    The twin turns it into a :class:`~gaussedit_onnx.twin.TwinUnsupportedError` that names the node.
    """


@dataclass(frozen=True)
class OnnxNode:
    """One ONNX node, decoded.

    Attributes:
        index: position in the graph's node list (topological order).
        name: the node name; nodes without one get ``"<op_type>_<index>"``.
        op_type: the ONNX op type, e.g. "Conv".
        domain: the op domain; "" for the default ONNX domain ("ai.onnx" is normalized to "").
        inputs: input value names; "" marks an omitted optional input.
        outputs: output value names; "" marks an omitted optional output.
        attributes: attribute name -> value: int, float, str, list of those, ``np.ndarray`` (tensor attributes) or
            the raw protobuf (graphs, sparse tensors, type protos).
    """

    index: int
    name: str
    op_type: str
    domain: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    attributes: dict[str, Any] = field(default_factory=dict)

    def attr(self, key: str, default: Any = None) -> Any:
        """The attribute ``key``, or ``default`` when the node does not set it."""
        return self.attributes.get(key, default)


@dataclass(frozen=True)
class OpContext:
    """What converters need besides the node and its inputs.

    Attributes:
        opset: the graph's default-domain opset version.
        compute_dtype: the dtype float16/bfloat16/float32 tensors are evaluated in; None = the graph's own dtypes.
        device: where tensors created from nothing (Constant, RandomNormal, Range, ...) are placed.
    """

    opset: int
    compute_dtype: torch.dtype | None = torch.float32
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))

    def map_dtype(self, dtype: torch.dtype) -> torch.dtype:
        """The dtype a tensor of ONNX dtype ``dtype`` is evaluated in (see ``compute_dtype``)."""
        if self.compute_dtype is not None and dtype in _NARROW_FLOATS:
            return self.compute_dtype
        return dtype

    def onnx_dtype(self, elem_type: int) -> torch.dtype:
        """The evaluation dtype of the ONNX ``TensorProto`` element type ``elem_type``."""
        if elem_type not in ONNX_TO_TORCH:
            name = TensorProto.DataType.Name(elem_type) if elem_type in TensorProto.DataType.values() else elem_type
            raise OpUnsupported(f"ONNX element type {name} is not supported")
        return self.map_dtype(ONNX_TO_TORCH[elem_type])

    def constant(self, array: np.ndarray) -> Tensor:
        """A numpy array as a tensor on ``device`` in its evaluation dtype."""
        t = numpy_to_torch(array)
        return t.to(device=self.device, dtype=self.map_dtype(t.dtype))


def register(*op_types: str, check: Callable[[OnnxNode, int], str | None] | None = None) -> Callable:
    """Decorator: register the converter for ``op_types`` in :data:`OPS`.

    Args:
        op_types: ONNX op types (default domain) the converter implements.
        check: optional ``check(node, opset) -> reason | None`` run when a twin is built; a reason means the node's
            attribute form is not supported.
    """

    def decorate(fn: OpConverter) -> OpConverter:
        if check is not None:
            fn.twin_check = check  # type: ignore[attr-defined]
        for op_type in op_types:
            OPS[op_type] = fn
        return fn

    return decorate


# ---------------------------------------------------------------------------------------------------- helpers


def numpy_to_torch(array: np.ndarray) -> Tensor:
    """A numpy array (as ``onnx.numpy_helper.to_array`` returns it) as a CPU tensor (copied if read-only)."""
    array = np.asarray(array)
    if array.dtype.name == "bfloat16":  # ml_dtypes
        return torch.from_numpy(np.ascontiguousarray(array).view(np.uint16).copy()).view(torch.bfloat16)
    if array.dtype == object or array.dtype.kind in "SUV":
        raise OpUnsupported(f"tensors of numpy dtype {array.dtype} (strings, float8, ...) are not supported")
    if not array.flags.writeable or not array.flags.c_contiguous:
        array = np.array(array, order="C", copy=True)
    if array.dtype.byteorder == ">":
        array = array.astype(array.dtype.newbyteorder("="))
    return torch.from_numpy(array)


def opt(inputs: Sequence[Tensor | None], i: int) -> Tensor | None:
    """Input ``i``, or None when it is omitted or absent."""
    return inputs[i] if i < len(inputs) else None


def present(t: Tensor | None) -> bool:
    """Whether an optional input is given and non-empty (exporters pass empty tensors for 'no scales', ...)."""
    return t is not None and t.numel() > 0


def ints(t: Tensor) -> list[int]:
    """A shape-like int tensor as a list of Python ints."""
    return [int(v) for v in t.reshape(-1).tolist()]


def floats(t: Tensor) -> list[float]:
    """A tensor as a list of Python floats."""
    return [float(v) for v in t.reshape(-1).tolist()]


def norm_axis(axis: int, rank: int) -> int:
    """A possibly negative ONNX axis as an index in [0, rank)."""
    return axis + rank if axis < 0 else axis


def _shape_tensor(values: Sequence[int], device: torch.device) -> Tensor:
    return torch.tensor(list(values), dtype=torch.int64, device=device)


def _prod(values: Sequence[int]) -> int:
    return int(math.prod(values))


# ---------------------------------------------------------------------------------------------------- elementwise


def _unary(fn: Callable[[Tensor], Tensor]) -> OpConverter:
    def convert(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
        return [fn(inputs[0])]

    return convert


_UNARY: dict[str, Callable[[Tensor], Tensor]] = {
    "Identity": lambda x: x,
    "Abs": torch.abs,
    "Neg": torch.neg,
    "Exp": torch.exp,
    "Log": torch.log,
    "Sqrt": torch.sqrt,
    "Reciprocal": torch.reciprocal,
    "Erf": torch.erf,
    "Tanh": torch.tanh,
    "Sigmoid": torch.sigmoid,
    "Relu": torch.relu,
    "Sin": torch.sin,
    "Cos": torch.cos,
    "Tan": torch.tan,
    "Asin": torch.asin,
    "Acos": torch.acos,
    "Atan": torch.atan,
    "Sinh": torch.sinh,
    "Cosh": torch.cosh,
    "Asinh": torch.asinh,
    "Acosh": torch.acosh,
    "Atanh": torch.atanh,
    "Floor": torch.floor,
    "Ceil": torch.ceil,
    "Round": torch.round,  # half to even, as ONNX
    "Sign": torch.sign,
    "Not": torch.logical_not,
    "BitwiseNot": torch.bitwise_not,
    "IsNaN": torch.isnan,
    "Softsign": F.softsign,
    "Softplus": F.softplus,
    "Mish": F.mish,
    "HardSwish": F.hardswish,
}
for _op, _fn in _UNARY.items():
    register(_op)(_unary(_fn))


def _div(a: Tensor, b: Tensor) -> Tensor:
    if a.is_floating_point() or a.is_complex():
        return torch.div(a, b)
    return torch.div(a, b, rounding_mode="trunc").to(a.dtype)  # C-style integer division


def _pow(a: Tensor, b: Tensor) -> Tensor:
    return torch.pow(a, b).to(a.dtype)  # ONNX: the result has the base's type


_BINARY: dict[str, Callable[[Tensor, Tensor], Tensor]] = {
    "Add": torch.add,
    "Sub": torch.sub,
    "Mul": torch.mul,
    "Div": _div,
    "Pow": _pow,
    "And": torch.logical_and,
    "Or": torch.logical_or,
    "Xor": torch.logical_xor,
    "BitwiseAnd": torch.bitwise_and,
    "BitwiseOr": torch.bitwise_or,
    "BitwiseXor": torch.bitwise_xor,
    "Equal": torch.eq,
    "Less": torch.lt,
    "LessOrEqual": torch.le,
    "Greater": torch.gt,
    "GreaterOrEqual": torch.ge,
}


def _binary(fn: Callable[[Tensor, Tensor], Tensor]) -> OpConverter:
    def convert(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
        return [fn(inputs[0], inputs[1])]

    return convert


for _op, _fn in _BINARY.items():
    register(_op)(_binary(_fn))


@register("Mod")
def _mod(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    a, b = inputs[0], inputs[1]
    if node.attr("fmod", 0):
        return [torch.fmod(a, b)]  # sign of the dividend (C fmod)
    return [torch.remainder(a, b)]  # sign of the divisor (Python %)


def _variadic(fn: Callable[[Tensor, Tensor], Tensor], mean: bool = False) -> OpConverter:
    def convert(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
        args = [t for t in inputs if t is not None]
        out = functools.reduce(fn, args)
        return [out / len(args) if mean else out]

    return convert


register("Max")(_variadic(torch.maximum))
register("Min")(_variadic(torch.minimum))
register("Sum")(_variadic(torch.add))
register("Mean")(_variadic(torch.add, mean=True))


@register("Where")
def _where(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [torch.where(inputs[0].bool(), inputs[1], inputs[2])]


@register("Clip")
def _clip(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    if ctx.opset < 11:
        low, high = node.attr("min"), node.attr("max")
    else:
        low_t, high_t = opt(inputs, 1), opt(inputs, 2)
        low = low_t.reshape(()) if present(low_t) else None
        high = high_t.reshape(()) if present(high_t) else None
    if low is None and high is None:
        return [x]
    return [torch.clamp(x, low, high)]


@register("IsInf")
def _isinf(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    out = torch.zeros_like(x, dtype=torch.bool)
    if node.attr("detect_positive", 1):
        out = out | torch.isposinf(x)
    if node.attr("detect_negative", 1):
        out = out | torch.isneginf(x)
    return [out]


# ---------------------------------------------------------------------------------------------------- activations


@register("LeakyRelu")
def _leaky_relu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [F.leaky_relu(inputs[0], node.attr("alpha", 0.01))]


@register("Elu")
def _elu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [F.elu(inputs[0], node.attr("alpha", 1.0))]


@register("Celu")
def _celu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [F.celu(inputs[0], node.attr("alpha", 1.0))]


@register("Selu")
def _selu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    alpha = node.attr("alpha", 1.67326319217681884765625)
    gamma = node.attr("gamma", 1.05070102214813232421875)
    return [gamma * F.elu(inputs[0], alpha)]


@register("HardSigmoid")
def _hard_sigmoid(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [torch.clamp(node.attr("alpha", 0.2) * inputs[0] + node.attr("beta", 0.5), 0.0, 1.0)]


@register("ThresholdedRelu")
def _thresholded_relu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    return [torch.where(x > node.attr("alpha", 1.0), x, torch.zeros_like(x))]


@register("PRelu")
def _prelu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, slope = inputs[0], inputs[1]
    return [torch.where(x < 0, x * slope, x)]


@register("Gelu")
def _gelu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [F.gelu(inputs[0], approximate=node.attr("approximate", "none"))]


def _softmax_family(fn: Callable[[Tensor, int], Tensor]) -> OpConverter:
    def convert(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
        x = inputs[0]
        if ctx.opset < 13:  # coerce to 2-D (prod(shape[:axis]), prod(shape[axis:])), normalize rows
            axis = norm_axis(node.attr("axis", 1), x.dim())
            shape = tuple(x.shape)
            flat = x.reshape(_prod(shape[:axis]), _prod(shape[axis:]))
            return [fn(flat, 1).reshape(shape)]
        return [fn(x, norm_axis(node.attr("axis", -1), x.dim()))]

    return convert


def _hardmax(x: Tensor, dim: int) -> Tensor:
    return torch.zeros_like(x).scatter(dim, x.argmax(dim, keepdim=True), 1.0)


register("Softmax")(_softmax_family(lambda x, d: torch.softmax(x, d)))
register("LogSoftmax")(_softmax_family(lambda x, d: torch.log_softmax(x, d)))
register("Hardmax")(_softmax_family(_hardmax))


# ---------------------------------------------------------------------------------------------------- linear algebra


@register("MatMul")
def _matmul(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [torch.matmul(inputs[0], inputs[1])]


@register("Gemm")
def _gemm(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    a, b, c = inputs[0], inputs[1], opt(inputs, 2)
    if node.attr("transA", 0):
        a = a.transpose(0, 1)
    if node.attr("transB", 0):
        b = b.transpose(0, 1)
    alpha, beta = node.attr("alpha", 1.0), node.attr("beta", 1.0)
    y = a @ b
    if alpha != 1.0:
        y = alpha * y
    if c is not None:
        y = y + (c if beta == 1.0 else beta * c)
    return [y]


@register("Einsum")
def _einsum(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [torch.einsum(node.attr("equation").replace(" ", ""), *[t for t in inputs if t is not None])]


# ---------------------------------------------------------------------------------------------------- convolution


def _spatial_pads(node: OnnxNode, in_sizes: Sequence[int], kernel: Sequence[int], strides: Sequence[int],
                  dilations: Sequence[int]) -> list[tuple[int, int]]:
    """(begin, end) padding per spatial axis from ``pads`` / ``auto_pad``."""
    n = len(kernel)
    auto_pad = node.attr("auto_pad", "NOTSET")
    if auto_pad in ("NOTSET", ""):
        pads = list(node.attr("pads", [0] * (2 * n)))
        return [(pads[i], pads[i + n]) for i in range(n)]
    if auto_pad == "VALID":
        return [(0, 0)] * n
    out: list[tuple[int, int]] = []
    for size, k, s, d in zip(in_sizes, kernel, strides, dilations):
        total = max((-(-size // s) - 1) * s + (k - 1) * d + 1 - size, 0)
        small, big = total // 2, total - total // 2
        out.append((small, big) if auto_pad == "SAME_UPPER" else (big, small))
    return out


def _torch_pad_list(pads: Sequence[tuple[int, int]]) -> list[int]:
    """Per-axis (begin, end) pairs for the trailing axes -> ``F.pad``'s last-axis-first flat list."""
    flat: list[int] = []
    for begin, end in reversed(list(pads)):
        flat += [begin, end]
    return flat


def _check_auto_pad(node: OnnxNode, opset: int) -> str | None:
    auto_pad = node.attr("auto_pad", "NOTSET")
    if auto_pad not in ("NOTSET", "", "VALID", "SAME_UPPER", "SAME_LOWER"):
        return f"auto_pad {auto_pad!r} is not supported"
    return None


_CONV = {1: F.conv1d, 2: F.conv2d, 3: F.conv3d}
_CONV_T = {1: F.conv_transpose1d, 2: F.conv_transpose2d, 3: F.conv_transpose3d}


@register("Conv", check=_check_auto_pad)
def _conv(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, w, b = inputs[0], inputs[1], opt(inputs, 2)
    n = w.dim() - 2
    if n not in _CONV:
        raise OpUnsupported(f"{n}-D convolution is not supported")
    kernel = list(w.shape[2:])
    strides = list(node.attr("strides", [1] * n))
    dilations = list(node.attr("dilations", [1] * n))
    pads = _spatial_pads(node, list(x.shape[2:]), kernel, strides, dilations)
    if all(p0 == p1 for p0, p1 in pads):
        padding = [p0 for p0, _ in pads]
    else:
        x = F.pad(x, _torch_pad_list(pads))
        padding = [0] * n
    return [_CONV[n](x, w, b, strides, padding, dilations, node.attr("group", 1))]


@register("ConvTranspose", check=_check_auto_pad)
def _conv_transpose(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, w, b = inputs[0], inputs[1], opt(inputs, 2)
    n = w.dim() - 2
    if n not in _CONV_T:
        raise OpUnsupported(f"{n}-D transposed convolution is not supported")
    kernel = list(w.shape[2:])
    strides = list(node.attr("strides", [1] * n))
    dilations = list(node.attr("dilations", [1] * n))
    out_pad = list(node.attr("output_padding", [0] * n))
    in_sizes = list(x.shape[2:])
    full = [(i - 1) * s + (k - 1) * d + 1 + op for i, s, k, d, op in zip(in_sizes, strides, kernel, dilations, out_pad)]
    auto_pad = node.attr("auto_pad", "NOTSET")
    output_shape = node.attr("output_shape")
    if output_shape is not None or auto_pad in ("SAME_UPPER", "SAME_LOWER"):
        target = list(output_shape)[-n:] if output_shape is not None else [i * s for i, s in zip(in_sizes, strides)]
        pads = []
        for f, t in zip(full, target):
            total = f - t if output_shape is not None else max(f - t, 0)  # onnxruntime never pads auto_pad negative
            half = total // 2
            pads.append((half, total - half) if auto_pad == "SAME_UPPER" else (total - half, half))
    elif auto_pad == "VALID":
        pads = [(0, 0)] * n
    else:
        flat = list(node.attr("pads", [0] * (2 * n)))
        pads = [(flat[i], flat[i + n]) for i in range(n)]
    y = _CONV_T[n](x, w, None, strides, 0, 0, node.attr("group", 1), dilations)
    # output_padding rows get no input contribution; then crop the pads (negative = grow with zeros)
    crop = [(-p0, op - p1) for (p0, p1), op in zip(pads, out_pad)]
    if any(c != 0 for pair in crop for c in pair):
        y = F.pad(y, _torch_pad_list(crop))
    if b is not None:
        y = y + b.reshape(1, -1, *([1] * n))
    return [y]


def _pool_check(node: OnnxNode, opset: int) -> str | None:
    reason = _check_auto_pad(node, opset)
    if reason is None and len(node.outputs) > 1 and node.outputs[1]:
        reason = "the Indices output of MaxPool is not supported"
    if reason is None and node.op_type == "AveragePool" and node.attr("ceil_mode", 0):
        reason = "ceil_mode=1 is not supported for AveragePool"
    return reason


@register("MaxPool", "AveragePool", check=_pool_check)
def _pool(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    kernel = list(node.attr("kernel_shape"))
    n = len(kernel)
    strides = list(node.attr("strides", [1] * n))
    dilations = list(node.attr("dilations", [1] * n))
    pads = _spatial_pads(node, list(x.shape[2:]), kernel, strides, dilations)
    ceil_mode = bool(node.attr("ceil_mode", 0))
    if node.op_type == "MaxPool":
        fn = {1: F.max_pool1d, 2: F.max_pool2d, 3: F.max_pool3d}[n]
        if any(p0 != p1 or 2 * p0 > k for (p0, p1), k in zip(pads, kernel)):
            x = F.pad(x, _torch_pad_list(pads), value=-math.inf)
            pads = [(0, 0)] * n
        return [fn(x, kernel, strides, [p0 for p0, _ in pads], dilations, ceil_mode)]
    if any(d != 1 for d in dilations):
        raise OpUnsupported("dilated AveragePool is not supported")
    count_include_pad = bool(node.attr("count_include_pad", 0))
    fn = {1: F.avg_pool1d, 2: F.avg_pool2d, 3: F.avg_pool3d}[n]
    if any(p0 != p1 or 2 * p0 > k for (p0, p1), k in zip(pads, kernel)):
        if not count_include_pad:
            raise OpUnsupported("asymmetric AveragePool padding with count_include_pad=0 is not supported")
        x = F.pad(x, _torch_pad_list(pads))
        pads = [(0, 0)] * n
    return [fn(x, kernel, strides, [p0 for p0, _ in pads], ceil_mode, count_include_pad)]


@register("GlobalAveragePool", "GlobalMaxPool")
def _global_pool(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    dims = tuple(range(2, x.dim()))
    if node.op_type == "GlobalAveragePool":
        return [x.mean(dim=dims, keepdim=True)]
    return [x.amax(dim=dims, keepdim=True)]


# ---------------------------------------------------------------------------------------------------- normalization


@register("InstanceNormalization")
def _instance_norm(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, scale, bias = inputs[0], inputs[1], inputs[2]
    return [F.instance_norm(x, weight=scale, bias=bias, eps=node.attr("epsilon", 1e-5))]


@register("LayerNormalization")
def _layer_norm(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, scale, bias = inputs[0], inputs[1], opt(inputs, 2)
    axis = norm_axis(node.attr("axis", -1), x.dim())
    eps = node.attr("epsilon", 1e-5)
    normalized = tuple(x.shape[axis:])
    wants_stats = any(node.outputs[1:])
    if not wants_stats and tuple(scale.shape) == normalized and (bias is None or tuple(bias.shape) == normalized):
        return [F.layer_norm(x, normalized, scale, bias, eps)]
    dims = tuple(range(axis, x.dim()))
    mean = x.mean(dim=dims, keepdim=True)
    inv_std = torch.rsqrt((x - mean).square().mean(dim=dims, keepdim=True) + eps)
    y = (x - mean) * inv_std * scale
    if bias is not None:
        y = y + bias
    return [y, mean, inv_std]


@register("GroupNormalization")
def _group_norm(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, scale, bias = inputs[0], inputs[1], inputs[2]
    groups = int(node.attr("num_groups"))
    channels = x.shape[1]
    if scale.numel() == groups and groups != channels:  # opset 18-20: one scale/bias per group
        scale = scale.reshape(-1).repeat_interleave(channels // groups)
        bias = bias.reshape(-1).repeat_interleave(channels // groups)
    return [F.group_norm(x, groups, scale.reshape(-1), bias.reshape(-1), node.attr("epsilon", 1e-5))]


def _batch_norm_check(node: OnnxNode, opset: int) -> str | None:
    if node.attr("training_mode", 0) or (opset < 7 and not node.attr("is_test", 0)):
        return "training-mode BatchNormalization is not supported (export the model in eval mode)"
    return None


@register("BatchNormalization", check=_batch_norm_check)
def _batch_norm(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, scale, bias, mean, var = inputs[:5]
    return [F.batch_norm(x, mean, var, scale, bias, False, 0.0, node.attr("epsilon", 1e-5))]


# ---------------------------------------------------------------------------------------------------- casts, constants


def _cast_check(node: OnnxNode, opset: int) -> str | None:
    to = node.attr("to")
    if to not in ONNX_TO_TORCH:
        name = TensorProto.DataType.Name(to) if to in TensorProto.DataType.values() else to
        return f"Cast to {name} is not supported"
    return None


@register("Cast", check=_cast_check)
def _cast(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [inputs[0].to(ctx.onnx_dtype(node.attr("to")))]


@register("CastLike")
def _cast_like(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [inputs[0].to(inputs[1].dtype)]


def _constant_check(node: OnnxNode, opset: int) -> str | None:
    if not {"value", "value_float", "value_floats", "value_int", "value_ints"} & set(node.attributes):
        return "only the value, value_float(s) and value_int(s) forms of Constant are supported"
    return None


@register("Constant", check=_constant_check)
def _constant(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    a = node.attributes
    if "value" in a:
        array = np.asarray(a["value"])
    elif "value_float" in a:
        array = np.asarray(a["value_float"], dtype=np.float32)
    elif "value_floats" in a:
        array = np.asarray(a["value_floats"], dtype=np.float32)
    elif "value_int" in a:
        array = np.asarray(a["value_int"], dtype=np.int64)
    elif "value_ints" in a:
        array = np.asarray(a["value_ints"], dtype=np.int64)
    else:
        raise OpUnsupported("only the value, value_float(s) and value_int(s) forms of Constant are supported")
    return [ctx.constant(array)]


@register("ConstantOfShape")
def _constant_of_shape(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    shape = ints(inputs[0])
    value = node.attr("value")
    device = inputs[0].device
    if value is None:
        return [torch.zeros(shape, dtype=ctx.map_dtype(torch.float32), device=device)]
    array = np.asarray(value).reshape(-1)[:1]
    dtype = ctx.map_dtype(numpy_to_torch(array).dtype)
    return [torch.full(shape, array.item(), dtype=dtype, device=device)]


@register(*RANDOM_OPS)
def _random(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    dtype_attr = node.attr("dtype")
    if node.op_type.endswith("Like"):
        like = inputs[0]
        dtype = ctx.onnx_dtype(dtype_attr) if dtype_attr is not None else like.dtype
        return [torch.zeros(like.shape, dtype=dtype, device=like.device)]
    dtype = ctx.onnx_dtype(dtype_attr if dtype_attr is not None else TensorProto.FLOAT)
    return [torch.zeros(list(node.attr("shape")), dtype=dtype, device=ctx.device)]


@register("Dropout")
def _dropout(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    return [x, torch.ones_like(x, dtype=torch.bool)]


@register("EyeLike")
def _eye_like(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    rows, cols = x.shape
    dtype = ctx.onnx_dtype(node.attr("dtype")) if node.attr("dtype") is not None else x.dtype
    r = torch.arange(rows, device=x.device)[:, None]
    c = torch.arange(cols, device=x.device)[None, :]
    return [(c - r == node.attr("k", 0)).to(dtype)]


@register("Shape")
def _shape(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    shape = list(inputs[0].shape)
    start, end = node.attr("start", 0), node.attr("end")
    return [_shape_tensor(shape[start:end], inputs[0].device)]


@register("Size")
def _size(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [torch.tensor(inputs[0].numel(), dtype=torch.int64, device=inputs[0].device)]


@register("Range")
def _range(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    start, limit, delta = (t.reshape(()) for t in inputs[:3])
    if start.is_floating_point():
        count = int(torch.ceil((limit - start) / delta).item())  # in the tensors' own dtype, like onnxruntime
    else:
        s, lim, d = int(start), int(limit), int(delta)
        count = -((s - lim) // d)  # ceil((lim - s) / d) for ints
    count = max(count, 0)
    steps = torch.arange(count, device=start.device).to(start.dtype)
    return [start + steps * delta]


# ---------------------------------------------------------------------------------------------------- shape ops


@register("Reshape")
def _reshape(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    shape = ints(inputs[1]) if len(inputs) > 1 and inputs[1] is not None else list(node.attr("shape"))
    if not node.attr("allowzero", 0):
        shape = [x.shape[i] if s == 0 else s for i, s in enumerate(shape)]
    return [x.reshape(shape)]


@register("Flatten")
def _flatten(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axis = norm_axis(node.attr("axis", 1), x.dim())
    return [x.reshape(_prod(x.shape[:axis]), _prod(x.shape[axis:]))]


@register("Transpose")
def _transpose(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    perm = node.attr("perm")
    return [x.permute(list(perm) if perm is not None else list(range(x.dim() - 1, -1, -1)))]


def _axes_arg(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext, input_since: int) -> list[int] | None:
    """The axes of Squeeze/Unsqueeze/Reduce*: an attribute before ``input_since``, the second input from it."""
    if ctx.opset >= input_since:
        t = opt(inputs, 1)
        return ints(t) if t is not None else None
    axes = node.attr("axes")
    return list(axes) if axes is not None else None


@register("Squeeze")
def _squeeze(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axes = _axes_arg(node, inputs, ctx, 13)
    if axes is None:
        return [x.reshape([d for d in x.shape if d != 1])]
    drop = {norm_axis(a, x.dim()) for a in axes}
    return [x.reshape([d for i, d in enumerate(x.shape) if i not in drop])]


@register("Unsqueeze")
def _unsqueeze(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axes = _axes_arg(node, inputs, ctx, 13) or []
    rank = x.dim() + len(axes)
    shape = list(x.shape)
    for a in sorted(norm_axis(a, rank) for a in axes):
        shape.insert(a, 1)
    return [x.reshape(shape)]


@register("Concat")
def _concat(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    args = [t for t in inputs if t is not None]
    return [torch.cat(args, dim=norm_axis(node.attr("axis"), args[0].dim()))]


@register("Split")
def _split(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axis = norm_axis(node.attr("axis", 0), x.dim())
    if ctx.opset >= 13:
        t = opt(inputs, 1)
        sizes = ints(t) if present(t) else None
    else:
        sizes = list(node.attr("split")) if node.attr("split") else None
    if sizes is None:
        size = x.shape[axis]
        count = node.attr("num_outputs", len(node.outputs))
        if node.attr("num_outputs") is not None:  # opset 18: the last chunk may be smaller
            chunk = -(-size // count)
            sizes = [chunk] * (count - 1) + [size - chunk * (count - 1)]
        else:
            sizes = [size // count] * count
    return list(torch.split(x, sizes, dim=axis))


@register("Slice")
def _slice(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    if ctx.opset < 10:
        starts, ends = list(node.attr("starts")), list(node.attr("ends"))
        axes = list(node.attr("axes", range(len(starts))))
        steps = [1] * len(starts)
    else:
        starts, ends = ints(inputs[1]), ints(inputs[2])
        axes = ints(inputs[3]) if present(opt(inputs, 3)) else list(range(len(starts)))
        steps = ints(inputs[4]) if present(opt(inputs, 4)) else [1] * len(starts)
    for start, end, axis, step in zip(starts, ends, axes, steps):
        axis = norm_axis(axis, x.dim())
        size = x.shape[axis]
        start = start + size if start < 0 else start
        end = end + size if end < 0 else end
        if step > 0:
            start, end = min(max(start, 0), size), min(max(end, 0), size)
            if step == 1:
                x = x.narrow(axis, start, max(end - start, 0))
            else:
                x = x[(slice(None),) * axis + (slice(start, end, step),)]
        else:
            start, end = min(max(start, 0), size - 1), min(max(end, -1), size - 1)
            index = torch.arange(start, end, step, device=x.device)
            x = x.index_select(axis, index)
    return [x]


def _norm_index(index: Tensor, size: int | Tensor) -> Tensor:
    index = index.long()
    return torch.where(index < 0, index + size, index)


@register("Gather")
def _gather(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, index = inputs[0], inputs[1]
    axis = norm_axis(node.attr("axis", 0), x.dim())
    index = _norm_index(index, x.shape[axis]).to(x.device)
    if index.dim() == 0:
        return [x.index_select(axis, index.reshape(1)).squeeze(axis)]
    out = x.index_select(axis, index.reshape(-1))
    return [out.reshape(*x.shape[:axis], *index.shape, *x.shape[axis + 1:])]


@register("GatherElements")
def _gather_elements(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, index = inputs[0], inputs[1]
    axis = norm_axis(node.attr("axis", 0), x.dim())
    return [torch.gather(x, axis, _norm_index(index, x.shape[axis]))]


def _nd_index(x: Tensor, index: Tensor, batch_dims: int) -> tuple[Tensor, tuple[Tensor, ...], list[int]]:
    """GatherND/ScatterND indexing: (x with flattened batch dims, advanced index tuple, batch-flattened index shape)."""
    k = index.shape[-1]
    batch = _prod(x.shape[:batch_dims])
    xb = x.reshape(batch, *x.shape[batch_dims:])
    ib = index.long().reshape(batch, -1, k)
    sizes = torch.tensor(list(x.shape[batch_dims:batch_dims + k]), dtype=torch.long, device=x.device)
    ib = torch.where(ib < 0, ib + sizes, ib)
    rows = torch.arange(batch, device=x.device)[:, None].expand(batch, ib.shape[1])
    return xb, (rows, *ib.unbind(-1)), list(index.shape[:-1])


@register("GatherND")
def _gather_nd(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, index = inputs[0], inputs[1]
    b = node.attr("batch_dims", 0)
    k = index.shape[-1]
    xb, idx, lead = _nd_index(x, index, b)
    return [xb[idx].reshape(*lead, *x.shape[b + k:])]


_SCATTER_REDUCE = {"add": "sum", "mul": "prod", "max": "amax", "min": "amin"}


@register("ScatterND")
def _scatter_nd(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, index, updates = inputs[0], inputs[1], inputs[2]
    reduction = node.attr("reduction", "none")
    k = index.shape[-1]
    xb, idx, _ = _nd_index(x, index, 0)
    idx = idx[1:]  # no batch dims: drop the row index of the single batch
    xb = xb[0]
    tail = list(x.shape[k:])
    upd = updates.reshape(-1, *tail)
    flat_index = tuple(i.reshape(-1) for i in idx)
    if reduction == "none":
        return [xb.index_put(flat_index, upd)]
    if reduction == "add":
        return [xb.index_put(flat_index, upd, accumulate=True)]
    linear = sum(i * _prod(x.shape[j + 1:k]) for j, i in enumerate(flat_index))
    x2 = xb.reshape(_prod(x.shape[:k]), *tail)
    src = linear.reshape(-1, *([1] * len(tail))).expand_as(upd)
    return [x2.scatter_reduce(0, src, upd, _SCATTER_REDUCE[reduction], include_self=True).reshape(x.shape)]


@register("ScatterElements", "Scatter")
def _scatter_elements(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, index, updates = inputs[0], inputs[1], inputs[2]
    axis = norm_axis(node.attr("axis", 0), x.dim())
    index = _norm_index(index, x.shape[axis])
    reduction = node.attr("reduction", "none")
    if reduction == "none":
        return [torch.scatter(x, axis, index, updates)]
    return [torch.scatter_reduce(x, axis, index, updates, _SCATTER_REDUCE[reduction], include_self=True)]


@register("Expand")
def _expand(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    shape = torch.broadcast_shapes(tuple(x.shape), tuple(ints(inputs[1])))
    return [x.expand(shape)]


@register("Tile")
def _tile(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [inputs[0].repeat(ints(inputs[1]))]


def _pad_index(size: int, begin: int, end: int, mode: str, device: torch.device) -> Tensor:
    """Source indices along one axis for reflect/edge/wrap padding (negative pads crop)."""
    i = torch.arange(-begin, size + end, device=device)
    if mode == "edge":
        return i.clamp(0, size - 1)
    if mode == "wrap":
        return torch.remainder(i, size)
    if size == 1:
        return torch.zeros_like(i)
    period = 2 * (size - 1)  # reflect: mirror without repeating the edge
    j = torch.remainder(i, period)
    return torch.where(j >= size, period - j, j)


def _pad_check(node: OnnxNode, opset: int) -> str | None:
    mode = node.attr("mode", "constant")
    if mode not in ("constant", "reflect", "edge", "wrap"):
        return f"Pad mode {mode!r} is not supported"
    return None


@register("Pad", check=_pad_check)
def _pad(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    rank = x.dim()
    mode = node.attr("mode", "constant")
    if ctx.opset < 11:
        pads, value = list(node.attr("pads")), node.attr("value", 0.0)
        axes = list(range(rank))
    else:
        pads = ints(inputs[1])
        value_t = opt(inputs, 2)
        value = value_t.reshape(-1)[0].item() if present(value_t) else 0
        axes_t = opt(inputs, 3)
        axes = [norm_axis(a, rank) for a in ints(axes_t)] if present(axes_t) else list(range(rank))
    n = len(axes)
    per_axis = [(0, 0)] * rank
    for i, a in enumerate(axes):
        per_axis[a] = (pads[i], pads[i + n])
    if mode == "constant":
        first = next((a for a in range(rank) if per_axis[a] != (0, 0)), rank)
        if first == rank:
            return [x]
        return [F.pad(x, _torch_pad_list(per_axis[first:]), value=value)]
    for a, (begin, end) in enumerate(per_axis):
        if begin or end:
            x = x.index_select(a, _pad_index(x.shape[a], begin, end, mode, x.device))
    return [x]


@register("Trilu")
def _trilu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    k = int(inputs[1].reshape(-1)[0]) if present(opt(inputs, 1)) else 0
    return [torch.triu(x, k) if node.attr("upper", 1) else torch.tril(x, k)]


@register("CumSum")
def _cumsum(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axis = norm_axis(int(inputs[1].reshape(-1)[0]), x.dim())
    reverse, exclusive = node.attr("reverse", 0), node.attr("exclusive", 0)
    if reverse:
        x = x.flip(axis)
    y = torch.cumsum(x, axis, dtype=x.dtype)
    if exclusive:
        zeros = torch.zeros_like(y.narrow(axis, 0, 1))
        y = torch.cat([zeros, y.narrow(axis, 0, y.shape[axis] - 1)], dim=axis)
    return [y.flip(axis) if reverse else y]


@register("NonZero")
def _nonzero(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    if x.dim() == 0:
        x = x.reshape(1)
    return [torch.nonzero(x).transpose(0, 1).contiguous()]


@register("TopK")
def _topk(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    k = int(inputs[1].reshape(-1)[0]) if ctx.opset >= 10 else node.attr("k")
    axis = norm_axis(node.attr("axis", -1), x.dim())
    values, indices = torch.topk(x, k, dim=axis, largest=bool(node.attr("largest", 1)), sorted=True)
    return [values, indices]


@register("OneHot")
def _one_hot(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    index, depth_t, values = inputs[0], inputs[1], inputs[2]
    depth = int(depth_t.reshape(-1)[0])
    rank = index.dim() + 1
    axis = norm_axis(node.attr("axis", -1), rank)
    index = index.long()
    index = torch.where(index < 0, index + depth, index)
    classes = torch.arange(depth, device=index.device).reshape([depth] + [1] * (rank - 1 - axis))
    hot = index.unsqueeze(axis) == classes
    off, on = values.reshape(-1)[0], values.reshape(-1)[1]
    return [torch.where(hot, on, off)]


@register("DepthToSpace")
def _depth_to_space(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    b = node.attr("blocksize")
    n, c, h, w = x.shape
    if node.attr("mode", "DCR") == "DCR":
        y = x.reshape(n, b, b, c // (b * b), h, w).permute(0, 3, 4, 1, 5, 2)
    else:
        y = x.reshape(n, c // (b * b), b, b, h, w).permute(0, 1, 4, 2, 5, 3)
    return [y.reshape(n, c // (b * b), h * b, w * b)]


@register("SpaceToDepth")
def _space_to_depth(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    b = node.attr("blocksize")
    n, c, h, w = x.shape
    y = x.reshape(n, c, h // b, b, w // b, b).permute(0, 3, 5, 1, 2, 4)
    return [y.reshape(n, c * b * b, h // b, w // b)]


# ---------------------------------------------------------------------------------------------------- reductions


def _reduce(fn: Callable[[Tensor, list[int], bool], Tensor], input_since: int) -> OpConverter:
    def convert(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
        x = inputs[0]
        axes = _axes_arg(node, inputs, ctx, input_since)
        if not axes:
            if ctx.opset >= input_since and node.attr("noop_with_empty_axes", 0):
                return [x]
            axes = list(range(x.dim()))
        dims = sorted({norm_axis(a, x.dim()) for a in axes})
        return [fn(x, dims, bool(node.attr("keepdims", 1)))]

    return convert


def _sum(x: Tensor, dims: list[int], keep: bool) -> Tensor:
    return torch.sum(x, dim=dims, keepdim=keep, dtype=x.dtype) if dims else x.clone()


def _prod_reduce(x: Tensor, dims: list[int], keep: bool) -> Tensor:
    for d in sorted(dims, reverse=True):
        x = torch.prod(x, dim=d, keepdim=keep, dtype=x.dtype)
    return x


def _amax(x: Tensor, dims: list[int], keep: bool) -> Tensor:
    return torch.amax(x, dim=dims, keepdim=keep) if dims else x


def _amin(x: Tensor, dims: list[int], keep: bool) -> Tensor:
    return torch.amin(x, dim=dims, keepdim=keep) if dims else x


_REDUCE: dict[str, tuple[Callable[[Tensor, list[int], bool], Tensor], int]] = {
    "ReduceSum": (_sum, 13),
    "ReduceMean": (lambda x, d, k: torch.mean(x, dim=d, keepdim=k) if d else x, 18),
    "ReduceMax": (_amax, 18),
    "ReduceMin": (_amin, 18),
    "ReduceProd": (_prod_reduce, 18),
    "ReduceL1": (lambda x, d, k: _sum(x.abs(), d, k), 18),
    "ReduceL2": (lambda x, d, k: torch.linalg.vector_norm(x, 2, dim=d, keepdim=k) if d else x.abs(), 18),
    "ReduceSumSquare": (lambda x, d, k: _sum(x * x, d, k), 18),
    "ReduceLogSum": (lambda x, d, k: torch.log(_sum(x, d, k)), 18),
    "ReduceLogSumExp": (lambda x, d, k: torch.logsumexp(x, dim=d, keepdim=k) if d else x, 18),
}
for _op, (_fn, _since) in _REDUCE.items():
    register(_op)(_reduce(_fn, _since))


@register("ArgMax", "ArgMin")
def _arg_extreme(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axis = norm_axis(node.attr("axis", 0), x.dim())
    keep = bool(node.attr("keepdims", 1))
    fn = torch.argmax if node.op_type == "ArgMax" else torch.argmin
    if x.dtype == torch.bool:
        x = x.to(torch.uint8)
    if node.attr("select_last_index", 0):
        return [x.shape[axis] - 1 - fn(x.flip(axis), dim=axis, keepdim=keep)]
    return [fn(x, dim=axis, keepdim=keep)]


# ---------------------------------------------------------------------------------------------------- resize


_COORD_MODES = ("half_pixel", "pytorch_half_pixel", "align_corners", "asymmetric", "tf_half_pixel_for_nn",
                "half_pixel_symmetric")
_NEAREST_MODES = ("round_prefer_floor", "round_prefer_ceil", "floor", "ceil")


def _resize_check(node: OnnxNode, opset: int) -> str | None:
    mode = node.attr("mode", "nearest")
    if mode not in ("nearest", "linear", "bilinear", "cubic"):
        return f"Resize mode {mode!r} is not supported"
    if node.op_type == "Resize" and opset >= 11:
        coord = node.attr("coordinate_transformation_mode", "half_pixel")
        if coord not in _COORD_MODES:
            return f"coordinate_transformation_mode {coord!r} is not supported"
        if mode == "nearest" and node.attr("nearest_mode", "round_prefer_floor") not in _NEAREST_MODES:
            return f"nearest_mode {node.attr('nearest_mode')!r} is not supported"
        if node.attr("antialias", 0):
            return "antialias=1 is not supported"
        if node.attr("keep_aspect_ratio_policy", "stretch") != "stretch":
            return "keep_aspect_ratio_policy other than 'stretch' is not supported"
    return None


def _source_coords(coord: str, out_size: int, in_size: int, scale: float) -> Tensor:
    """Float32 source coordinate of each output index along one axis (ONNX Resize's coordinate transform)."""
    x = torch.arange(out_size, dtype=torch.float32)
    s = torch.tensor(scale, dtype=torch.float32)
    if coord == "asymmetric":
        return x / s
    if coord == "tf_half_pixel_for_nn":
        return (x + 0.5) / s
    if coord == "align_corners":
        if out_size == 1:
            return torch.zeros_like(x)
        return x * (in_size - 1) / (out_size - 1)
    if coord == "pytorch_half_pixel" and out_size == 1:
        return torch.zeros_like(x)
    if coord == "half_pixel_symmetric":
        adjustment = out_size / (scale * in_size)
        offset = in_size / 2 * (1 - adjustment)
        return offset + (x + 0.5) / s - 0.5
    return (x + 0.5) / s - 0.5  # half_pixel, pytorch_half_pixel


def _cubic_weights(t: Tensor, a: float) -> Tensor:
    """(n, 4) cubic convolution weights for taps at floor(c) - 1 .. floor(c) + 2, t = c - floor(c)."""
    d = torch.stack([1 + t, t, 1 - t, 2 - t], dim=-1).abs()
    near = ((a + 2) * d - (a + 3)) * d * d + 1
    far = ((a * d - 5 * a) * d + 8 * a) * d - 4 * a
    return torch.where(d <= 1, near, torch.where(d < 2, far, torch.zeros_like(d)))


def _resize_axis(x: Tensor, axis: int, out_size: int, scale: float, mode: str, coord: str, nearest: str,
                 cubic_a: float, exclude_outside: bool) -> Tensor:
    in_size = x.shape[axis]
    c = _source_coords(coord, out_size, in_size, scale)
    shape = [1] * x.dim()
    shape[axis] = out_size
    if mode == "nearest":
        if nearest == "round_prefer_floor":
            i = torch.ceil(c - 0.5)
        elif nearest == "round_prefer_ceil":
            i = torch.floor(c + 0.5)
        elif nearest == "floor":
            i = torch.floor(c)
        elif nearest == "ceil":
            i = torch.ceil(c)
        else:  # "simple" (opset < 11): truncate when upsampling, ceil when downsampling
            i = torch.ceil(c) if scale < 1 else torch.trunc(c)
        index = i.clamp(0, in_size - 1).long()
        if out_size % in_size == 0 and torch.equal(index, torch.arange(out_size) // (out_size // in_size)):
            # integer-factor repeat (e.g. SD's 2x nearest upsample): a broadcast, whose backward is a plain sum
            factor = out_size // in_size
            if factor == 1:
                return x
            y = x.unsqueeze(axis + 1).expand(*x.shape[:axis + 1], factor, *x.shape[axis + 1:])
            return y.reshape(*x.shape[:axis], out_size, *x.shape[axis + 1:])
        return x.index_select(axis, index.to(x.device))
    if mode in ("linear", "bilinear"):
        c = c.clamp(0, in_size - 1)
        i0 = torch.floor(c).long()
        i1 = (i0 + 1).clamp(max=in_size - 1)
        w1 = (c - i0).to(x.dtype)
        if out_size == in_size and torch.all(w1 == 0) and torch.equal(i0, torch.arange(in_size)):
            return x
        w1 = w1.to(x.device).reshape(shape)
        return x.index_select(axis, i0.to(x.device)) * (1 - w1) + x.index_select(axis, i1.to(x.device)) * w1
    base = torch.floor(c)
    w = _cubic_weights(c - base, cubic_a)  # (out, 4)
    taps = base.long()[:, None] + torch.arange(-1, 3)[None, :]
    if exclude_outside:
        w = torch.where((taps >= 0) & (taps < in_size), w, torch.zeros_like(w))
        w = w / w.sum(dim=1, keepdim=True)
    taps = taps.clamp(0, in_size - 1)
    w = w.to(device=x.device, dtype=x.dtype)
    out = 0
    for j in range(4):
        out = out + x.index_select(axis, taps[:, j].to(x.device)) * w[:, j].reshape(shape)
    return out


@register("Resize", "Upsample", check=_resize_check)
def _resize(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    rank = x.dim()
    mode = node.attr("mode", "nearest")
    sizes: list[int] | None = None
    if node.op_type == "Upsample" or ctx.opset < 11:  # Upsample-7/9, Resize-10: X, scales; asymmetric
        scales = list(node.attr("scales")) if node.attr("scales") is not None else floats(inputs[1])
        coord, nearest = "asymmetric", "simple"
        axes = list(range(rank))
    else:
        coord = node.attr("coordinate_transformation_mode", "half_pixel")
        nearest = node.attr("nearest_mode", "round_prefer_floor")
        axes = [norm_axis(a, rank) for a in node.attr("axes", range(rank))]
        scales_t, sizes_t = opt(inputs, 2), opt(inputs, 3)
        scales = floats(scales_t) if present(scales_t) else None
        sizes = ints(sizes_t) if present(sizes_t) else None
        if scales is None and sizes is None:
            raise OpUnsupported("Resize needs scales or sizes")
    for i, axis in enumerate(axes):
        in_size = x.shape[axis]
        if sizes is not None:
            out_size = sizes[i]
            scale = float(np.float32(out_size) / np.float32(in_size))
        else:
            scale = scales[i]
            out_size = int(np.float32(scale) * np.float32(in_size))
        if out_size == in_size and scale == 1.0 and coord != "tf_half_pixel_for_nn":
            continue
        x = _resize_axis(x, axis, out_size, scale, mode, coord, nearest, node.attr("cubic_coeff_a", -0.75),
                         bool(node.attr("exclude_outside", 0)))
    return [x]
