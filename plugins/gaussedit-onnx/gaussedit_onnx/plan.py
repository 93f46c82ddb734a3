"""The memory and time an ``sd-onnx`` / ``mvdream-onnx`` model will need, from the export's shapes alone.

Nothing is loaded: each graph is read without its weights, its external initializers become inputs of the same
shape, and onnxruntime's symbolic shape inference gives every intermediate tensor's shape at the run's sizes
(:func:`graph_profile`). From those:

* **weights**: the graph files and the external data they name (onnxruntime holds one copy); the twin holds the
  VAE encoder's weights once more; an int8 UNet's MatMul weights take a quarter.
* **UNet activations per row**: the largest set of tensors alive at once when the nodes run in graph order, times
  :data:`ORT_WORKSPACE` (onnxruntime's own buffers: im2col, GEMM packing, arena rounding; measured on SD 1.5 at
  64² latents: 1.03 GiB alive -> 1.5 GiB resident per row). Rows per call are the user's ``unet_batch``, or what
  the budget allows, as :class:`~gaussedit_onnx.batching.RowBudget` will choose.
* **twin activations per image**: the tensors autograd keeps for the backward (the inputs of convolutions,
  products and norms, the outputs of sigmoids and softmaxes; a fused SiLU keeps x only; views resolved: SD 1.5 at
  512²: 4.43 GiB), for as many images as ``vae_backward = "auto"`` will store (the budget's share), one more
  recomputed at a time for the others.
* **time**: the multiply-adds of every Conv, MatMul and Gemm, over this machine's measured throughput
  (:func:`calibrate_gflops`, a one-second matrix product) times the efficiencies :data:`EFFICIENCY` of each
  engine measured with ``benchmarks/realscale.py``.
"""

from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaussedit.memory import GIB
from gaussedit.planning import PlanItem, PlanRequest, ResourcePlan
from gaussedit_onnx.batching import DEFAULT_FRACTION, call_cap

logger = logging.getLogger(__name__)

ORT_WORKSPACE = 1.45
"""onnxruntime's resident activations over the tensors alive at once (SD 1.5's UNet, one 64² row, CPU)."""

TWIN_WORKSPACE = 1.0
"""The twin's resident stored activations over :attr:`GraphProfile.saved` (SD 1.5's VAE at 512²: 4.43 GiB
estimated, 4.1-4.6 GiB measured)."""

EFFICIENCY = {"unet": 1.0, "twin_forward": 1.05, "twin_backward": 1.5, "ort_encoder": 1.0, "tiny": 0.7}
"""Achieved throughput of each part over :func:`calibrate_gflops` (a 768³ float32 matrix product), measured with
``benchmarks/realscale.py`` on SD 1.5 at 512² on the 2-core AVX2 CPU: UNet 38 GFLOP/s, twin forward 39, twin
backward (input gradients only: about the forward's multiply-adds) 56, tiny encoder (width 32) 26, against a
calibration of 36.6. ``ort_encoder`` is assumed like the UNet."""

DEFAULT_GFLOPS = 37.0
"""Matrix-product throughput assumed without a calibration (the 2-core AVX2 CPU's)."""

INT8_TIME = 0.92
"""UNet time with int8 MatMul weights over fp32 (onnxruntime, AVX2 without VNNI: 29.4 s against 32.0 s for a
64² CFG pair)."""
"""Achieved multiply-add throughput of each part over :func:`calibrate_gflops` (2-core AVX2 CPU, SD 1.5)."""

_ELEMENT_BYTES = {1: 4, 10: 2, 11: 8, 7: 8, 6: 4, 9: 1, 2: 1, 3: 1, 5: 2, 16: 2}


@dataclass(frozen=True)
class GraphProfile:
    """One graph at given input sizes.

    Attributes:
        weights: bytes of the graph file and its external data.
        peak_live: the most bytes of intermediate tensors alive at once (graph order, freed after last use).
        total: bytes of all intermediate tensors (what autograd would keep).
        flops: floating-point operations of Conv, ConvTranspose, MatMul and Gemm (2 per multiply-add).
        unknown: intermediate tensors whose shape could not be inferred (0 when the figures are complete).
        matmul_weight_bytes: bytes of initializers that are MatMul weights (int8 quantization takes 1/4 of them).
        saved: bytes autograd keeps for the backward of the twin (:func:`_saved_names`).
    """

    weights: int
    peak_live: int
    total: int
    flops: float
    unknown: int
    matmul_weight_bytes: int
    saved: int = 0


