"""Where a concept's weights live in an ONNX export, found by graph structure: the text encoder's token-embedding
table and the UNet's cross-attention key/value projections (see :mod:`gaussedit_onnx.concepts` for the rules)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError

if TYPE_CHECKING:
    import onnx


ID_PATH_OPS = frozenset({"Cast", "CastLike", "Reshape", "Unsqueeze", "Squeeze", "Flatten", "Identity", "Expand"})
"""Ops between the ``input_ids`` graph input and the token-embedding Gather's indices (data input only)."""


CONTEXT_PATH_OPS = ID_PATH_OPS | {"Transpose", "Tile", "Dropout"}
"""Shape-preserving ops allowed between ``encoder_hidden_states`` and a cross-attention projection."""


CROSS_ATTENTION_LAYERS = ("attn2.to_k", "attn2.to_v")
"""Module-path endings of the cross-attention projections a concept may fine-tune."""


SCOPE_ROOTS = ("down_blocks", "mid_block", "up_blocks", "input_blocks", "middle_block", "output_blocks")
"""First module of a UNet's block paths (diffusers, then ldm/MVDream); scopes above them (wrappers) are dropped."""


REEXPORT_HINT = (
    "re-export the UNet with the legacy exporter (torch.onnx.export(..., dynamo=False)) so node names keep module "
    "scopes, or see docs/concepts.md"
)


_MAX_WALK = 64


# ---------------------------------------------------------------------------------------------- graph helpers
def _producers(graph: onnx.GraphProto) -> dict[str, onnx.NodeProto]:
    return {out: node for node in graph.node for out in node.output if out}


def _consumers(graph: onnx.GraphProto) -> dict[str, list[onnx.NodeProto]]:
    readers: dict[str, list[onnx.NodeProto]] = {}
    for node in graph.node:
        for name in node.input:
            if name:
                readers.setdefault(name, []).append(node)
    return readers


def _derives_from(value: str, source: str, producers: Mapping[str, onnx.NodeProto], ops: frozenset[str]) -> bool:
    """Whether ``value`` is ``source`` or comes from it through ``ops`` (following each op's data input)."""
    for _ in range(_MAX_WALK):
        if value == source:
            return True
        node = producers.get(value)
        if node is None or node.op_type not in ops or not node.input:
            return False
        value = node.input[0]
    return False


def _attribute(node: onnx.NodeProto, name: str, default: Any = None) -> Any:
    from onnx import helper

    for attr in node.attribute:
        if attr.name == name:
            return helper.get_attribute_value(attr)
    return default


def _np_dtype(elem_type: int) -> np.dtype:
    from onnx import helper

    return np.dtype(helper.tensor_dtype_to_np_dtype(elem_type))


def _graph_input(model: onnx.ModelProto, name: str, what: str) -> None:
    names = [i.name for i in model.graph.input]
    if name not in names:
        raise ConfigError(
            f"{what} has no graph input {name!r} (its inputs: {', '.join(names) or 'none'}); "
            "export it with the standard input names (docs/models.md)"
        )


def module_path(node_name: str) -> str | None:
    """The module path of a node named by the legacy exporter, or None when the name carries no scope.

    ``/mid_block/attentions.0/transformer_blocks.0/attn2/to_k/MatMul`` -> ``mid_block.attentions.0.
    transformer_blocks.0.attn2.to_k``; wrapper scopes above the UNet's blocks (``/unet/...``) are dropped.
    """
    parts = [p for p in node_name.split("/") if p]
    if len(parts) < 2:
        return None
    scope = parts[:-1]
    for i, part in enumerate(scope):
        if part.split(".")[0] in SCOPE_ROOTS:
            scope = scope[i:]
            break
    return ".".join(scope)


# ---------------------------------------------------------------------------------------------- token table
def find_token_embedding(model: onnx.ModelProto) -> str:
    """The initializer name of a text encoder's token-embedding table (V, D), found by graph structure.

    It is the data input of the ``Gather`` whose indices come from the ``input_ids`` graph input (directly or
    through Cast/Reshape/Unsqueeze ...). External data need not be loaded.

    Raises:
        ConfigError: no such Gather (or several reading different tables).
    """
    _graph_input(model, "input_ids", "the text encoder")
    inits = {t.name: t for t in model.graph.initializer}
    producers = _producers(model.graph)
    found: list[str] = []
    for node in model.graph.node:
        if node.op_type != "Gather" or len(node.input) < 2 or int(_attribute(node, "axis", 0)) != 0:
            continue
        table = inits.get(node.input[0])
        if table is None or len(table.dims) != 2 or _np_dtype(table.data_type).kind != "f":
            continue
        if _derives_from(node.input[1], "input_ids", producers, ID_PATH_OPS) and table.name not in found:
            found.append(table.name)
    if not found:
        raise ConfigError(
            "the text encoder has no token-embedding lookup: looked for a Gather (axis 0) of a 2-D float "
            "initializer (V, D) indexed by the input_ids input (directly or through Cast/Reshape/Unsqueeze); "
            "re-export the text encoder with its embedding table as an initializer"
        )
    if len(found) > 1:
        raise ConfigError(
            f"the text encoder looks up input_ids in several tables ({', '.join(found)}); "
            "gaussedit cannot tell which one is the token embedding"
        )
    return found[0]


