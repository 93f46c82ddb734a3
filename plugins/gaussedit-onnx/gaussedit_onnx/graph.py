"""Small ONNX graph edits made at load time (on a copy; the export on disk is never modified)."""

from __future__ import annotations

from pathlib import Path

RANDOM_OPS = ("RandomNormal", "RandomNormalLike", "RandomUniform", "RandomUniformLike")


def load_model(path: str | Path, *, label: str):
    """``onnx.load`` with its external data; a ConfigError naming the file when it cannot be read."""
    import onnx

    from gaussedit.errors import ConfigError

    try:
        return onnx.load(str(path))
    except Exception as exc:  # protobuf and file errors
        raise ConfigError(f"{label} is not a readable ONNX model ({type(exc).__name__}: {exc}); re-export it") from None


def without_random_ops(model):
    """(a copy of ``model`` whose random ops output zeros, the number of ops replaced).

    diffusers' conversion script exports the VAE encoder as ``mean + std · randn``; with the noise at zero the graph
    returns the posterior mean, so encoding is deterministic (same seed, same bytes). ``*Like`` ops become
    ``Sub(x, x)`` (zeros of x's shape and type), the others a zero constant of their declared shape and dtype.
    """
    import onnx
    from onnx import helper, numpy_helper

    if not any(node.op_type in RANDOM_OPS for node in model.graph.node):
        return model, 0
    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    replaced = 0
    for index, node in enumerate(copy.graph.node):
        if node.op_type not in RANDOM_OPS:
            continue
        if node.op_type.endswith("Like"):
            new = helper.make_node("Sub", [node.input[0], node.input[0]], list(node.output), name=node.name + "_zeros")
        else:
            attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
            import numpy as np

            dtype = helper.tensor_dtype_to_np_dtype(int(attrs.get("dtype", onnx.TensorProto.FLOAT)))
            zeros = numpy_helper.from_array(np.zeros(list(attrs["shape"]), dtype=dtype))
            new = helper.make_node("Constant", [], list(node.output), name=node.name + "_zeros", value=zeros)
        copy.graph.node[index].CopyFrom(new)
        replaced += 1
    return copy, replaced
