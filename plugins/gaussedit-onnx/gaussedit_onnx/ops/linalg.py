"""Linear algebra, convolution, pooling and normalization converters."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit_onnx.ops.core import (
    OnnxNode,
    OpContext,
    OpUnsupported,
    norm_axis,
    opt,
    register,
    torch_pad_list,
)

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


def _spatial_pads(
    node: OnnxNode, in_sizes: Sequence[int], kernel: Sequence[int], strides: Sequence[int], dilations: Sequence[int]
) -> list[tuple[int, int]]:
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
        x = F.pad(x, torch_pad_list(pads))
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
        y = F.pad(y, torch_pad_list(crop))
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
            x = F.pad(x, torch_pad_list(pads), value=-math.inf)
            pads = [(0, 0)] * n
        return [fn(x, kernel, strides, [p0 for p0, _ in pads], dilations, ceil_mode)]
    if any(d != 1 for d in dilations):
        raise OpUnsupported("dilated AveragePool is not supported")
    count_include_pad = bool(node.attr("count_include_pad", 0))
    fn = {1: F.avg_pool1d, 2: F.avg_pool2d, 3: F.avg_pool3d}[n]
    if any(p0 != p1 or 2 * p0 > k for (p0, p1), k in zip(pads, kernel)):
        if not count_include_pad:
            raise OpUnsupported("asymmetric AveragePool padding with count_include_pad=0 is not supported")
        x = F.pad(x, torch_pad_list(pads))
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