# ---------------------------------------------------------------------------------------------- cross-attention
@dataclass(frozen=True)
class Projection:
    """Where one cross-attention projection's weight lives in a UNet graph.

    Attributes:
        path: diffusers module path (``mid_block.attentions.0.transformer_blocks.0.attn2.to_k``).
        node: the MatMul/Gemm node's name.
        initializer: the initializer holding the weight.
        layout: "in_out" (the initializer is Wᵀ (in, out): ``MatMul(x, Wᵀ)``) or "out_in" (W (out, in):
            ``MatMul(x, Transpose(W))``, ``Gemm(x, W, transB=1)``).
        out_features, in_features: W's shape (out, in), as ``nn.Linear.weight`` holds it.
        dtype: the initializer's numpy dtype.
        direct: the initializer feeds the MatMul/Gemm itself (no Transpose/Cast node in between).
    """

    path: str
    node: str
    initializer: str
    layout: str
    out_features: int
    in_features: int
    dtype: np.dtype
    direct: bool = True

    def check(self, weight: Tensor, where: str) -> None:
        """A ConfigError unless ``weight`` is (out_features, in_features)."""
        if tuple(weight.shape) != (self.out_features, self.in_features):
            raise ConfigError(
                f"{where}: weight of {self.path} is {tuple(weight.shape)}; this UNet's is "
                f"({self.out_features}, {self.in_features}) (out, in); learn the concept on this model"
            )

    def graph_tensor(self, weight: Tensor) -> Tensor:
        """(out, in) -> the initializer's layout (differentiable, no cast)."""
        return weight.t() if self.layout == "in_out" else weight

    def graph_value(self, weight: Tensor) -> np.ndarray:
        """(out, in) -> a contiguous array in the initializer's layout and dtype (for onnxruntime)."""
        array = self.graph_tensor(weight.detach().cpu().to(torch.float32)).numpy()
        return np.ascontiguousarray(array.astype(self.dtype))

    def weight(self, value: Tensor) -> Tensor:
        """The initializer's value -> (out, in) float32."""
        w = value.detach().to(torch.float32)
        return (w.t() if self.layout == "in_out" else w).contiguous()


@dataclass
class CrossAttentionMap:
    """The result of scanning a UNet graph: mapped projections, why scoped nodes were refused, unscoped ones."""

    projections: dict[str, Projection]
    rejected: dict[str, str]
    unscoped: int
    label: str

    def resolve(self, weights: Mapping[str, Tensor], what: str) -> list[tuple[Projection, Tensor]]:
        """(projection, weight) per path, shapes checked; ONE ConfigError naming the first unmapped layer."""
        out = []
        for path in sorted(weights):
            projection = self.projections.get(path)
            if projection is None:
                raise ConfigError(
                    f"{what}: cross-attention layer {path!r} cannot be mapped to {self.label} "
                    f"({self._why(path)}); {REEXPORT_HINT}"
                )
            weight = torch.as_tensor(weights[path])
            projection.check(weight, what)
            out.append((projection, weight))
        return out

    def _why(self, path: str) -> str:
        if path in self.rejected:
            return self.rejected[path]
        if not path.endswith(CROSS_ATTENTION_LAYERS):
            return f"only {' and '.join(CROSS_ATTENTION_LAYERS)} projections can be replaced"
        if self.projections:
            first = next(iter(self.projections))
            return f"no node with that scope; it has {len(self.projections)} others, e.g. {first}"
        return self.why_none()

    def why_none(self) -> str:
        """Why no projection was mapped (for messages)."""
        if self.unscoped:
            return f"its {self.unscoped} projections of encoder_hidden_states have node names without module scopes"
        if self.rejected:
            path, reason = next(iter(self.rejected.items()))
            return f"{path}: {reason}"
        return "no cross-attention projection of encoder_hidden_states was found"


