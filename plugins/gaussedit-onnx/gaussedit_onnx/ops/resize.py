"""Resize and Upsample converters (nearest, linear and cubic, every coordinate mode)."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from gaussedit_onnx.ops.core import (
    OnnxNode,
    OpContext,
    OpUnsupported,
    floats,
    ints,
    norm_axis,
    opt,
    present,
    register,
)

# ---------------------------------------------------------------------------------------------------- resize


_COORD_MODES = (
    "half_pixel",
    "pytorch_half_pixel",
    "align_corners",
    "asymmetric",
    "tf_half_pixel_for_nn",
    "half_pixel_symmetric",
)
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
    if coord == "align_corners":  # ONNX's resized length is in_size * scale (not the rounded output size)
        length = in_size * float(scale)
        if out_size == 1 or length == 1:
            return torch.zeros_like(x)
        return (x.double() * (in_size - 1) / (length - 1)).float()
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


def _resize_axis(
    x: Tensor,
    axis: int,
    out_size: int,
    scale: float,
    mode: str,
    coord: str,
    nearest: str,
    cubic_a: float,
    exclude_outside: bool,
) -> Tensor:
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
            y = x.unsqueeze(axis + 1).expand(*x.shape[: axis + 1], factor, *x.shape[axis + 1 :])
            return y.reshape(*x.shape[:axis], out_size, *x.shape[axis + 1 :])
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
        x = _resize_axis(
            x,
            axis,
            out_size,
            scale,
            mode,
            coord,
            nearest,
            node.attr("cubic_coeff_a", -0.75),
            bool(node.attr("exclude_outside", 0)),
        )
    return [x]
