"""Node patterns the torch twin evaluates as one torch op: the exporter's decompositions of GroupNorm and SiLU.

``torch.onnx.export`` (opset < 18) writes ``F.group_norm`` as five nodes and ``F.silu`` as two:

* GroupNorm: ``Reshape(x, [0, G, -1])`` -> ``InstanceNormalization(·, ones(G), zeros(G))`` ->
  ``Reshape(·, Shape(x))`` [-> ``Mul(·, γ (C, 1, 1))`` -> ``Add(·, β (C, 1, 1))``];
* SiLU: ``Sigmoid(x)`` -> ``Mul(x, ·)`` (either operand order).

Evaluated node by node, each piece keeps its own tensors for the backward and runs its own kernel (a 512² VAE
encoder's backward spends a third of its time there); :func:`fuse` replaces each match by one node that
``F.group_norm`` / ``F.silu`` evaluate, with the same inputs and the last node's output name, so the rest of the
graph, :func:`~gaussedit_onnx.twin.check_twin`'s node-by-node localisation and initializer overrides are
unchanged. A match needs every intermediate value to have the pattern's node as its only reader and the
constants to have the values above; anything else is left as it is. The fused converters check the shapes at
run time and fall back to the decomposed arithmetic when ``C`` is not a multiple of ``G`` or γ/β are not
per-channel, so a fused twin computes what the graph says for any input (to float rounding: the fused kernels
sum in another order, well inside the twin check's 1e-4).

The fused op types (:data:`FUSED_OPS`) live in the twin's own converter table, not in the ONNX op registry:
they are not ONNX ops.
"""

from __future__ import annotations

import dataclasses
from collections import defaultdict
from typing import Callable

import numpy as np
import torch.nn.functional as F
from torch import Tensor

from gaussedit_onnx.ops import OnnxNode, OpContext

ValueOf = Callable[[str], "np.ndarray | None"]
"""Name -> the constant's value (a Constant node output or an initializer), None when not a constant."""


