"""Checking an :class:`~gaussedit_onnx.twin.OnnxTwin` against onnxruntime: the same feeds through both, every
output compared, and on a mismatch the first node that disagrees (every intermediate value exposed, dropout and
random ops made deterministic)."""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch
from onnx import numpy_helper

from gaussedit_onnx.ops import (
    RANDOM_OPS,
)
from gaussedit_onnx.twin import _PROTOBUF_LIMIT, OnnxTwin, TwinMismatchError, _default_opset, relative_difference

logger = logging.getLogger(__name__)


def _copy_model(model: onnx.ModelProto) -> onnx.ModelProto:
    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    return copy


def _derandomize(model: onnx.ModelProto) -> None:
    """Replace random nodes (default domain) by nodes producing zeros of the same shape and dtype, in place."""
    opset = _default_opset(model)
    helper = onnx.helper
    nodes: list[onnx.NodeProto] = []
    for node in model.graph.node:
        if node.domain not in ("", "ai.onnx") or node.op_type not in RANDOM_OPS:
            nodes.append(node)
            continue
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        out = node.output[0]
        dtype = attrs.get("dtype")
        if not node.op_type.endswith("Like"):
            np_dtype = helper.tensor_dtype_to_np_dtype(dtype if dtype is not None else onnx.TensorProto.FLOAT)
            zeros = numpy_helper.from_array(np.zeros(list(attrs["shape"]), dtype=np_dtype), name=out)
            nodes.append(helper.make_node("Constant", [], [out], name=node.name, value=zeros))
            continue
        shape = f"{out}__twin_shape"
        if dtype is not None:
            zero = numpy_helper.from_array(np.zeros([1], dtype=helper.tensor_dtype_to_np_dtype(dtype)))
            nodes += [helper.make_node("Shape", [node.input[0]], [shape]),
                      helper.make_node("ConstantOfShape", [shape], [out], name=node.name, value=zero)]
        elif opset >= 15:
            zeros = f"{out}__twin_zeros"
            nodes += [helper.make_node("Shape", [node.input[0]], [shape]),
                      helper.make_node("ConstantOfShape", [shape], [zeros]),
                      helper.make_node("CastLike", [zeros, node.input[0]], [out], name=node.name)]
        else:  # x - x: zeros of x's dtype (NaN where x is not finite)
            nodes.append(helper.make_node("Sub", [node.input[0], node.input[0]], [out], name=node.name))
    del model.graph.node[:]
    model.graph.node.extend(nodes)


def _session_from_proto(model: onnx.ModelProto, options: Any, providers: Sequence[str], tmpdir: str) -> Any:
    """An InferenceSession of ``model`` (a copy the caller owns: saving with external data rewrites it)."""
    import onnxruntime as ort

    if model.ByteSize() < _PROTOBUF_LIMIT:
        return ort.InferenceSession(model.SerializeToString(), sess_options=options, providers=list(providers))
    path = Path(tmpdir) / "model.onnx"
    onnx.save_model(model, str(path), save_as_external_data=True, all_tensors_to_one_file=True,
                    location="model.onnx_data", size_threshold=1024)
    return ort.InferenceSession(str(path), sess_options=options, providers=list(providers))


def _session(model_or_path: onnx.ModelProto | str | Path, options: Any, providers: Sequence[str], tmpdir: str,
             edit: Any = None) -> Any:
    """An InferenceSession of the model, after ``edit(copy)`` on a copy when given (the caller's model is untouched)."""
    import onnxruntime as ort

    if isinstance(model_or_path, (str, Path)):
        if edit is None:
            return ort.InferenceSession(str(model_or_path), sess_options=options, providers=list(providers))
        model = onnx.load(str(model_or_path))
    else:
        model = _copy_model(model_or_path)
    if edit is not None:
        edit(model)
    return _session_from_proto(model, options, providers, tmpdir)


def _diagnostic_options(options: Any) -> Any:
    import onnxruntime as ort

    diag = ort.SessionOptions()
    diag.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    if options is not None:
        diag.intra_op_num_threads = options.intra_op_num_threads
        diag.inter_op_num_threads = options.inter_op_num_threads
        diag.log_severity_level = options.log_severity_level
    return diag


def _expose_all_values(model: onnx.ModelProto, derandomize: bool) -> None:
    if derandomize:
        _derandomize(model)
    existing = {o.name for o in model.graph.output}
    for node in model.graph.node:
        for name in node.output:
            if name and name not in existing:
                model.graph.output.append(onnx.ValueInfoProto(name=name))
                existing.add(name)


