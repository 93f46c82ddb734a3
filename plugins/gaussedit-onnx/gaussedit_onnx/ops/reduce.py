"""Reduction converters (ReduceSum, ReduceMean, ArgMax, ...)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from gaussedit_onnx.ops.core import (
    OnnxNode,
    OpContext,
    OpConverter,
    axes_arg,
    norm_axis,
    register,
)

# ---------------------------------------------------------------------------------------------------- reductions


def _reduce(fn: Callable[[Tensor, list[int], bool], Tensor], input_since: int) -> OpConverter:
    def convert(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
        x = inputs[0]
        axes = axes_arg(node, inputs, ctx, input_since)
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


def _empty_reduction(x: Tensor, dims: list[int], keep: bool, largest: bool) -> Tensor:
    """ReduceMax/ReduceMin over an empty axis: the identity of the reduction (ONNX: -inf / +inf for floats, the
    dtype's lowest / highest value for integers, False / True for booleans)."""
    shape = [1 if d in dims else n for d, n in enumerate(x.shape)] if keep else [
        n for d, n in enumerate(x.shape) if d not in dims
    ]
    if x.dtype == torch.bool:
        fill: float | bool = not largest
    elif x.is_floating_point():
        fill = float("-inf") if largest else float("inf")
    else:
        info = torch.iinfo(x.dtype)
        fill = info.min if largest else info.max
    return torch.full(shape, fill, dtype=x.dtype, device=x.device)


def _amax(x: Tensor, dims: list[int], keep: bool) -> Tensor:
    if dims and any(x.shape[d] == 0 for d in dims):
        return _empty_reduction(x, [d % x.dim() for d in dims], keep, largest=True)
    return torch.amax(x, dim=dims, keepdim=keep) if dims else x


def _amin(x: Tensor, dims: list[int], keep: bool) -> Tensor:
    if dims and any(x.shape[d] == 0 for d in dims):
        return _empty_reduction(x, [d % x.dim() for d in dims], keep, largest=False)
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