def _dims(value) -> list[int] | None:
    t = value.type.tensor_type
    dims = [d.dim_value if d.HasField("dim_value") else None for d in t.shape.dim]
    return None if any(d is None for d in dims) else dims


@functools.lru_cache(maxsize=16)
def graph_profile(model_path: Path, input_dims: tuple[tuple[str, tuple[int, ...]], ...]) -> GraphProfile:
    """:class:`GraphProfile` of ``model_path`` with the inputs at ``input_dims`` ((name, shape) pairs)."""
    import onnx
    from onnxruntime.tools.symbolic_shape_infer import SymbolicShapeInference

    from gaussedit_onnx.fingerprint import external_files

    model = onnx.load(str(model_path), load_external_data=False)
    weights = sum(p.stat().st_size for p in [model_path, *external_files(model_path)])
    matmul_inputs = {i for n in model.graph.node if n.op_type in ("MatMul", "Gemm") for i in n.input[1:2]}
    matmul_weight_bytes = 0
    kept = []
    for init in model.graph.initializer:
        size = int(np.prod(init.dims)) * _ELEMENT_BYTES.get(init.data_type, 4)
        if init.name in matmul_inputs:
            matmul_weight_bytes += size
        if init.data_location == onnx.TensorProto.EXTERNAL:
            model.graph.input.append(onnx.helper.make_tensor_value_info(init.name, init.data_type, list(init.dims)))
        else:
            kept.append(init)
    del model.graph.initializer[:]
    model.graph.initializer.extend(kept)
    wanted = dict(input_dims)
    for value in model.graph.input:
        if value.name in wanted:
            for dim, size in zip(value.type.tensor_type.shape.dim, wanted[value.name]):
                dim.Clear()
                dim.dim_value = int(size)
    inferred = SymbolicShapeInference.infer_shapes(model, auto_merge=True, guess_output_rank=True)
    infos = {v.name: v for v in [*inferred.graph.value_info, *inferred.graph.output, *inferred.graph.input]}
    initializers = {i.name for i in inferred.graph.initializer} | {i.name for i in model.graph.input if i.name not in wanted}

    init_dims = {i.name: list(i.dims) for i in inferred.graph.initializer}

    def shape(name: str) -> list[int] | None:
        if name in init_dims:
            return init_dims[name]
        value = infos.get(name)
        return None if value is None else _dims(value)

    def nbytes(name: str) -> int | None:
        value = infos.get(name)
        if value is None:
            return None
        dims = _dims(value)
        return None if dims is None else int(np.prod(dims)) * _ELEMENT_BYTES.get(value.type.tensor_type.elem_type, 4)

    last_use: dict[str, int] = {}
    for index, node in enumerate(inferred.graph.node):
        for name in node.input:
            last_use[name] = index
    live = peak = total = unknown = 0
    alive: dict[str, int] = {}
    flops = 0.0
    for index, node in enumerate(inferred.graph.node):
        for name in node.output:
            size = nbytes(name)
            if size is None:
                unknown += 1
                continue
            total += size
            alive[name] = size
            live += size
        peak = max(peak, live)
        flops += _node_flops(node, shape)
        for name in node.input:
            if last_use.get(name) == index and name in alive and name not in initializers:
                live -= alive.pop(name)
    saved = sum(nbytes(name) or 0 for name in _saved_names(inferred.graph.node, initializers))
    return GraphProfile(weights, peak, total, flops, unknown, matmul_weight_bytes, saved)


_VIEWS = {"Reshape", "Unsqueeze", "Squeeze", "Flatten", "Identity"}
_SAVE_INPUTS = {"Conv", "ConvTranspose", "MatMul", "Gemm", "InstanceNormalization", "LayerNormalization",
                "GroupNormalization", "Div", "Pow", "Erf", "Mul"}  # fmt: skip