def _localize(twin: OnnxTwin, model_or_path: onnx.ModelProto | str | Path, feeds: dict[str, np.ndarray],
              rtol: float, options: Any, providers: Sequence[str], tmpdir: str, derandomize: bool,
              worst_output: str, worst: float) -> TwinMismatchError:
    """The error naming the first node whose output differs from onnxruntime's by more than ``rtol``."""
    session = _session(model_or_path, _diagnostic_options(options), providers, tmpdir,
                       edit=lambda m: _expose_all_values(m, derandomize))
    names = [o.name for o in session.get_outputs()]
    reference = dict(zip(names, session.run(names, feeds)))
    with torch.no_grad():
        values = twin.run(feeds, keep_all=True)
        for node in twin.nodes:
            for j, name in enumerate(node.outputs):
                if not name or name not in reference or name not in values:
                    continue
                diff = relative_difference(values[name], reference[name])
                if diff <= rtol:
                    continue
                args: list[Any] = []
                for n in node.inputs:
                    if not n:
                        args.append(None)
                    elif n in reference:
                        args.append(reference[n])
                    elif n in feeds:
                        args.append(feeds[n])
                    else:
                        args.append(twin.get_initializer(n))
                try:
                    isolated = relative_difference(twin.eval_node(node, args)[j], reference[name])
                    own = f"{isolated:.3g} on onnxruntime's own inputs"
                except Exception as exc:  # diagnostics only
                    own = f"not re-evaluable on onnxruntime's inputs: {exc}"
                return TwinMismatchError(
                    f"{twin.name}: node {node.name!r} ({node.op_type}) is the first to disagree with onnxruntime: "
                    f"output {name!r} differs by relative difference {diff:.3g} > rtol {rtol:g} ({own}); fix or "
                    f"override the {node.op_type} converter (OnnxTwin(ops=...)), or raise rtol if this is rounding")
    return TwinMismatchError(f"{twin.name}: output {worst_output!r} differs from onnxruntime by relative difference "
                             f"{worst:.3g} > rtol {rtol:g}, but no single node output does; raise rtol if this is "
                             "accumulated rounding")


def check_twin(twin: OnnxTwin, model_or_path: onnx.ModelProto | str | Path, feeds: dict[str, np.ndarray], *,
               rtol: float = 1e-4, session_options: Any = None,
               providers: Sequence[str] = ("CPUExecutionProvider",)) -> float:
    """Compare ``twin`` with onnxruntime on ``feeds``: the largest relative difference over the graph outputs.

    Both see the same feeds; each output is compared with :func:`relative_difference` (twin vs onnxruntime).
    Random nodes are replaced by zeros in onnxruntime's copy of the model (the twin's semantics).

    Args:
        twin: the twin of the model.
        model_or_path: the same model (in memory, external data loaded) or its path.
        feeds: input name -> numpy array, in the dtypes the ONNX graph declares.
        rtol: the largest acceptable relative difference.
        session_options: ``onnxruntime.SessionOptions`` for the comparison run (None = defaults).
        providers: onnxruntime execution providers.

    Returns:
        The largest relative difference (<= rtol).

    Raises:
        TwinMismatchError: above ``rtol``; onnxruntime is re-run without graph optimizations, every node output
            exposed, and the message names the first node (graph order) whose output differs by more than
            ``rtol``, with its difference on onnxruntime's own inputs (large: the converter is wrong; small:
            accumulated rounding).
    """
    feeds = {k: np.asarray(v) for k, v in feeds.items()}
    derandomize = any(n.op_type in RANDOM_OPS for n in twin.nodes)
    with tempfile.TemporaryDirectory(prefix="gaussedit-twin-") as tmpdir:
        session = _session(model_or_path, session_options, providers, tmpdir,
                           edit=_derandomize if derandomize else None)
        expected = session.run(list(twin.output_names), feeds)
        with torch.no_grad():
            actual = twin.run(feeds)
        diffs = {name: relative_difference(actual[name], ref) for name, ref in zip(twin.output_names, expected)}
        worst_output = max(diffs, key=lambda k: diffs[k])
        worst = diffs[worst_output]
        logger.info("check_twin %s: relative differences %s", twin.name,
                    ", ".join(f"{k}={v:.3g}" for k, v in diffs.items()))
        if worst > rtol:
            del session
            raise _localize(twin, model_or_path, feeds, rtol, session_options, providers, tmpdir, derandomize,
                            worst_output, worst)
    return worst


__all__ = ["check_twin"]
