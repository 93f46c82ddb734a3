"""Elementwise arithmetic, comparison, logic and activation converters."""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit_onnx.ops.core import (
    OnnxNode,
    OpContext,
    OpConverter,
    _prod,
    norm_axis,
    opt,
    present,
    register,
)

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
