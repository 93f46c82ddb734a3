"""Casts, constants, shapes and the shape/indexing converters (Reshape, Slice, Gather, Scatter, ...)."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from onnx import TensorProto
from torch import Tensor

from gaussedit_onnx.ops.core import (
    ONNX_TO_TORCH,
    RANDOM_OPS,
    OnnxNode,
    OpContext,
    OpUnsupported,
    _prod,
    _shape_tensor,
    axes_arg,
    ints,
    norm_axis,
    numpy_to_torch,
    opt,
    present,
    register,
    torch_pad_list,
)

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


@register("Squeeze")
def _squeeze(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axes = axes_arg(node, inputs, ctx, 13)
    if axes is None:
        return [x.reshape([d for d in x.shape if d != 1])]
    drop = {norm_axis(a, x.dim()) for a in axes}
    return [x.reshape([d for i, d in enumerate(x.shape) if i not in drop])]


@register("Unsqueeze")
def _unsqueeze(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x = inputs[0]
    axes = axes_arg(node, inputs, ctx, 13) or []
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
    return [out.reshape(*x.shape[:axis], *index.shape, *x.shape[axis + 1 :])]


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
    sizes = torch.tensor(list(x.shape[batch_dims : batch_dims + k]), dtype=torch.long, device=x.device)
    ib = torch.where(ib < 0, ib + sizes, ib)
    rows = torch.arange(batch, device=x.device)[:, None].expand(batch, ib.shape[1])
    return xb, (rows, *ib.unbind(-1)), list(index.shape[:-1])


@register("GatherND")
def _gather_nd(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, index = inputs[0], inputs[1]
    b = node.attr("batch_dims", 0)
    k = index.shape[-1]
    xb, idx, lead = _nd_index(x, index, b)
    return [xb[idx].reshape(*lead, *x.shape[b + k :])]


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
    linear = sum(i * _prod(x.shape[j + 1 : k]) for j, i in enumerate(flat_index))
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
        return [F.pad(x, torch_pad_list(per_axis[first:]), value=value)]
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
