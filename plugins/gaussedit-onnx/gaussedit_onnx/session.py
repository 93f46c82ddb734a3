"""onnxruntime sessions whose input and output names, dtypes and shapes are read from the graph, never assumed.

:class:`OnnxSession` wraps one ``InferenceSession``: it casts every feed to the dtype its input declares (fp16,
int32 ...) and returns float outputs as float32 torch tensors, so callers never see the graph's precision.
Providers and thread counts are explicit parameters; a provider that this onnxruntime build lacks is a
ConfigError that says which package brings it (CUDA needs ``onnxruntime-gpu``).

``initializers`` replaces initializer values when the session is created (onnxruntime's
``SessionOptions.add_initializer``), without touching the graph or the files: concept tokens
(:mod:`gaussedit_onnx.concepts`) extend the token-embedding table and swap cross-attention weights this way.
onnxruntime reads the values from the numpy buffers for the session's whole life, so the session keeps them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError

logger = logging.getLogger(__name__)

ORT_DTYPES: dict[str, Any] = {
    "tensor(float)": np.float32,
    "tensor(float16)": np.float16,
    "tensor(double)": np.float64,
    "tensor(int64)": np.int64,
    "tensor(int32)": np.int32,
    "tensor(int8)": np.int8,
    "tensor(uint8)": np.uint8,
    "tensor(bool)": np.bool_,
}
"""onnxruntime type strings -> numpy dtypes."""

GRAPH_OPTIMIZATION_LEVELS = {
    "all": "ORT_ENABLE_ALL",
    "extended": "ORT_ENABLE_EXTENDED",
    "basic": "ORT_ENABLE_BASIC",
    "disabled": "ORT_DISABLE_ALL",
}
"""``graph_optimization`` values -> onnxruntime's ``GraphOptimizationLevel`` names."""

PROVIDER_PACKAGES = {
    "CUDAExecutionProvider": "onnxruntime-gpu",
    "TensorrtExecutionProvider": "onnxruntime-gpu (with TensorRT)",
    "ROCMExecutionProvider": "onnxruntime-rocm",
    "DmlExecutionProvider": "onnxruntime-directml",
    "CoreMLExecutionProvider": "onnxruntime (macOS build)",
    "OpenVINOExecutionProvider": "onnxruntime-openvino",
}


@dataclass(frozen=True)
class TensorSpec:
    """One graph input or output: ``shape`` holds ints for static axes and None for dynamic ones."""

    name: str
    dtype: Any
    shape: tuple[int | None, ...]

    @property
    def rank(self) -> int:
        return len(self.shape)

    @property
    def static_batch(self) -> int | None:
        """The first axis's size when it is static (and the tensor has one)."""
        return self.shape[0] if self.shape else None

    @property
    def is_float(self) -> bool:
        return np.issubdtype(self.dtype, np.floating)


def check_providers(providers: Sequence[str]) -> list[str]:
    """The providers, or a ConfigError naming the first one this onnxruntime lacks and the package that has it."""
    import onnxruntime as ort

    available = ort.get_available_providers()
    if not providers:
        raise ConfigError(f"providers is empty; use e.g. ['CPUExecutionProvider'] (available: {', '.join(available)})")
    for p in providers:
        if p not in available:
            package = PROVIDER_PACKAGES.get(p)
            extra = f"; it comes with {package}, installed instead of onnxruntime" if package else ""
            raise ConfigError(
                f"onnxruntime provider {p!r} is not available here (available: {', '.join(available)}){extra}"
            )
    return list(providers)


def _spec(arg: Any) -> TensorSpec:
    dtype = ORT_DTYPES.get(arg.type)
    if dtype is None:
        raise ConfigError(f"graph tensor {arg.name!r} has unsupported type {arg.type}")
    shape = tuple(d if isinstance(d, int) and d > 0 else None for d in (arg.shape or []))
    return TensorSpec(arg.name, dtype, shape)