def _resolve_weight(
    node: onnx.NodeProto, inits: Mapping[str, Any], producers: Mapping[str, onnx.NodeProto]
) -> tuple[str, bool, list[onnx.NodeProto]] | str:
    """(initializer, holds (out, in), nodes between it and ``node``) of a MatMul/Gemm weight, or why not."""
    out_in = False
    if node.op_type == "Gemm":
        if int(_attribute(node, "transA", 0)) or float(_attribute(node, "alpha", 1.0)) != 1.0:
            return "its Gemm has transA or alpha != 1"
        if len(node.input) > 2 and node.input[2]:
            return "its Gemm has a bias (Custom Diffusion's K/V projections have none)"
        out_in = bool(int(_attribute(node, "transB", 0)))
    name, chain = node.input[1], []
    for _ in range(8):
        if name in inits:
            return name, out_in, chain
        producer = producers.get(name)
        if producer is None:
            return "its weight is not an initializer"
        if producer.op_type == "Transpose":
            perm = list(_attribute(producer, "perm", []) or [])
            if perm not in ([], [1, 0]):
                return f"its weight goes through Transpose(perm={perm})"
            out_in = not out_in
        elif producer.op_type not in ("Cast", "Identity"):
            return f"its weight is computed by a {producer.op_type} node"
        chain.append(producer)
        name = producer.input[0]
    return "its weight is computed by a chain of nodes"


def scan_cross_attention(unet: onnx.ModelProto, label: str = "the UNet") -> CrossAttentionMap:
    """Scan a UNet graph for its cross-attention K/V projections (see :func:`find_cross_attention_projections`)."""
    _graph_input(unet, "encoder_hidden_states", label)
    graph = unet.graph
    inits = {t.name: t for t in graph.initializer}
    producers, consumers = _producers(graph), _consumers(graph)
    found: dict[str, list[tuple[onnx.NodeProto, tuple[str, bool, list[onnx.NodeProto]]]]] = {}
    rejected: dict[str, str] = {}
    unscoped = 0
    for node in graph.node:
        if node.op_type not in ("MatMul", "Gemm") or len(node.input) < 2:
            continue
        from_text = _derives_from(node.input[0], "encoder_hidden_states", producers, CONTEXT_PATH_OPS)
        path = module_path(node.name)
        if path is None or not path.endswith(CROSS_ATTENTION_LAYERS):
            if from_text and path is None:
                unscoped += 1
            continue
        if not from_text:
            rejected.setdefault(path, f"node {node.name!r} does not read encoder_hidden_states")
            continue
        resolved = _resolve_weight(node, inits, producers)
        if isinstance(resolved, str):
            rejected[path] = f"node {node.name!r}: {resolved}"
            continue
        found.setdefault(path, []).append((node, resolved))
    projections: dict[str, Projection] = {}
    for path, entries in found.items():
        node, (name, out_in, _) = entries[0]
        if any(e[1][:2] != (name, out_in) for e in entries[1:]):
            rejected[path] = "several nodes with different weights have this scope"
            continue
        readers = {id(n) for e in entries for n in [e[0], *e[1][2]]}
        others = [n.name for n in consumers.get(name, []) if id(n) not in readers]
        others += [
            n.name
            for e in entries
            for c in e[1][2]
            for out in c.output
            for n in consumers.get(out, [])
            if id(n) not in readers
        ]
        if others:
            rejected[path] = f"its weight {name!r} is also read by {others[0]!r}"
            continue
        dims = tuple(int(d) for d in inits[name].dims)
        dtype = _np_dtype(inits[name].data_type)
        if len(dims) != 2 or dtype.kind != "f":
            rejected[path] = f"its weight {name!r} is {dims} {dtype.name}, not a float matrix"
            continue
        out_features, in_features = dims if out_in else dims[::-1]
        projections[path] = Projection(
            path,
            node.name,
            name,
            "out_in" if out_in else "in_out",
            out_features,
            in_features,
            dtype,
            direct=not entries[0][1][2],
        )
    for path in projections:
        rejected.pop(path, None)
    return CrossAttentionMap(dict(sorted(projections.items())), rejected, unscoped, label)


def find_cross_attention_projections(unet: onnx.ModelProto) -> dict[str, Projection]:
    """Cross-attention K/V projections of a UNet graph by diffusers module path (see the module docstring).

    A projection is a MatMul/Gemm whose node scope ends in ``attn2/to_k`` or ``attn2/to_v``, whose data input is
    derived from ``encoder_hidden_states`` through shape-preserving ops, and whose weight is a 2-D float
    initializer (possibly through Transpose/Cast) read by nothing else. External data need not be loaded.
    """
    return scan_cross_attention(unet).projections