_SAVE_OUTPUT = {"Sigmoid", "Tanh", "Exp", "Softmax", "Sqrt"}


def _saved_names(nodes, constants: set[str]) -> set[str]:
    """The tensors torch autograd keeps when the twin evaluates ``nodes`` with gradients (views resolved to the
    tensor they view): inputs of convolutions, products, norms, divisions; outputs of sigmoid, exp, softmax,
    sqrt; a SiLU (``x * sigmoid(x)``, fused by the twin) keeps only x."""
    alias: dict[str, str] = {}

    def root(name: str) -> str:
        while name in alias:
            name = alias[name]
        return name

    producer = {o: n for n in nodes for o in n.output}
    saved: set[str] = set()
    for node in nodes:
        if node.op_type in _VIEWS and node.input:
            alias[node.output[0]] = node.input[0]
            continue
        if node.op_type == "Mul":
            sources = [producer.get(i) for i in node.input]
            sig = next((s for s in sources if s is not None and s.op_type == "Sigmoid"), None)
            if sig is not None and sig.input[0] in node.input:  # SiLU: the twin keeps x only
                saved.add(root(sig.input[0]))
                saved.discard(root(sig.output[0]))
                continue
        if node.op_type in _SAVE_INPUTS:
            saved.update(root(i) for i in node.input if i and i not in constants)
        if node.op_type in _SAVE_OUTPUT:
            saved.add(root(node.output[0]))
    return {n for n in saved if n not in constants}


def _node_flops(node, shape) -> float:
    if node.op_type in ("Conv", "ConvTranspose"):
        out, w = shape(node.output[0]), shape(node.input[1])
        if out is None or w is None:
            return 0.0
        group = next((a.i for a in node.attribute if a.name == "group"), 1) or 1
        per_output = int(np.prod(w[1:])) if node.op_type == "Conv" else int(np.prod(w[2:])) * w[0] // group
        return 2.0 * int(np.prod(out)) * per_output
    if node.op_type in ("MatMul", "Gemm"):
        out, a = shape(node.output[0]), shape(node.input[0])
        if out is None or a is None:
            return 0.0
        trans_a = next((x.i for x in node.attribute if x.name == "transA"), 0)
        k = a[-2] if trans_a else a[-1]
        return 2.0 * int(np.prod(out)) * k
    return 0.0


@functools.lru_cache(maxsize=1)
def calibrate_gflops(seconds: float = 1.0) -> float:
    """This machine's float32 matrix-product throughput (GFLOP/s) with torch's threads, timed for ~``seconds``."""
    import torch

    a = torch.randn(768, 768)
    b = torch.randn(768, 768)
    torch.mm(a, b)
    flops, start = 0.0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        torch.mm(a, b)
        flops += 2.0 * 768**3
    return flops / (time.perf_counter() - start) / 1e9


def unet_dims(unet_path: Path, latent_hw: tuple[int, int], rows: int) -> tuple[tuple[str, tuple[int, ...]], ...]:
    """The UNet graph's input shapes for ``rows`` rows of ``latent_hw`` latents (graph_profile's ``input_dims``)."""
    import onnx

    model = onnx.load(str(unet_path), load_external_data=False)
    inputs = {v.name: v for v in model.graph.input}
    hidden = inputs["encoder_hidden_states"].type.tensor_type.shape.dim
    length = hidden[1].dim_value or 77
    width = hidden[2].dim_value or 768
    sample = inputs["sample"].type.tensor_type.shape.dim
    channels = sample[1].dim_value or 4
    h, w = latent_hw
    dims: list[tuple[str, tuple[int, ...]]] = [("sample", (rows, channels, h, w)), ("encoder_hidden_states", (rows, length, width))]
    timestep = inputs["timestep"].type.tensor_type.shape.dim
    dims.append(("timestep", (rows,) if len(timestep) else ()))
    if "camera" in inputs:
        dims.append(("camera", (rows, 16)))
    return tuple(dims)


