"""The op registry of the torch twin: :data:`OPS`, :func:`register`, the node and context records, helpers.

See :mod:`gaussedit_onnx.ops` for the converter conventions."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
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


def torch_pad_list(pads: Sequence[tuple[int, int]]) -> list[int]:
    """Per-axis (begin, end) pairs for the trailing axes -> ``F.pad``'s last-axis-first flat list."""
    flat: list[int] = []
    for begin, end in reversed(list(pads)):
        flat += [begin, end]
    return flat


def axes_arg(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext, input_since: int) -> list[int] | None:
    """The axes of Squeeze/Unsqueeze/Reduce*: an attribute before ``input_since``, the second input from it."""
    if ctx.opset >= input_since:
        t = opt(inputs, 1)
        return ints(t) if t is not None else None
    axes = node.attr("axes")
    return list(axes) if axes is not None else None