class OnnxSession:
    """One onnxruntime session with typed feeds.

    Args:
        model: path of a ``model.onnx`` (external data beside it is found by onnxruntime), or serialized bytes.
        label: for messages ("unet/model.onnx").
        providers: execution providers in priority order.
        intra_op_threads, inter_op_threads: onnxruntime thread pools (0 = onnxruntime's default).
        initializers: initializer name -> value to use instead of the graph's (in the graph's dtype; the shape
            may differ where the graph allows it, e.g. an embedding table with more rows). onnxruntime ignores
            names the graph lacks: callers pass names read from the graph.
        cpu_mem_arena: onnxruntime's CPU memory arena (``SessionOptions.enable_cpu_mem_arena``).
        shrink_arena: give the arena's free memory back after every run (onnxruntime's run option
            ``memory.enable_memory_arena_shrinkage``): a full-size UNet call's 1.5 GiB of activations are not held
            through the VAE's backward that follows it.
        graph_optimization: ``"all"`` (onnxruntime's default), ``"extended"``, ``"basic"`` or ``"disabled"``.
        disabled_optimizers: onnxruntime graph optimizers to turn off (e.g. ``("ConstantFolding",)`` when an
            overridden initializer feeds a foldable node: folding would bake the graph's own value in).

    Attributes:
        inputs, outputs: name -> :class:`TensorSpec`, in graph order.
    """

    def __init__(
        self,
        model: str | Path | bytes,
        *,
        label: str,
        providers: Sequence[str] = ("CPUExecutionProvider",),
        intra_op_threads: int = 0,
        inter_op_threads: int = 0,
        initializers: Mapping[str, np.ndarray] | None = None,
        disabled_optimizers: Sequence[str] = (),
        cpu_mem_arena: bool = True,
        graph_optimization: str = "all",
        shrink_arena: bool = False,
    ) -> None:
        import onnxruntime as ort

        self.label = label
        self._run_options = None
        if shrink_arena and cpu_mem_arena:
            self._run_options = ort.RunOptions()
            self._run_options.add_run_config_entry("memory.enable_memory_arena_shrinkage", "cpu:0")
        options = ort.SessionOptions()
        options.intra_op_num_threads = int(intra_op_threads)
        options.inter_op_num_threads = int(inter_op_threads)
        options.log_severity_level = 3
        options.enable_cpu_mem_arena = bool(cpu_mem_arena)
        level = GRAPH_OPTIMIZATION_LEVELS.get(graph_optimization)
        if level is None:
            raise ConfigError(
                f"graph_optimization is {graph_optimization!r}; use one of {', '.join(GRAPH_OPTIMIZATION_LEVELS)}"
            )
        options.graph_optimization_level = getattr(ort.GraphOptimizationLevel, level)
        # onnxruntime reads overridden initializers from these buffers for as long as the session lives: keep both.
        self._initializer_values: list[tuple[np.ndarray, Any]] = []
        for name, value in (initializers or {}).items():
            array = np.ascontiguousarray(value)
            ort_value = ort.OrtValue.ortvalue_from_numpy(array)
            options.add_initializer(name, ort_value)
            self._initializer_values.append((array, ort_value))
        source = model if isinstance(model, bytes) else str(model)
        extra = {"disabled_optimizers": list(disabled_optimizers)} if disabled_optimizers else {}
        try:
            self.session = ort.InferenceSession(
                source, sess_options=options, providers=check_providers(providers), **extra
            )
        except ConfigError:
            raise
        except Exception as exc:  # onnxruntime raises its own exception types for unreadable graphs
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(f"{label} could not be loaded by onnxruntime ({first}); re-export it") from None
        self.inputs = {a.name: _spec(a) for a in self.session.get_inputs()}
        self.outputs = {a.name: _spec(a) for a in self.session.get_outputs()}

    def require(
        self, name: str, rank: int | Sequence[int], meaning: str, *, float_only: bool | None = None
    ) -> TensorSpec:
        """The input ``name``, checked for rank (and float/int type); a one-line ConfigError otherwise."""
        spec = self.inputs.get(name)
        if spec is None:
            have = ", ".join(self.inputs) or "none"
            raise ConfigError(f"{self.label} has no input {name!r} ({meaning}); its inputs are: {have}")
        ranks = (rank,) if isinstance(rank, int) else tuple(rank)
        if spec.rank not in ranks:
            want = " or ".join(str(r) for r in ranks)
            raise ConfigError(
                f"{self.label} input {name!r} has rank {spec.rank} {list(spec.shape)}; expected rank {want} ({meaning})"
            )
        if float_only is not None and spec.is_float != float_only:
            kind = "a float" if float_only else "an integer"
            raise ConfigError(f"{self.label} input {name!r} is {np.dtype(spec.dtype).name}; expected {kind} tensor")
        return spec

    def output(self, preferred: str | None = None) -> TensorSpec:
        """The output named ``preferred`` if there is one, else the first."""
        if preferred is not None and preferred in self.outputs:
            return self.outputs[preferred]
        return next(iter(self.outputs.values()))

    def run(self, feeds: Mapping[str, Tensor | np.ndarray], outputs: Sequence[str] | None = None) -> dict[str, Tensor]:
        """Run with every feed cast to its input's dtype; float outputs come back as float32 CPU tensors."""
        arrays = {}
        for name, value in feeds.items():
            spec = self.inputs[name]
            array = value.detach().cpu().numpy() if isinstance(value, Tensor) else np.asarray(value)
            arrays[name] = np.ascontiguousarray(array.astype(spec.dtype, copy=False))
        names = list(outputs) if outputs is not None else list(self.outputs)
        results = self.session.run(names, arrays, self._run_options)
        out = {}
        for name, array in zip(names, results):
            tensor = torch.from_numpy(np.asarray(array))
            out[name] = tensor.to(torch.float32) if tensor.is_floating_point() else tensor
        return out


def run_checked(session: OnnxSession, feeds: Mapping[str, Any], outputs: Sequence[str], hint: str) -> list[Tensor]:
    """``session.run(feeds, outputs)`` as a list, in ``outputs``' order; an error of onnxruntime's own (a graph that
    cannot take these shapes) becomes a one-line ConfigError naming the graph, the feeds' shapes and ``hint``."""
    try:
        result = session.run(feeds, outputs)
    except Exception as exc:
        if not type(exc).__module__.startswith("onnxruntime"):
            raise
        shapes = ", ".join(f"{k} {list(np.shape(v))}" for k, v in feeds.items())
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"{session.label} failed on {shapes} ({first[:300]}); {hint}") from None
    return [result[name] for name in outputs]


def session_options(config: Any) -> dict[str, Any]:
    """The :class:`OnnxSession` keyword arguments a model config sets: ``providers``, the thread pools,
    ``cpu_mem_arena`` and ``graph_optimization`` (attributes the config lacks keep :class:`OnnxSession`'s
    defaults)."""
    keys = ("providers", "intra_op_threads", "inter_op_threads", "cpu_mem_arena", "graph_optimization", "shrink_arena")
    return {k: getattr(config, k) for k in keys if hasattr(config, k)}