def unet_row_estimate(unet_path: Path):
    """``key -> bytes``: the resident activations of one call's row (one sample's frames for MVDream) from the
    UNet graph's shapes, for :class:`~gaussedit_onnx.batching.RowBudget`'s ``estimate``. Keys are ``(C, h, w)``
    or ``((C, h, w), frames)``, as :class:`~gaussedit_onnx.networks.OnnxUNet` makes them."""

    def estimate(key) -> int:
        shape, rows = (key[0], int(key[1])) if len(key) == 2 and isinstance(key[0], tuple) else (key, 1)
        profile = graph_profile(Path(unet_path), unet_dims(unet_path, (int(shape[-2]), int(shape[-1])), rows))
        return int(profile.peak_live * ORT_WORKSPACE)

    return estimate


def plan_model(config, request: PlanRequest) -> ResourcePlan:
    """The :class:`ResourcePlan` of an ``sd-onnx`` / ``mvdream-onnx`` config (see the module docstring)."""
    from gaussedit_onnx.layout import find_export

    export = find_export(config.path)
    plan = ResourcePlan()
    frames = int(getattr(config, "frames", 1))
    rows = request.images * (2 if request.cfg else 1)
    latent_hw = (request.resolution[0] // 8, request.resolution[1] // 8)
    unet = graph_profile(export.models["unet"], unet_dims(export.models["unet"], latent_hw, 1))
    unet_weights = unet.weights
    if config.unet_quantization == "int8":
        unet_weights = unet.weights - unet.matmul_weight_bytes * 3 // 4
    plan.resident.append(PlanItem("unet weights", unet_weights, note="int8 MatMul weights" if unet_weights != unet.weights else ""))
    for name in ("text_encoder", "vae_decoder"):
        if name in export.models:
            plan.resident.append(PlanItem(f"{name} weights", graph_profile(export.models[name], ()).weights))
    per_row = int(unet.peak_live * ORT_WORKSPACE)
    resident_now = sum(i.bytes for i in plan.resident)
    fraction_budget = int(config.memory_budget_gib * GIB) if config.memory_budget_gib else int(
        max(request.budget_bytes - resident_now, 0) * DEFAULT_FRACTION
    )  # as RowBudget computes it at the call, with this model's weights loaded
    cap = call_cap(config.providers)
    unet_budget = min(fraction_budget, cap) if cap is not None else fraction_budget
    if config.unet_batch is not None:
        rows_per_call = min(rows, int(config.unet_batch))
    else:
        rows_per_call = max(1, min(rows, unet_budget // max(per_row, 1)))
    if frames > 1:
        rows_per_call = max(frames, rows_per_call - rows_per_call % frames)
    plan.settings["unet_rows_per_call"] = rows_per_call
    unet_transient = PlanItem("unet activations", per_row * rows_per_call, note=f"{per_row / GIB:.2f} GiB/row x {rows_per_call}")
    gflops = calibrate_gflops() if request.calibrate else DEFAULT_GFLOPS
    plan.settings["machine_gflops"] = round(gflops, 1)
    unet_seconds = unet.flops * rows / (gflops * 1e9 * EFFICIENCY["unet"])
    if config.unet_quantization == "int8":
        unet_seconds *= INT8_TIME
    plan.time.append(PlanItem("unet", seconds=unet_seconds, note=f"{unet.flops / 1e9:.0f} GFLOP/row x {rows} rows"))
    h, w = request.resolution
    encoder = graph_profile(export.models["vae_encoder"], (("sample", (1, 3, h, w)),))
    plan.resident.append(PlanItem("vae_encoder weights (onnxruntime)", encoder.weights))
    codec_transient = 0
    stored_total = 0
    if config.vae_gradient == "twin":
        plan.resident.append(PlanItem("vae_encoder weights (twin)", encoder.weights))
        stored = int(encoder.saved * TWIN_WORKSPACE)
        if config.vae_backward == "store" or request.images == 1:
            kept = request.images
        elif config.vae_backward == "checkpoint":
            kept = 0
        else:
            kept = max(1, min(request.images, fraction_budget // max(stored, 1)))
        plan.settings["vae_backward"] = {"stored_images": kept, "checkpointed_images": request.images - kept}
        stored_total = stored * kept
        recomputed = request.images - kept
        forward = encoder.flops * request.images / (gflops * 1e9 * EFFICIENCY["twin_forward"])
        backward = encoder.flops * request.images / (gflops * 1e9 * EFFICIENCY["twin_backward"])
        plan.time.append(PlanItem("codec forward (twin)", seconds=forward))
        again = forward * recomputed / request.images
        plan.time.append(PlanItem("codec backward (twin)", seconds=backward + again,
                                  note=f"{recomputed} image(s) computed again" if recomputed else ""))  # fmt: skip
        plan.transient.append(PlanItem("twin stored activations", stored_total, note=f"{stored / GIB:.2f} GiB/image x {kept}"))
        # the backward: the stored images' working set, then each checkpointed one recomputed alone
        work = int(encoder.peak_live)
        backward_peak = max(stored_total + work, (stored + work) if recomputed else 0)
        extra = max(unet_transient.bytes + stored_total, backward_peak) - stored_total
        label = "unet activations" if unet_transient.bytes + stored_total >= backward_peak else "twin backward working set"
        plan.transient.append(PlanItem(label, extra, note=unet_transient.note if label.startswith("unet") else ""))
        plan.minimum_transient = max(per_row * frames, stored + work)
    elif config.vae_gradient == "tiny":
        width = config.tiny_distill.width if not config.tiny_encoder else 64
        per_image = int(14 * width * h * w * 4)
        codec_transient = per_image * request.images
        tiny_flops = 2.0 * h * w * 9 * width * width * (3 + 9 / 4 + 9 / 16 + 9 / 64)
        plan.time.append(PlanItem("codec forward (tiny)", seconds=tiny_flops * request.images / (gflops * 1e9 * EFFICIENCY["tiny"])))
        plan.time.append(PlanItem("codec backward (tiny)", seconds=tiny_flops * request.images / (gflops * 1e9 * EFFICIENCY["tiny"])))
        if config.tiny_values == "exact":
            plan.time.append(PlanItem("codec forward (onnxruntime)", seconds=encoder.flops * request.images / (gflops * 1e9 * EFFICIENCY["ort_encoder"])))
        plan.transient.append(PlanItem("tiny encoder activations", codec_transient, note=f"{per_image / GIB:.2f} GiB/image"))
    else:  # decoded-target: two decoder calls per backward, no stored activations
        decoder = graph_profile(export.models["vae_decoder"], (("latent_sample", (1, 4, h // 8, w // 8)),))
        plan.time.append(PlanItem("codec forward (onnxruntime)", seconds=encoder.flops * request.images / (gflops * 1e9 * EFFICIENCY["ort_encoder"])))
        plan.time.append(PlanItem("codec backward (2 decoder calls)", seconds=2 * decoder.flops * request.images / (gflops * 1e9 * EFFICIENCY["ort_encoder"])))
        codec_transient = int(encoder.peak_live * ORT_WORKSPACE)
        plan.transient.append(PlanItem("encoder activations (onnxruntime)", codec_transient))
    if config.vae_gradient != "twin":
        plan.transient.insert(0, unet_transient)
        plan.minimum_transient = per_row * frames + codec_transient // max(request.images, 1)
    if unet.unknown or encoder.unknown:
        plan.settings["shapes_unknown"] = unet.unknown + encoder.unknown
    role = request.role
    plan.options = [
        f"{role}.model_params.unet_batch = 1 (UNet activations {per_row / GIB:.1f} GiB instead of {per_row * rows_per_call / GIB:.1f})",
        f"{role}.model_params.vae_backward = 'checkpoint' (one image's twin activations at a time)",
        f"{role}.model_params.vae_gradient = 'tiny' (a tiny encoder instead of the twin's stored activations)",
        "a lower edit.resolution (the model follows it: activations scale with the pixels, attention with their square)",
        f"{role}.model_params.unet_quantization = 'int8' (UNet MatMul weights in a quarter of the memory)",
    ]
    return plan
