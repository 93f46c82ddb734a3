"""The torch twin's ops (gaussedit_onnx.ops) one at a time: single-node graphs built with onnx.helper pin each op's
semantics against onnxruntime; unsupported ops and attribute forms are refused by name. The exported modules:
test_twin.py.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
import torch
import torch.nn as nn
from onnx import TensorProto as TP
from onnx import helper as oh
from onnx import numpy_helper
from onnx_helpers import export, ort_run

from gaussedit.errors import ConfigError
from gaussedit_onnx.twin import OnnxTwin, TwinUnsupportedError, relative_difference
from gaussedit_onnx.twin_check import check_twin

INT64_MAX = np.iinfo(np.int64).max


# ---------------------------------------------------------------------------------------------------- unsupported


@pytest.mark.parametrize(("op_type", "domain"), [("FrobnicateTensor", ""), ("FusedMatMul", "com.microsoft")])
def test_unsupported_op_is_refused(op_type: str, domain: str) -> None:
    nodes = [oh.make_node("Relu", ["x"], ["h"], name="relu"),
             oh.make_node(op_type, ["h", "h"], ["y"], name="odd_node", domain=domain)]
    graph = oh.make_graph(nodes, "g", [oh.make_tensor_value_info("x", TP.FLOAT, [2, 2])],
                          [oh.make_tensor_value_info("y", TP.FLOAT, [2, 2])])
    opsets = [oh.make_opsetid("", 17)] + ([oh.make_opsetid(domain, 1)] if domain else [])
    model = oh.make_model(graph, opset_imports=opsets, ir_version=8)
    with pytest.raises(TwinUnsupportedError) as info:
        OnnxTwin(model, name="unet")
    message = str(info.value)
    assert op_type in message and "odd_node" in message and "opset 17" in message
    assert "opset 14-18" in message and "vae_gradient = 'decoded-target'" in message and "\n" not in message
    assert isinstance(info.value, ConfigError)


def test_unsupported_attribute_form_is_refused() -> None:
    model, _ = single_node("Resize", [np.zeros((1, 1, 2, 2), np.float32), None, Init(np.ones(4, np.float32))],
                           {"coordinate_transformation_mode": "tf_crop_and_resize", "mode": "linear"}, opset=13)
    with pytest.raises(TwinUnsupportedError, match="tf_crop_and_resize"):
        OnnxTwin(model)


def test_random_ops_are_zero() -> None:
    model, feeds = single_node("RandomNormalLike", [np.ones((2, 3), np.float32)], {"scale": 2.0})
    (out,) = OnnxTwin(model)(**feeds)
    assert torch.equal(out, torch.zeros(2, 3))
    model, _ = single_node("RandomUniform", [], {"shape": [4, 1], "dtype": TP.DOUBLE})
    (out,) = OnnxTwin(model, compute_dtype=None)()
    assert out.dtype == torch.float64 and torch.equal(out, torch.zeros(4, 1, dtype=torch.float64))


# ---------------------------------------------------------------------------------------------------- per-op table


class Init:
    """Marks a single-node input that becomes an initializer (shape arguments, weights)."""

    def __init__(self, array: Any) -> None:
        self.array = np.asarray(array)


def single_node(op: str, inputs: list[Any], attrs: dict[str, Any] | None = None, opset: int = 17, n_out: int = 1
                ) -> tuple[onnx.ModelProto, dict[str, np.ndarray]]:
    """A one-node model: arrays become graph inputs, ``Init`` s initializers, None omitted optional inputs."""
    graph_inputs, initializers, names, feeds = [], [], [], {}
    for i, value in enumerate(inputs):
        if value is None:
            names.append("")
            continue
        name = f"in{i}"
        names.append(name)
        if isinstance(value, Init):
            initializers.append(numpy_helper.from_array(value.array, name))
        else:
            feeds[name] = np.asarray(value)
            elem = oh.np_dtype_to_tensor_dtype(feeds[name].dtype)
            graph_inputs.append(oh.make_tensor_value_info(name, elem, feeds[name].shape))
    while names and names[-1] == "":
        names.pop()
    outputs = [f"out{j}" for j in range(n_out)]
    node = oh.make_node(op, names, outputs, name=f"the_{op.lower()}", **(attrs or {}))
    graph = oh.make_graph([node], op, graph_inputs, [onnx.ValueInfoProto(name=o) for o in outputs],
                          initializer=initializers)
    return oh.make_model(graph, opset_imports=[oh.make_opsetid("", opset)], ir_version=10), feeds


RNG = np.random.default_rng(0)


def r(*shape: int) -> np.ndarray:
    return RNG.standard_normal(shape).astype(np.float32)


def pos(*shape: int) -> np.ndarray:
    return (RNG.random(shape) + 0.1).astype(np.float32)


def i64(*values: Any) -> Init:
    return Init(np.array(values, dtype=np.int64))


def f32(*values: Any) -> Init:
    return Init(np.array(values, dtype=np.float32))


def scalar(value: Any, dtype: Any = np.int64) -> Init:
    return Init(np.array(value, dtype=dtype))


X4 = r(2, 3, 4, 5)
IMG = r(1, 2, 4, 5)
TIES = np.array([[1, 3, 3, 0], [2, 2, 1, 2]], dtype=np.float32)
HALVES = np.array([-2.5, -1.5, -0.5, 0.5, 1.5, 2.5, 0.3, -0.7], dtype=np.float32)


def case(op: str, inputs: list[Any], attrs: dict[str, Any] | None = None, opset: int = 17, n_out: int = 1,
         id: str | None = None) -> Any:
    return pytest.param(op, inputs, attrs or {}, opset, n_out, id=id or f"{op}-{opset}")


UNARY = ["Abs", "Neg", "Exp", "Erf", "Tanh", "Sigmoid", "Relu", "Sin", "Cos", "Floor", "Ceil", "Sign", "Softplus",
         "Softsign", "HardSwish", "Atan", "Sinh"]

CASES = [
    *[case(op, [r(3, 4)]) for op in UNARY],
    case("Round", [HALVES]),
    case("Sqrt", [pos(3, 4)]),
    case("Log", [pos(3, 4)]),
    case("Reciprocal", [pos(3, 4)]),
    case("Mish", [r(3, 4)], opset=18),
    case("Identity", [r(3)]),
    case("IsNaN", [np.array([1.0, np.nan, np.inf], np.float32)]),
    case("IsInf", [np.array([1.0, -np.inf, np.inf], np.float32)], {"detect_positive": 0}),
    case("LeakyRelu", [r(3, 4)], {"alpha": 0.2}),
    case("Elu", [r(3, 4)], {"alpha": 0.7}),
    case("Selu", [r(3, 4)]),
    case("Celu", [r(3, 4)], {"alpha": 1.5}),
    case("HardSigmoid", [r(3, 4)], {"alpha": 0.3, "beta": 0.4}),
    case("ThresholdedRelu", [r(3, 4)], {"alpha": 0.1}),
    case("PRelu", [r(2, 3, 4), Init(pos(3, 1))]),
    case("Gelu", [r(3, 4)], opset=20, id="Gelu-exact"),
    case("Gelu", [r(3, 4)], {"approximate": "tanh"}, opset=20, id="Gelu-tanh"),
    case("Add", [r(2, 3, 4), r(4)]),
    case("Sub", [r(2, 1, 4), r(3, 1)]),
    case("Mul", [r(2, 3, 4), Init(np.array(1.5, np.float32))]),
    case("Div", [r(2, 3), pos(3)]),
    case("Div", [np.array([-7, 7, -8, 9], np.int64), np.array([2, -2, 3, 4], np.int64)], id="Div-int"),
    case("Pow", [pos(2, 3), r(2, 3)]),
    case("Pow", [r(2, 3), i64(2)], id="Pow-int-exponent"),
    case("Mod", [np.array([-7, 7, -8, 5], np.int64), np.array([3, -3, 3, 5], np.int64)], id="Mod-int"),
    case("Mod", [r(5) * 5, pos(5)], {"fmod": 1}, id="Mod-fmod"),
    case("Max", [r(2, 3), r(3), r(1, 1)]),
    case("Min", [r(2, 3), r(3)]),
    case("Sum", [r(2, 3), r(3), r(2, 1)]),
    case("Mean", [r(2, 3), r(3)]),
    case("Clip", [r(3, 4)], {"min": -0.5, "max": 0.4}, opset=10),
    case("Clip", [r(3, 4), scalar(-0.5, np.float32), scalar(0.4, np.float32)], opset=13),
    case("Clip", [r(3, 4), None, scalar(0.1, np.float32)], opset=13, id="Clip-13-max-only"),
    case("Equal", [np.array([1, 2, 3], np.int64), np.array([1, 5, 3], np.int64)]),
    case("Less", [r(3, 4), r(4)]),
    case("LessOrEqual", [TIES, TIES[::-1].copy()]),
    case("Greater", [r(3, 4), r(3, 1)]),
    case("GreaterOrEqual", [TIES, TIES[::-1].copy()]),
    case("Not", [np.array([True, False])]),
    case("And", [np.array([True, False, True]), np.array([True, True, False])]),
    case("Or", [np.array([True, False, False]), np.array([True, True, False])]),
    case("Xor", [np.array([True, False, True]), np.array([True, True, False])]),
    case("Where", [RNG.random((2, 1, 4)) > 0.5, r(3, 4), Init(np.array(-1.0, np.float32))]),
    case("Cast", [np.array([0.0, -0.0, 0.5, -2.0], np.float32)], {"to": TP.BOOL}, id="Cast-bool"),
    case("Cast", [np.array([-2.7, -0.5, 0.5, 2.7], np.float32)], {"to": TP.INT32}, id="Cast-int32"),
    case("Cast", [np.array([-2.7, 1e6], np.float32)], {"to": TP.INT64}, id="Cast-int64"),
    case("Cast", [r(3)], {"to": TP.FLOAT16}, id="Cast-float16"),
    case("Cast", [r(3)], {"to": TP.DOUBLE}, id="Cast-double"),
    case("Cast", [np.array([1, -3], np.int64)], {"to": TP.FLOAT}, id="Cast-float"),
    case("CastLike", [np.array([1, -3], np.int32), np.zeros(1, np.float64)]),
    case("Softmax", [X4], {"axis": 1}, opset=11),
    case("Softmax", [X4], {"axis": 1}, opset=13),
    case("Softmax", [X4], opset=13, id="Softmax-13-default"),
    case("LogSoftmax", [X4], opset=11),
    case("LogSoftmax", [X4], {"axis": -2}, opset=13),
    case("Hardmax", [TIES], opset=13),
    case("MatMul", [r(2, 1, 3, 4), r(5, 4, 6)]),
    case("MatMul", [r(4), r(3, 4, 2)], id="MatMul-vector"),
    case("Gemm", [r(4, 3), r(5, 4), r(5)], {"transA": 1, "transB": 1, "alpha": 0.5, "beta": 2.0}),
    case("Gemm", [r(2, 3), Init(r(3, 4))], id="Gemm-no-bias"),
    case("Einsum", [r(2, 3, 4), r(2, 4, 5)], {"equation": "bij,bjk->bik"}),
    case("Einsum", [r(2, 3, 4)], {"equation": "...ij -> ...ji"}, id="Einsum-ellipsis"),
    case("Einsum", [r(3, 3)], {"equation": "ii->i"}, id="Einsum-diagonal"),
    case("Reshape", [X4, i64(0, -1, 5)]),
    case("Reshape", [X4, i64(4, 0, -1)], {"allowzero": 0}, opset=14, id="Reshape-copy-dim"),
    case("Flatten", [X4], {"axis": 2}),
    case("Flatten", [X4], {"axis": 0}, id="Flatten-0"),
    case("Flatten", [X4], {"axis": -1}, id="Flatten-neg"),
    case("Transpose", [X4]),
    case("Transpose", [X4], {"perm": [0, 2, 3, 1]}, id="Transpose-perm"),
    case("Squeeze", [r(2, 1, 3, 1)], {"axes": [-3]}, opset=11),
    case("Squeeze", [r(2, 1, 3, 1), i64(1, -1)], opset=13),
    case("Squeeze", [r(2, 1, 3, 1)], opset=13, id="Squeeze-13-all"),
    case("Unsqueeze", [r(2, 3)], {"axes": [0, -1]}, opset=11),
    case("Unsqueeze", [r(2, 3), i64(1, -1)], opset=13),
    case("Concat", [r(2, 3, 4), r(2, 1, 4), r(2, 2, 4)], {"axis": -2}),
    case("Split", [r(2, 3, 4)], {"axis": 1, "split": [1, 2]}, opset=11, n_out=2),
    case("Split", [r(2, 6, 4), i64(2, 3, 1)], {"axis": 1}, opset=13, n_out=3),
    case("Split", [r(2, 6, 4)], {"axis": -2}, opset=13, n_out=3, id="Split-13-equal"),
    case("Split", [r(2, 7)], {"axis": 1, "num_outputs": 3}, opset=18, n_out=3),
    case("Slice", [X4], {"starts": [1, -3], "ends": [1000, -1], "axes": [1, 3]}, opset=9),
    case("Slice", [X4, i64(1, -3), i64(1000, -1), i64(1, 3)], opset=13),
    case("Slice", [X4, i64(-1), i64(-INT64_MAX), i64(2), i64(-1)], opset=13, id="Slice-reverse"),
    case("Slice", [X4, i64(10, 0), i64(0, INT64_MAX), i64(-1, 1), i64(-2, 2)], opset=13, id="Slice-steps"),
    case("Slice", [X4, i64(3), i64(1), i64(1)], opset=13, id="Slice-empty"),
    case("Gather", [r(5, 4), np.array([[0, -1], [2, -5]], np.int64)], {"axis": 0}),
    case("Gather", [X4, np.array([-1, 0, 2], np.int32)], {"axis": -2}, id="Gather-int32-axis"),
    case("Gather", [np.array([7, 8, 9], np.int64), scalar(-1)], id="Gather-scalar-index"),
    case("GatherElements", [r(3, 4), np.array([[0, -1, 2, 1], [3, 3, -4, 0]], np.int64)], {"axis": -1}),
    case("GatherND", [r(3, 4, 5), np.array([[0, 1], [2, -1]], np.int64)]),
    case("GatherND", [r(2, 4, 5), np.array([[1], [3]], np.int64)], {"batch_dims": 1}, id="GatherND-batch"),
    case("ScatterND", [r(4, 3), np.array([[1], [3]], np.int64), r(2, 3)]),
    case("ScatterND", [r(4, 3), np.array([[1, 2], [1, 2]], np.int64), r(2)], {"reduction": "add"}, opset=16,
         id="ScatterND-add"),
    case("ScatterND", [r(4, 3), np.array([[0, 2], [3, 1]], np.int64), r(2)], {"reduction": "max"}, opset=18,
         id="ScatterND-max"),
    case("ScatterElements", [r(3, 4), np.array([[1, -1], [0, 2]], np.int64), r(2, 2)], {"axis": 1}),
    case("ScatterElements", [r(3, 4), np.array([[1, 1], [0, 2]], np.int64), r(2, 2)], {"axis": 1, "reduction": "add"},
         opset=16, id="ScatterElements-add"),
    case("Shape", [X4]),
    case("Shape", [X4], {"start": 1, "end": -1}, opset=15, id="Shape-start-end"),
    case("Size", [X4]),
    case("ConstantOfShape", [i64(2, 3)], {"value": numpy_helper.from_array(np.array([7], np.int64))}),
    case("ConstantOfShape", [i64(3)], id="ConstantOfShape-default"),
    case("Constant", [], {"value_floats": [1.0, 2.5]}),
    case("Constant", [], {"value_int": 4}, id="Constant-int"),
    case("Constant", [], {"value": numpy_helper.from_array(r(2, 2))}, id="Constant-tensor"),
    case("Range", [scalar(0.5, np.float32), scalar(3.2, np.float32), scalar(0.7, np.float32)]),
    case("Range", [scalar(10), scalar(1), scalar(-3)], id="Range-int"),
    case("Expand", [r(3, 1), i64(2, 1, 4)]),
    case("Expand", [r(2, 1, 4), i64(3, 1)], id="Expand-bidirectional"),
    case("Tile", [r(2, 3), i64(2, 3)]),
    case("Pad", [IMG], {"pads": [0, 0, 1, 2, 0, 0, 2, 1], "value": 1.5}, opset=10),
    case("Pad", [IMG], {"pads": [0, 0, 1, 2, 0, 0, 2, 1], "mode": "reflect"}, opset=10, id="Pad-10-reflect"),
    case("Pad", [IMG, i64(0, 0, 1, 2, 0, 0, 2, 1), scalar(1.5, np.float32)], opset=13),
    case("Pad", [IMG, i64(0, 1, 2, 3, 0, 0, 3, 2)], {"mode": "reflect"}, opset=13, id="Pad-13-reflect"),
    case("Pad", [IMG, i64(1, 0, 2, 3, 0, 1, 1, 4)], {"mode": "edge"}, opset=13, id="Pad-13-edge"),
    case("Pad", [IMG, i64(0, 0, -1, 2, 0, 0, 1, -2)], opset=13, id="Pad-13-crop"),
    case("Pad", [IMG, i64(1, 2, 2, 1), None, i64(-2, 3)], {"mode": "edge"}, opset=18, id="Pad-18-axes"),
    case("Pad", [IMG, i64(0, 0, 2, 3, 0, 0, 1, 6)], {"mode": "wrap"}, opset=19, id="Pad-19-wrap"),
    case("Resize", [IMG, None, f32(1, 1, 2, 2)],
         {"mode": "nearest", "coordinate_transformation_mode": "asymmetric", "nearest_mode": "floor"}, opset=13),
    case("Resize", [IMG, None, None, i64(1, 2, 7, 9)], {"mode": "nearest"}, opset=13, id="Resize-nearest-sizes"),
    case("Resize", [IMG, None, None, i64(1, 2, 3, 3)],
         {"mode": "nearest", "coordinate_transformation_mode": "align_corners", "nearest_mode": "round_prefer_ceil"},
         opset=13, id="Resize-nearest-align-corners"),
    case("Resize", [IMG, None, f32(1, 1, 1.5, 2)],
         {"mode": "nearest", "coordinate_transformation_mode": "pytorch_half_pixel", "nearest_mode": "ceil"},
         opset=13, id="Resize-nearest-pytorch-half-pixel"),
    case("Resize", [IMG, None, f32(1, 1, 1.5, 2)],
         {"mode": "linear", "coordinate_transformation_mode": "pytorch_half_pixel"}, opset=13,
         id="Resize-linear-pytorch-half-pixel"),
    case("Resize", [IMG, None, None, i64(1, 2, 3, 2)], {"mode": "linear"}, opset=13, id="Resize-linear-down"),
    case("Resize", [IMG, None, None, i64(1, 2, 7, 8)],
         {"mode": "linear", "coordinate_transformation_mode": "align_corners"}, opset=13,
         id="Resize-linear-align-corners"),
    case("Resize", [IMG, None, f32(1, 1, 2, 3)], {"mode": "linear", "coordinate_transformation_mode": "asymmetric"},
         opset=13, id="Resize-linear-asymmetric"),
    case("Resize", [IMG, None, f32(1, 1, 2, 1.5)], {"mode": "cubic"}, opset=13, id="Resize-cubic"),
    case("Resize", [IMG, None, None, i64(1, 2, 3, 9)], {"mode": "cubic", "cubic_coeff_a": -0.5, "exclude_outside": 1},
         opset=13, id="Resize-cubic-exclude-outside"),
    case("Resize", [IMG, None, None, i64(8, 9)], {"mode": "linear", "axes": [2, 3]}, opset=18, id="Resize-18-axes"),
    case("Resize", [IMG, f32(1, 1, 2, 2)], {"mode": "nearest"}, opset=10),
    case("Resize", [IMG, f32(1, 1, 0.5, 0.6)], {"mode": "nearest"}, opset=10, id="Resize-10-nearest-down"),
    case("Resize", [IMG, f32(1, 1, 2, 1.5)], {"mode": "linear"}, opset=10, id="Resize-10-linear"),
    case("Resize", [IMG, None, None, i64(1, 2, 7, 3)],
         {"mode": "nearest", "coordinate_transformation_mode": "tf_half_pixel_for_nn"}, opset=13,
         id="Resize-nearest-tf-half-pixel"),
    case("Resize", [IMG, None, f32(1, 1, 1.7, 0.8)],
         {"mode": "linear", "coordinate_transformation_mode": "half_pixel_symmetric"}, opset=19,
         id="Resize-linear-half-pixel-symmetric"),
    case("Resize", [IMG, None, f32(1, 1, 0.5, 0.5)], {"mode": "nearest"}, opset=13, id="Resize-nearest-down"),
    case("Resize", [IMG, None, f32(1, 1, 2.5, 0.6)],
         {"mode": "cubic", "coordinate_transformation_mode": "align_corners"}, opset=13,
         id="Resize-cubic-align-corners"),
    case("Upsample", [IMG, f32(1, 1, 2, 2)], {"mode": "linear"}, opset=9, id="Upsample-linear"),
    case("Upsample", [IMG, f32(1, 1, 2, 3)], {"mode": "nearest"}, opset=9),
    case("ReduceSum", [X4], {"axes": [1, -1], "keepdims": 0}, opset=11),
    case("ReduceSum", [X4, i64(1, -1)], {"keepdims": 0}, opset=13),
    case("ReduceSum", [X4], {"noop_with_empty_axes": 1}, opset=13, id="ReduceSum-13-noop"),
    case("ReduceSum", [X4], opset=13, id="ReduceSum-13-all"),
    case("ReduceMean", [X4], {"axes": [-1]}, opset=17),
    case("ReduceMean", [X4, i64(-1)], opset=18),
    case("ReduceMax", [X4], {"axes": [0, 2]}, opset=17),
    case("ReduceMin", [X4, i64(-3)], {"keepdims": 0}, opset=18),
    case("ReduceProd", [pos(2, 3, 4)], {"axes": [0, 2]}, opset=17),
    case("ReduceL1", [X4], {"axes": [1]}, opset=17),
    case("ReduceL2", [X4], {"axes": [1, 3]}, opset=17),
    case("ReduceL2", [X4, i64(2)], opset=18),
    case("ReduceSumSquare", [X4], {"axes": [2]}, opset=17),
    case("ReduceLogSumExp", [X4], {"axes": [-1]}, opset=17),
    case("ArgMax", [TIES], {"axis": 1, "keepdims": 0}),
    case("ArgMax", [TIES], {"axis": -1, "select_last_index": 1}, id="ArgMax-last"),
    case("ArgMin", [TIES], {"axis": 0, "select_last_index": 1}),
    case("ArgMax", [np.array([[3, 9, 9, 1]], np.int32)], {"axis": -1, "keepdims": 0}, id="ArgMax-int32"),
    case("Conv", [IMG, Init(r(4, 1, 3, 3)), Init(r(4))], {"group": 2, "strides": [2, 1], "dilations": [1, 2],
                                                          "pads": [1, 0, 0, 2]}),
    case("Conv", [IMG, Init(r(3, 2, 3, 2))], {"auto_pad": "SAME_UPPER", "strides": [2, 2]}, id="Conv-same-upper"),
    case("Conv", [r(1, 2, 9), Init(r(3, 2, 3)), Init(r(3))], {"pads": [1, 1]}, id="Conv-1d"),
    case("ConvTranspose", [IMG, Init(r(2, 3, 3, 3)), Init(r(3))],
         {"strides": [2, 2], "pads": [1, 1, 1, 1], "output_padding": [1, 1]}),
    case("ConvTranspose", [IMG, Init(r(2, 2, 2, 2))], {"strides": [2, 1], "group": 2, "pads": [0, 1, 1, 0]},
         id="ConvTranspose-groups"),
    case("Conv", [IMG, Init(r(3, 2, 2, 3))], {"auto_pad": "SAME_LOWER", "strides": [1, 2]}, id="Conv-same-lower"),
    case("Conv", [IMG, Init(r(3, 2, 2, 3))], {"auto_pad": "VALID", "strides": [2, 2]}, id="Conv-valid"),
    case("ConvTranspose", [IMG, Init(r(2, 3, 3, 3))], {"strides": [2, 2], "output_shape": [9, 10]},
         id="ConvTranspose-output-shape"),
    case("ConvTranspose", [IMG, Init(r(2, 3, 3, 4))], {"strides": [2, 3], "auto_pad": "SAME_UPPER"},
         id="ConvTranspose-same-upper"),
    case("ConvTranspose", [IMG, Init(r(2, 3, 3, 4))], {"strides": [2, 3], "auto_pad": "SAME_LOWER"},
         id="ConvTranspose-same-lower"),
    case("ConvTranspose", [IMG, Init(r(2, 1, 2, 2))], {"dilations": [2, 1]}, id="ConvTranspose-dilations"),
    case("MaxPool", [IMG], {"kernel_shape": [2, 3], "strides": [2, 1], "pads": [1, 1, 0, 1]}),
    case("MaxPool", [IMG], {"kernel_shape": [2, 2], "strides": [2, 2], "ceil_mode": 1}, id="MaxPool-ceil"),
    case("MaxPool", [IMG], {"kernel_shape": [2, 2], "dilations": [2, 1], "pads": [1, 0, 1, 1]},
         id="MaxPool-dilations"),
    case("MaxPool", [IMG], {"kernel_shape": [3, 2], "strides": [2, 2], "auto_pad": "SAME_LOWER"}, id="MaxPool-same"),
    case("GlobalMaxPool", [IMG]),
    case("AveragePool", [IMG], {"kernel_shape": [3, 3], "pads": [1, 1, 1, 1]}),
    case("AveragePool", [IMG], {"kernel_shape": [2, 2], "strides": [2, 2], "pads": [1, 1, 1, 1],
                                "count_include_pad": 1}, id="AveragePool-include-pad"),
    case("GlobalAveragePool", [IMG]),
    case("InstanceNormalization", [IMG, Init(pos(2)), Init(r(2))], {"epsilon": 1e-3}),
    case("LayerNormalization", [r(2, 3, 4), Init(pos(3, 4)), Init(r(3, 4))], {"axis": -2}),
    case("LayerNormalization", [r(2, 3, 4), Init(pos(4))], id="LayerNormalization-no-bias"),
    case("LayerNormalization", [r(2, 3, 4), Init(pos(4)), Init(r(4))], n_out=3, id="LayerNormalization-stats"),
    case("GroupNormalization", [r(2, 4, 3, 3), Init(pos(2)), Init(r(2))], {"num_groups": 2}, opset=18),
    case("GroupNormalization", [r(2, 4, 3, 3), Init(pos(4)), Init(r(4))], {"num_groups": 2}, opset=21),
    case("BatchNormalization", [IMG, Init(pos(2)), Init(r(2)), Init(r(2)), Init(pos(2))]),
    case("CumSum", [r(3, 4), scalar(1)]),
    case("CumSum", [r(3, 4), scalar(-2)], {"exclusive": 1, "reverse": 1}, id="CumSum-exclusive-reverse"),
    case("CumSum", [r(3, 4), scalar(1)], {"exclusive": 1}, id="CumSum-exclusive"),
    case("Trilu", [r(2, 4, 5), scalar(1)], opset=14),
    case("Trilu", [r(2, 4, 5), scalar(-1)], {"upper": 0}, opset=14, id="Trilu-lower"),
    case("Trilu", [r(4, 4)], {"upper": 0}, opset=14, id="Trilu-default-k"),
    case("NonZero", [np.array([[1.0, 0.0, 2.0], [0.0, 0.0, -1.0]], np.float32)]),
    case("TopK", [r(3, 6), i64(3)], {"axis": -1}, n_out=2),
    case("TopK", [r(5, 2), i64(2)], {"axis": 0, "largest": 0}, n_out=2, id="TopK-smallest"),
    case("OneHot", [np.array([0, 2, -1], np.int64), scalar(4), f32(0.5, 2.0)], {"axis": 0}),
    case("DepthToSpace", [r(1, 8, 2, 3)], {"blocksize": 2}),
    case("DepthToSpace", [r(1, 8, 2, 3)], {"blocksize": 2, "mode": "CRD"}, id="DepthToSpace-CRD"),
    case("SpaceToDepth", [r(1, 2, 4, 6)], {"blocksize": 2}),
    case("Dropout", [r(3, 4)], opset=13),
    case("EyeLike", [r(3, 4)], {"k": 1}),
]


@pytest.mark.parametrize(("op", "inputs", "attrs", "opset", "n_out"), CASES)
def test_single_op_matches_onnxruntime(op: str, inputs: list[Any], attrs: dict[str, Any], opset: int,
                                       n_out: int) -> None:
    model, feeds = single_node(op, inputs, attrs, opset, n_out)
    expected = ort_run(model, feeds)
    twin = OnnxTwin(model, name=op, compute_dtype=None)
    got = twin(**feeds)
    assert len(got) == len(expected)
    for g, e in zip(got, expected):
        assert tuple(g.shape) == e.shape, f"shape {tuple(g.shape)} != onnxruntime's {e.shape}"
        assert g.dtype == torch.from_numpy(np.asarray(e)).dtype, f"dtype {g.dtype} != onnxruntime's {e.dtype}"
        assert relative_difference(g, e) <= 1e-6


def test_relative_difference_handles_infinities() -> None:
    a = np.array([-np.inf, 1.0, np.nan], np.float32)
    assert relative_difference(a, a.copy()) == 0.0
    assert relative_difference(a, np.array([np.inf, 1.0, np.nan], np.float32)) == math.inf
    assert relative_difference(np.zeros((2, 2)), np.zeros(4)) == math.inf
    expected = 1e-3 / math.sqrt(1.0 + 2.001**2)
    assert relative_difference(np.array([1.0, 2.0]), np.array([1.0, 2.001])) == pytest.approx(expected)


def test_shape_subgraph_with_dynamic_sizes(tmp_path: Path) -> None:
    """Shape -> Gather -> Unsqueeze -> Concat -> Reshape / Expand / ConstantOfShape / Range, from a traced module."""

    class ShapeGames(nn.Module):
        def forward(self, x: torch.Tensor) -> torch.Tensor:
            b, c, h, w = x.shape
            y = x.reshape(b, c, h * w).transpose(1, 2)
            ramp = torch.arange(h * w, dtype=x.dtype)[None, :, None].expand(b, h * w, c)
            zeros = torch.zeros(b, 1, c, dtype=x.dtype)
            return torch.cat([y + ramp, zeros], dim=1).flip(1)

    module = ShapeGames()
    path = export(module, (torch.randn(2, 3, 4, 5),), tmp_path / "shapes.onnx", ["x"], ["y"],
                  {"x": {0: "b", 2: "h", 3: "w"}, "y": {0: "b", 1: "n"}})
    twin = OnnxTwin(onnx.load(str(path)))
    x = torch.randn(3, 3, 2, 6, requires_grad=True)
    (out,) = twin(x)
    ref = module(x)
    assert torch.allclose(out, ref)
    assert check_twin(twin, path, {"x": x.detach().numpy()}, rtol=1e-6) <= 1e-6
    out.sum().backward()
    assert torch.equal(x.grad, torch.ones_like(x))


def test_deepcopy_keeps_names() -> None:
    model, feeds = single_node("Gemm", [r(2, 3), Init(r(3, 4)), Init(r(4))])
    twin = OnnxTwin(model)
    clone = copy.deepcopy(twin)
    assert clone.initializer_names() == ["in1", "in2"]
    torch.testing.assert_close(clone(**feeds)[0], twin(**feeds)[0])