def _group_norm(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    x, gamma, beta = inputs[0], inputs[1] if len(inputs) > 1 else None, inputs[2] if len(inputs) > 2 else None
    groups, eps = int(node.attr("groups")), float(node.attr("epsilon"))
    channels = x.shape[1]
    per_channel = all(t is None or t.numel() == channels for t in (gamma, beta))
    if channels % groups == 0 and per_channel and x.dim() >= 3:
        w = None if gamma is None else gamma.reshape(-1)
        b = None if beta is None else beta.reshape(-1)
        return [F.group_norm(x, groups, w, b, eps)]
    y = F.instance_norm(x.reshape(x.shape[0], groups, -1), eps=eps).reshape(x.shape)
    if gamma is not None:
        y = y * gamma
    if beta is not None:
        y = y + beta
    return [y]


def _silu(node: OnnxNode, inputs: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
    return [F.silu(inputs[0])]


FUSED_OPS = {"gaussedit.GroupNorm": _group_norm, "gaussedit.SiLU": _silu}
"""The converters of the fused op types."""


def _is_filled(value: np.ndarray | None, fill: float, size: int | None = None) -> bool:
    return value is not None and value.size > 0 and (size is None or value.size == size) and bool(np.all(value == fill))


def _per_channel(value: np.ndarray | None) -> bool:
    """A (C, 1, 1)-like constant (one value per channel of an NCHW tensor)."""
    return value is not None and value.ndim >= 2 and all(d == 1 for d in value.shape[1:])


GROUP_NORM_OPS = frozenset({"Reshape", "InstanceNormalization", "Shape", "Mul", "Add"})
SILU_OPS = frozenset({"Sigmoid", "Mul"})
"""The op types each pattern is made of."""


def fuse(
    nodes: list[OnnxNode], value_of: ValueOf, keep: set[str], overridden: set[str] = frozenset()
) -> tuple[list[OnnxNode], dict[str, int]]:
    """``nodes`` with the patterns of the module docstring replaced by fused nodes, re-indexed.

    Args:
        nodes: the graph's nodes in order.
        value_of: constant lookup (see :data:`ValueOf`).
        keep: values that must stay visible (graph outputs): an intermediate among them blocks a match.
        overridden: op types whose converter the caller replaced: a pattern made of one of them is not fused
            (the caller's converter must run).

    Returns:
        (new nodes, count of each fused op type).
    """
    readers: dict[str, list[int]] = defaultdict(list)
    for node in nodes:
        for name in node.inputs:
            if name:
                readers[name].append(node.index)
    producer = {o: n for n in nodes for o in n.outputs if o}

    def only_reader(value: str, op_type: str) -> OnnxNode | None:
        ids = readers.get(value, [])
        if len(ids) != 1 or value in keep:
            return None
        node = nodes[ids[0]]
        return node if node.op_type == op_type else None

    removed: set[int] = set()
    replaced: dict[int, OnnxNode] = {}
    counts: dict[str, int] = defaultdict(int)
    for node in nodes:
        if node.index in removed:
            continue
        if node.op_type == "InstanceNormalization" and not GROUP_NORM_OPS & overridden:
            match = _match_group_norm(node, nodes, producer, value_of, only_reader, readers)
            if match is not None:
                fused, dropped = match
                if not dropped & (removed | set(replaced)):
                    removed |= dropped
                    replaced[max(dropped | {node.index})] = fused
                    counts[fused.op_type] += 1
        elif node.op_type == "Sigmoid" and not SILU_OPS & overridden:
            x, s = node.inputs[0], node.outputs[0]
            mul = only_reader(s, "Mul")
            if mul is not None and set(mul.inputs) == {x, s} and mul.index not in removed:
                removed |= {node.index, mul.index}
                replaced[mul.index] = OnnxNode(0, mul.name, "gaussedit.SiLU", "", (x,), mul.outputs, {})
                counts["gaussedit.SiLU"] += 1
    out: list[OnnxNode] = []
    for node in nodes:
        if node.index in replaced:
            out.append(replaced[node.index])
        elif node.index not in removed:
            out.append(node)
    return [dataclasses.replace(n, index=i) for i, n in enumerate(out)], dict(counts)


def _match_group_norm(
    norm: OnnxNode,
    nodes: list[OnnxNode],
    producer: dict[str, OnnxNode],
    value_of: ValueOf,
    only_reader: Callable[[str, str], OnnxNode | None],
    readers: dict[str, list[int]],
) -> tuple[OnnxNode, set[int]] | None:
    first = producer.get(norm.inputs[0])
    if first is None or first.op_type != "Reshape" or only_reader(first.outputs[0], "InstanceNormalization") is None:
        return None
    target = value_of(first.inputs[1])
    if target is None or target.shape != (3,) or int(target[0]) != 0 or int(target[2]) != -1 or target[1] < 1:
        return None
    groups = int(target[1])
    if not (_is_filled(value_of(norm.inputs[1]), 1.0, groups) and _is_filled(value_of(norm.inputs[2]), 0.0, groups)):
        return None
    x = first.inputs[0]
    back = only_reader(norm.outputs[0], "Reshape")
    if back is None:
        return None
    shape = producer.get(back.inputs[1])
    if shape is None or shape.op_type != "Shape" or shape.inputs[0] != x or shape.attributes:
        return None
    dropped = {first.index, norm.index, back.index}
    if readers.get(shape.outputs[0], []) == [back.index]:
        dropped.add(shape.index)
    inputs: tuple[str, ...] = (x,)
    last = back
    mul = only_reader(back.outputs[0], "Mul")
    if mul is not None:
        gamma = next((n for n in mul.inputs if n != back.outputs[0]), "")
        add = only_reader(mul.outputs[0], "Add")
        beta = next((n for n in add.inputs if n != mul.outputs[0]), "") if add is not None else ""
        if _per_channel(value_of(gamma)) and add is not None and _per_channel(value_of(beta)):
            inputs, last = (x, gamma, beta), add
            dropped |= {mul.index, add.index}
    eps = float(norm.attr("epsilon", 1e-5))
    fused = OnnxNode(0, last.name, "gaussedit.GroupNorm", "", inputs, last.outputs, {"groups": groups, "epsilon": eps})
    return fused, dropped
