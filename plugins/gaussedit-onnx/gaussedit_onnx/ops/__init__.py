"""Torch implementations of ONNX operators: the op registry behind the torch twin (:mod:`gaussedit_onnx.twin`).

Every supported ONNX op type (default domain, ``""`` / ``"ai.onnx"``) maps to one small *converter* in
:data:`OPS`, registered with :func:`register`. A converter is called once per node evaluation as
``converter(node, inputs, ctx) -> list[Tensor]``:

- ``node``: the :class:`OnnxNode` record (name, op type, input/output names, decoded attributes);
- ``inputs``: the node's input values in ONNX order, ``None`` for an omitted optional input (an empty input name),
  the list as long as the node's input list (trailing optional inputs that the node leaves out are absent, so
  converters read optional inputs with :func:`opt`);
- ``ctx``: an :class:`OpContext` with the graph's default-domain opset, the compute dtype and the device.

It returns the node's outputs in ONNX order (it may return more than the node names; extra ones are dropped).

Conventions:

- Only torch ops touch float data, so everything is differentiable w.r.t. float inputs and initializers. Shape-like
  arguments (Reshape's shape, Slice's starts, Pad's pads, ...) are int64 tensors that flow through the graph like any
  value and are read with ``.tolist()`` where an op needs Python ints; index arrays (Resize, Pad's reflect mode) are
  computed with torch and are not differentiated.
- ``ctx.compute_dtype`` (float32 by default): float16, bfloat16 and float32 tensors are all evaluated in that
  dtype (constants, ``Cast(to=FLOAT16)``, ``ConstantOfShape`` values, ...); float64 stays float64; None evaluates in
  the graph's own dtypes. Integer and bool tensors keep their ONNX dtypes (int32 vs int64 matters to ONNX).
- Opset-dependent forms are handled inside the converter from ``ctx.opset`` (e.g. Squeeze's axes attribute before
  opset 13 and input from 13, Softmax's flattening before opset 13).
- Deterministic: ``RandomNormal``, ``RandomNormalLike``, ``RandomUniform`` and ``RandomUniformLike`` evaluate to
  ZEROS of the requested shape and dtype (not to the distribution's mean): the diffusers VAE-encoder export samples
  ``mean + std * randn`` inside the graph, and the twin then yields the posterior mean. ``Dropout`` is the identity.
- A converter may carry a ``twin_check(node, opset) -> str | None`` attribute (set by ``register(check=...)``) that
  the twin calls at construction: a returned string is the reason the node's attribute form is not supported.
  Converters raise :class:`OpUnsupported` for forms they only detect at run time.

Known approximations: ``TopK`` breaks ties like ``torch.topk`` (ONNX asks for the lower index first);
``ArgMax``/``ArgMin``/``ReduceMax``/``ReduceMin`` gradients follow torch (ties share the gradient).
"""

from __future__ import annotations

from gaussedit_onnx.ops import elementwise, linalg, reduce, resize, tensors  # noqa: F401  (register the converters)
from gaussedit_onnx.ops.core import (
    ONNX_TO_TORCH,
    OPS,
    RANDOM_OPS,
    OnnxNode,
    OpContext,
    OpConverter,
    OpUnsupported,
    numpy_to_torch,
    opt,
    register,
)

__all__ = [
    "ONNX_TO_TORCH", "OPS", "RANDOM_OPS", "OnnxNode", "OpContext", "OpConverter", "OpUnsupported", "numpy_to_torch",
    "opt", "register",
]  # fmt: skip
