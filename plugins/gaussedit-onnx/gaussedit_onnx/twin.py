"""The torch twin of an ONNX graph: evaluate an ONNX model with torch ops, so that gradients flow through it.

onnxruntime computes no gradients. :class:`OnnxTwin` is a ``torch.nn.Module`` that walks the graph's nodes in
order and evaluates each with the converter registered for its op type in :data:`gaussedit_onnx.ops.OPS`, with
the weights taken from the graph's initializers. d(output)/d(input) (and, with ``trainable=True``, d(output)/d(weight))
then come from torch autograd. :func:`~gaussedit_onnx.twin_check.check_twin` compares a twin with onnxruntime on the same feeds and, when they
disagree, names the first node whose output differs.

Conventions:

- The model comes with its external data loaded (``onnx.load(path)`` reads ``model.onnx_data`` / ``weights.pb``
  beside the file). Only default-domain ops are supported; a model with an op the registry lacks (or an
  onnxruntime-fused ``com.microsoft`` op) is refused at construction with :class:`TwinUnsupportedError`.
- Float initializers become ``nn.Parameter`` s (``requires_grad=trainable``) in :attr:`OnnxTwin.params`; other
  initializers and the tensors of ``Constant`` nodes become buffers of :attr:`OnnxTwin.consts`. The keys there are
  sanitized ONNX names; use :meth:`OnnxTwin.get_initializer` / :meth:`OnnxTwin.set_initializer` with the ONNX name.
  ``twin.run(feeds, overrides={name: tensor})`` evaluates with other values for some initializers (one call, not
  copied, so gradients reach them; e.g. a token-embedding table with extra rows, or learned attention weights).
- ``compute_dtype`` (default float32): float16, bfloat16 and float32 tensors are all evaluated in it (an fp16
  export runs in float32, ``Cast(to=FLOAT16)`` casts to float32); float64 stays float64; None = the graph's own
  dtypes. Integer and bool inputs keep the dtype they are given (int32 vs int64 ``input_ids`` both work).
- ``RandomNormal(Like)`` / ``RandomUniform(Like)`` evaluate to zeros, so a diffusers VAE-encoder export
  (``mean + std * randn``) yields the posterior mean; ``Dropout`` is the identity. :func:`~gaussedit_onnx.twin_check.check_twin` replaces
  those nodes by zeros in its copy of the model before running onnxruntime, so the comparison is deterministic.
- Values are freed after their last use (unless autograd keeps them), so a large UNet evaluated under
  ``torch.no_grad()`` does not keep every activation alive.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import Tensor, nn

from gaussedit.errors import ConfigError
from gaussedit_onnx.fusion import FUSED_OPS
from gaussedit_onnx.fusion import fuse as fuse_patterns
from gaussedit_onnx.ops import (
    ONNX_TO_TORCH,
    OPS,
    OnnxNode,
    OpContext,
    OpConverter,
    OpUnsupported,
    numpy_to_torch,
)

logger = logging.getLogger(__name__)

__all__ = [
    "OnnxTwin",
    "TwinMismatchError",
    "TwinUnsupportedError",
    "relative_difference",
]

MIN_OPSET = 7
"""Oldest default-domain opset the converters implement."""

MAX_TESTED_OPSET = 21
"""Newest default-domain opset the converters were checked against; newer ones log a warning."""

TINY = 1e-12
"""Floor of the reference norm in :func:`relative_difference` (so all-zero references compare absolutely)."""

_PROTOBUF_LIMIT = 2**31 - 2**24
"""Serialized models at least this large go through a temporary file with external data."""

_HOW_TO_PROCEED = (
    "re-export the model with opset 14-18 using the standard exporter (torch.onnx.export, optimum) without "
    "onnxruntime-fused ops, or set vae_gradient = 'decoded-target' so that no gradient is taken through this graph"
)


class TwinUnsupportedError(ConfigError):
    """The ONNX graph uses an op (or op form, domain, opset) that the torch twin does not implement."""


class TwinMismatchError(ConfigError):
    """The torch twin disagrees with onnxruntime; the message names the first node whose output differs."""


def _decode_attribute(attr: onnx.AttributeProto) -> Any:
    value = onnx.helper.get_attribute_value(attr)
    if isinstance(value, bytes):
        return value.decode("utf-8", errors="replace")
    if isinstance(value, onnx.TensorProto):
        return _tensor_to_numpy(value)
    if isinstance(value, list) and value:
        if isinstance(value[0], bytes):
            return [v.decode("utf-8", errors="replace") for v in value]
        if isinstance(value[0], onnx.TensorProto):
            return [_tensor_to_numpy(v) for v in value]
    return value


def _tensor_to_numpy(tensor: onnx.TensorProto) -> Any:
    try:
        return numpy_helper.to_array(tensor)
    except Exception:  # string tensors, exotic types: keep the proto (a converter needing it reports it)
        return tensor


def _default_opset(model: onnx.ModelProto) -> int:
    for entry in model.opset_import:
        if entry.domain in ("", "ai.onnx"):
            return int(entry.version)
    raise TwinUnsupportedError("the ONNX model imports no default-domain opset; " + _HOW_TO_PROCEED)


def _node_record(index: int, node: onnx.NodeProto) -> OnnxNode:
    return OnnxNode(
        index=index,
        name=node.name or f"{node.op_type}_{index}",
        op_type=node.op_type,
        domain="" if node.domain in ("", "ai.onnx") else node.domain,
        inputs=tuple(node.input),
        outputs=tuple(node.output),
        attributes={a.name: _decode_attribute(a) for a in node.attribute},
    )


def _constant_lookup(graph: onnx.GraphProto, nodes: list[OnnxNode]) -> Any:
    """Name -> value of a Constant node output or a small initializer (at most 4096 elements), else None."""
    constants = {n.outputs[0]: n.attr("value") for n in nodes if n.op_type == "Constant" and n.outputs}
    small = {i.name: i for i in graph.initializer if int(np.prod(i.dims)) <= 4096}

    def value_of(name: str) -> np.ndarray | None:
        value = constants.get(name)
        if isinstance(value, np.ndarray):
            return value
        init = small.get(name)
        return numpy_helper.to_array(init) if init is not None and init.data_location != 1 else None

    return value_of


def _as_float64(value: Tensor | np.ndarray) -> np.ndarray:
    if isinstance(value, Tensor):
        return value.detach().cpu().to(torch.float64).numpy()
    return np.asarray(value).astype(np.float64)


def relative_difference(actual: Tensor | np.ndarray, expected: Tensor | np.ndarray) -> float:
    """``||actual - expected|| / max(||expected||, TINY)`` in float64 (Frobenius norms over all elements).

    Equal infinities and NaNs at the same places count as equal; a shape mismatch or a non-finite difference
    elsewhere gives ``inf``. Integer and bool tensors are compared as floats.
    """
    a, b = _as_float64(actual), _as_float64(expected)
    if a.shape != b.shape:
        return float("inf")
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    with np.errstate(invalid="ignore"):
        diff = np.where(same, 0.0, a - b)
    if not np.all(np.isfinite(diff)):
        return float("inf")
    reference = np.where(np.isfinite(b), b, 0.0)
    return float(np.linalg.norm(diff.ravel()) / max(float(np.linalg.norm(reference.ravel())), TINY))


class OnnxTwin(nn.Module):
    """An ONNX graph evaluated with torch: differentiable w.r.t. its float inputs and (optionally) its weights.

    Args:
        model: the ONNX model, external data loaded (``onnx.load(path)``). It is read, never modified.
        name: a name for messages and logs (e.g. "unet").
        compute_dtype: the dtype float16/bfloat16/float32 tensors are evaluated in; None = the graph's dtypes.
        trainable: ``requires_grad`` of the float initializers (``nn.Parameter`` s either way).
        ops: the op registry to use (default :data:`gaussedit_onnx.ops.OPS`); pass a modified copy to override
            converters, e.g. ``{**OPS, "Sigmoid": my_sigmoid}``.
        fuse: evaluate the exporter's GroupNorm and SiLU decompositions as one torch op each
            (:mod:`gaussedit_onnx.fusion`: same values to float rounding, a faster and leaner backward).

    Raises:
        TwinUnsupportedError: an op type of the graph has no converter (or a non-default domain, or an attribute
            form its converter refuses); the message names the first such node.
        ConfigError: the graph is not topologically sorted, or an initializer's external data is not loaded.

    Attributes:
        name: as given.
        opset: the graph's default-domain opset.
        compute_dtype: as given.
        input_names: graph inputs that are not initializers, in graph order.
        output_names: graph outputs, in graph order.
        nodes: one :class:`~gaussedit_onnx.ops.OnnxNode` per graph node, in graph order.
        params: float initializers, keyed by sanitized name.
        consts: buffers: non-float initializers and ``Constant`` node tensors, keyed by sanitized name.
    """

    def __init__(self, model: onnx.ModelProto, *, name: str = "graph",
                 compute_dtype: torch.dtype | None = torch.float32, trainable: bool = False,
                 ops: Mapping[str, OpConverter] | None = None, fuse: bool = True) -> None:
        super().__init__()
        if compute_dtype is not None and not compute_dtype.is_floating_point:
            raise ConfigError(f"{name}: compute_dtype is {compute_dtype}; use a float dtype (torch.float32) or None")
        self.name = name
        self.compute_dtype = compute_dtype
        self._ops: dict[str, OpConverter] = dict(OPS if ops is None else ops)
        if len(model.functions):
            import onnx.inliner

            model = onnx.inliner.inline_local_functions(model)
        graph = model.graph
        self.opset = _default_opset(model)
        self.nodes: list[OnnxNode] = [_node_record(i, n) for i, n in enumerate(graph.node)]
        self._validate()
        self.fused: dict[str, int] = {}
        if fuse:
            overridden = {k for k, fn in self._ops.items() if OPS.get(k) is not fn}
            self._ops.update(FUSED_OPS)
            self.nodes, self.fused = fuse_patterns(self.nodes, _constant_lookup(graph, self.nodes),
                                                   {o.name for o in graph.output}, overridden)

        self.params = nn.ParameterDict()
        self.consts = nn.Module()
        self._store: dict[str, tuple[bool, str]] = {}  # ONNX name -> (is parameter, key)
        self._initializers: list[str] = []
        cpu = OpContext(self.opset, compute_dtype, torch.device("cpu"))
        if len(graph.sparse_initializer):
            raise TwinUnsupportedError(f"{name}: sparse initializers are not supported; " + _HOW_TO_PROCEED)
        for init in graph.initializer:
            self._initializers.append(init.name)
            self._add_tensor(init.name, self._load_initializer(init, cpu), trainable)
        self._precomputed: set[int] = set()
        for node in self.nodes:
            if node.op_type == "Constant":
                value = self._call(node, [], cpu)[0]
                self._add_tensor(node.outputs[0], value, trainable=False, constant=True)
                self._precomputed.add(node.index)

        known = set(self._store)
        declared = {vi.name: vi for vi in graph.input}
        self.input_names: list[str] = [n for n in declared if n not in known]
        self.output_names: list[str] = [o.name for o in graph.output]
        self._overridable = {n for n in declared if n in known}
        self._input_dtypes: dict[str, torch.dtype] = {}
        for input_name, vi in declared.items():
            elem = vi.type.tensor_type.elem_type if vi.type.HasField("tensor_type") else 0
            if elem in ONNX_TO_TORCH:
                self._input_dtypes[input_name] = cpu.map_dtype(ONNX_TO_TORCH[elem])
        self._plan_frees()
        logger.debug("%s: %d nodes, %d initializers, opset %d, inputs %s, outputs %s", name, len(self.nodes),
                     len(self._initializers), self.opset, self.input_names, self.output_names)

    # ------------------------------------------------------------------------------------------------ construction

    def _unsupported(self, node: OnnxNode, reason: str | None = None) -> TwinUnsupportedError:
        op = f"{node.domain}.{node.op_type}" if node.domain else node.op_type
        why = f" ({reason})" if reason else ""
        return TwinUnsupportedError(f"{self.name}: ONNX op {op} (node {node.name!r}, opset {self.opset}) is not "
                                    f"supported by the torch twin{why}; {_HOW_TO_PROCEED}")

    def _validate(self) -> None:
        if self.opset < MIN_OPSET:
            raise TwinUnsupportedError(f"{self.name}: the graph's opset {self.opset} is older than {MIN_OPSET}; "
                                       + _HOW_TO_PROCEED)
        if self.opset > MAX_TESTED_OPSET:
            logger.warning("%s: opset %d is newer than the newest opset the torch twin was checked with (%d)",
                           self.name, self.opset, MAX_TESTED_OPSET)
        for node in self.nodes:
            if node.domain:
                raise self._unsupported(node, f"domain {node.domain!r}: only default-domain ONNX ops are supported")
            fn = self._ops.get(node.op_type)
            if fn is None:
                raise self._unsupported(node)
            check = getattr(fn, "twin_check", None)
            reason = check(node, self.opset) if check is not None else None
            if reason:
                raise self._unsupported(node, reason)

    def _load_initializer(self, init: onnx.TensorProto, ctx: OpContext) -> Tensor:
        if init.data_location == onnx.TensorProto.EXTERNAL and not init.HasField("raw_data"):
            location = next((e.value for e in init.external_data if e.key == "location"), "?")
            raise ConfigError(f"{self.name}: initializer {init.name!r} keeps its data in {location!r}, which was not "
                              "loaded; load the model with onnx.load(path) with that file beside the model")
        try:
            array = numpy_helper.to_array(init)
        except Exception as exc:
            raise ConfigError(f"{self.name}: initializer {init.name!r} cannot be read ({exc}); re-save the model "
                              "with onnx.save") from exc
        try:
            return ctx.constant(array)
        except OpUnsupported as exc:
            raise TwinUnsupportedError(f"{self.name}: initializer {init.name!r}: {exc}; {_HOW_TO_PROCEED}") from exc

    def _add_tensor(self, onnx_name: str, value: Tensor, trainable: bool, constant: bool = False) -> None:
        is_param = value.is_floating_point() and not constant
        prefix = "p_" if is_param else "c_"
        base = prefix + re.sub(r"\W", "_", onnx_name)
        taken = self.params if is_param else self.consts._buffers
        key, suffix = base, 1
        while key in taken:
            key, suffix = f"{base}_{suffix}", suffix + 1
        if is_param:
            self.params[key] = nn.Parameter(value, requires_grad=trainable)
        else:
            self.consts.register_buffer(key, value)
        self._store[onnx_name] = (is_param, key)

    def _plan_frees(self) -> None:
        """Check the node order and list, per node, the values whose last reader it is."""
        defined = set(self._store) | set(self.input_names) | self._overridable
        last_use: dict[str, int] = {}
        for node in self.nodes:
            for name in node.inputs:
                if name and name not in defined:
                    raise ConfigError(f"{self.name}: node {node.name!r} reads {name!r} before any node produces it; "
                                      "the graph is not topologically sorted or lacks an input (re-save it with onnx)")
                if name:
                    last_use[name] = node.index
            defined.update(o for o in node.outputs if o)
        missing = [o for o in self.output_names if o not in defined]
        if missing:
            raise ConfigError(f"{self.name}: graph outputs {missing} are produced by no node; re-export the model")
        keep = set(self._store) | set(self.output_names)
        self._free_after: list[list[str]] = [[] for _ in self.nodes]
        for name in self.input_names:
            if name not in keep and name in last_use:
                self._free_after[last_use[name]].append(name)
        for node in self.nodes:
            for name in node.outputs:
                if name and name not in keep:
                    self._free_after[max(last_use.get(name, node.index), node.index)].append(name)

    # ------------------------------------------------------------------------------------------------ weights

    def initializer_names(self) -> list[str]:
        """The ONNX names of the graph's initializers, in graph order."""
        return list(self._initializers)

    def get_initializer(self, onnx_name: str) -> Tensor:
        """The live tensor (parameter or buffer) of initializer ``onnx_name`` (also a Constant node's output name)."""
        entry = self._store.get(onnx_name)
        if entry is None:
            raise ConfigError(f"{self.name}: no initializer or Constant output named {onnx_name!r}; see "
                              "initializer_names() for the names the graph has")
        is_param, key = entry
        return self.params[key] if is_param else self.consts._buffers[key]

    def set_initializer(self, onnx_name: str, value: Tensor | np.ndarray) -> None:
        """Overwrite initializer ``onnx_name`` in place with ``value`` (same shape; cast to the stored dtype)."""
        target = self.get_initializer(onnx_name)
        new = value if isinstance(value, Tensor) else numpy_to_torch(np.asarray(value))
        if tuple(new.shape) != tuple(target.shape):
            raise ConfigError(f"{self.name}: initializer {onnx_name!r} has shape {tuple(target.shape)}, got "
                              f"{tuple(new.shape)}; pass a tensor of the same shape")
        with torch.no_grad():
            target.copy_(new.detach().to(device=target.device, dtype=target.dtype))

    def find_nodes(self, op_type: str | None = None, *, scope: str | None = None,
                   input_name: str | None = None) -> list[OnnxNode]:
        """Nodes of ``op_type`` whose name contains ``scope`` and that read ``input_name`` (each filter optional).

        E.g. ``find_nodes("Gather", input_name="input_ids")`` is the token-embedding lookup of a text encoder.
        """
        return [n for n in self.nodes if (op_type is None or n.op_type == op_type)
                and (scope is None or scope in n.name) and (input_name is None or input_name in n.inputs)]

    # ------------------------------------------------------------------------------------------------ evaluation

    def _device(self, feeds: Mapping[str, Any]) -> torch.device:
        for t in self.params.values():
            return t.device
        for t in self.consts._buffers.values():
            return t.device
        for v in feeds.values():
            if isinstance(v, Tensor):
                return v.device
        return torch.device("cpu")

    def _context(self, device: torch.device) -> OpContext:
        return OpContext(self.opset, self.compute_dtype, device)

    def _as_value(self, value: Any, device: torch.device, dtype: torch.dtype | None) -> Tensor:
        """A feed (tensor, numpy array, scalar) as a tensor on ``device``; floats cast to ``dtype`` (or mapped)."""
        t = value if isinstance(value, Tensor) else numpy_to_torch(np.asarray(value))
        if t.is_floating_point():
            target = dtype if dtype is not None and dtype.is_floating_point else self._context(device).map_dtype(
                t.dtype)
            return t.to(device=device, dtype=target)
        return t.to(device)

    def _call(self, node: OnnxNode, args: list[Tensor | None], ctx: OpContext) -> list[Tensor]:
        try:
            outs = self._ops[node.op_type](node, args, ctx)
        except OpUnsupported as exc:
            raise self._unsupported(node, str(exc)) from exc
        except ConfigError:
            raise
        except Exception as exc:
            if type(exc).__module__ == "torch.utils.checkpoint":  # its recomputation stops early by raising
                raise
            shapes = ", ".join("None" if a is None else f"{tuple(a.shape)} {str(a.dtype).removeprefix('torch.')}"
                               for a in args)
            raise RuntimeError(f"{self.name}: node {node.name!r} ({node.op_type}) failed on inputs [{shapes}]: "
                               f"{exc}") from exc
        if any(node.outputs[len(outs):]):
            raise RuntimeError(f"{self.name}: the {node.op_type} converter returned {len(outs)} outputs for node "
                               f"{node.name!r}, which has {len(node.outputs)}")
        return list(outs)

    def run(self, feeds: Mapping[str, Any], *, keep_all: bool = False,
            overrides: Mapping[str, Tensor] | None = None) -> dict[str, Tensor]:
        """Evaluate the graph on ``feeds`` (input name -> tensor / numpy array).

        Args:
            feeds: graph input name -> value.
            keep_all: return every value (see Returns).
            overrides: initializer ONNX name -> the tensor to use instead of the stored one, for this call only.
                The tensor itself is used (moved or cast only where its device or dtype differ from the stored
                one's evaluation dtype; both are differentiable), so gradients flow into it; its shape may differ
                from the stored one's (e.g. an embedding table with extra rows), its rank may not. The stored
                initializers are not modified.

        Returns:
            graph output name -> tensor; with ``keep_all``, every value: the graph inputs and every node output
            (Constant outputs included, initializers not), nothing freed.
        """
        unknown = [k for k in feeds if k not in self._input_dtypes and k not in self.input_names]
        if unknown:
            raise ConfigError(f"{self.name}: unknown input(s) {', '.join(map(repr, unknown))}; the graph takes "
                              f"{', '.join(self.input_names)}")
        missing = [n for n in self.input_names if n not in feeds]
        if missing:
            raise ConfigError(f"{self.name}: missing input(s) {', '.join(missing)}; the graph takes "
                              f"{', '.join(self.input_names)}")
        device = self._device(feeds)
        ctx = self._context(device)
        env: dict[str, Tensor] = {name: self.get_initializer(name) for name in self._store}
        for name, value in (overrides or {}).items():
            env[name] = self._override_value(name, value, device)
        for name, value in feeds.items():
            dtype = self._input_dtypes.get(name)
            if name in self._store:
                dtype = self.get_initializer(name).dtype
            env[name] = self._as_value(value, device, dtype)
        for node in self.nodes:
            if node.index in self._precomputed:
                continue
            args = [env[n] if n else None for n in node.inputs]
            outs = self._call(node, args, ctx)
            for name, value in zip(node.outputs, outs):
                if name:
                    env[name] = value
            if not keep_all:
                for name in self._free_after[node.index]:
                    env.pop(name, None)
        if keep_all:
            initializers = set(self._initializers) - set(feeds)
            return {k: v for k, v in env.items() if k not in initializers}
        return {name: env[name] for name in self.output_names}

    def _override_value(self, name: str, value: Any, device: torch.device) -> Tensor:
        """An initializer override as evaluated: on ``device``, in the stored tensor's dtype, not copied otherwise."""
        if name not in self._initializers:
            raise ConfigError(f"{self.name}: cannot override {name!r}: the graph has no initializer of that name; see "
                              "initializer_names()")
        stored = self.get_initializer(name)
        t = value if isinstance(value, Tensor) else numpy_to_torch(np.asarray(value))
        if t.dim() != stored.dim() or t.is_floating_point() != stored.is_floating_point():
            raise ConfigError(f"{self.name}: override of {name!r} is {tuple(t.shape)} {t.dtype}; the initializer is "
                              f"{tuple(stored.shape)} {stored.dtype} (same rank and kind of dtype needed)")
        return t.to(device=device, dtype=stored.dtype)

    def forward(self, *args: Any, **kwargs: Any) -> tuple[Tensor, ...]:
        """Evaluate the graph: inputs by position (``input_names`` order) or keyword; outputs in graph order."""
        if len(args) > len(self.input_names):
            raise ConfigError(f"{self.name}: got {len(args)} positional inputs, the graph takes "
                              f"{len(self.input_names)} ({', '.join(self.input_names)})")
        feeds = dict(zip(self.input_names, args))
        for key, value in kwargs.items():
            if key in feeds:
                raise ConfigError(f"{self.name}: input {key!r} given both by position and by keyword; pass it once")
            feeds[key] = value
        out = self.run(feeds)
        return tuple(out[name] for name in self.output_names)

    def eval_node(self, node: OnnxNode | str, inputs: Sequence[Any]) -> list[Tensor]:
        """Evaluate one node (record or name) on given input values (tensors, numpy arrays or None)."""
        if isinstance(node, str):
            found = [n for n in self.nodes if n.name == node]
            if not found:
                raise ConfigError(f"{self.name}: no node named {node!r}; see the twin's nodes")
            node = found[0]
        device = self._device({})
        args = [None if v is None else self._as_value(v, device, None) for v in inputs]
        return self._call(node, args, self._context(device))

    def extra_repr(self) -> str:
        return (f"name={self.name!r}, opset={self.opset}, nodes={len(self.nodes)}, "
                f"initializers={len(self._initializers)}, compute_dtype={self.compute_dtype}")




