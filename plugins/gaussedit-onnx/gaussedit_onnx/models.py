"""``sd-onnx`` and ``mvdream-onnx``: Stable Diffusion and MVDream from ONNX export folders.

Used from a pipeline as::

    [guidance]
    name = "sds"
    model = "sd-onnx"
    [guidance.model_params]
    path = "/models/sd15-onnx"

Each model is a :class:`~gaussedit.protocols.DiffusionModel` whose text encoder, UNet and VAE decoder run on
onnxruntime (no gradient is needed through them in SDS), and whose VAE encoder gives the image gradient SDS needs:

* ``vae_gradient = "twin"`` (default, exact): a torch twin of the encoder graph (:mod:`gaussedit_onnx.twin`),
  checked against onnxruntime on a probe image when the model loads;
* ``vae_gradient = "decoded-target"``: onnxruntime encodes, and the backward pass uses the decoder's directional
  derivative (:mod:`gaussedit_onnx.decoded_target`), for graphs the twin cannot run.

Everything about the graphs is read from them: input names and ranks are checked (a renamed input or a wrong
rank is a one-line error), dtypes are cast at the boundary (fp16 and fp32 exports), token ids are int32 or int64,
the timestep is float or int64, a vector (B,) or one scalar (then one call per distinct timestep), and the batch
axis is dynamic or static (then the batch runs in chunks of that size). The noise schedule and prediction type
come from ``scheduler/scheduler_config.json`` and the latent scaling from the VAE's ``config.json`` when present.

Both models take concept tokens (:mod:`gaussedit_onnx.concepts`): ``model.with_concept(concept)`` extends the
text encoder's token table and replaces the UNet's cross-attention K/V weights through onnxruntime initializer
overrides, and ``model.fingerprint`` (:func:`~gaussedit_onnx.concepts.export_fingerprint`) identifies the export.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.memory import GIB, measure_peak
from gaussedit.models.prediction import check_prediction_type
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit.models.torch_modules import SD15_SCALING_FACTOR, LatentScaling, ModuleCodec, posterior_mean
from gaussedit.protocols import DiffusionModel
from gaussedit.registry.spec import BuildContext, ComponentSpec
from gaussedit.samplers.schedule import SCHEDULE_KEYS, STABLE_DIFFUSION_SCHEDULE, NoiseSchedule
from gaussedit_onnx.batching import MIN_ROW_COST, RowBudget, call_cap, padded, run_in_batches
from gaussedit_onnx.concepts import OnnxConceptSupport, export_fingerprint
from gaussedit_onnx.decoded_target import DecodedTargetEncoder
from gaussedit_onnx.doctor import doctor_model
from gaussedit_onnx.graph import load_model, without_random_ops
from gaussedit_onnx.layout import ACCEPTED_LAYOUTS, ExportFolder, find_export
from gaussedit_onnx.networks import OnnxTextEncoder, OnnxUNet
from gaussedit_onnx.plan import graph_profile, plan_model, unet_row_estimate
from gaussedit_onnx.session import OnnxSession, session_options
from gaussedit_onnx.tiny_vae import DistillOptions

logger = logging.getLogger(__name__)

VAE_GRADIENTS = ("twin", "decoded-target", "tiny")


@dataclass
class OnnxModelConfig:
    """Parameters of ``sd-onnx`` (and the base of ``mvdream-onnx``'s).

    Attributes:
        path: the export folder (diffusers or optimum layout, ``docs/models.md``).
        providers: onnxruntime execution providers, in priority order (CUDA needs ``onnxruntime-gpu``).
        intra_op_threads, inter_op_threads: onnxruntime thread pools (0: onnxruntime's default, all cores).
        vae_gradient: "twin" (exact, a torch twin of the VAE encoder), "decoded-target" (approximate, through
            the decoder; for graphs the twin cannot run) or "tiny" (a TAESD-style tiny encoder: ~1/100 of the
            cost, approximate; :mod:`gaussedit_onnx.tiny_vae`).
        tiny_encoder: with "tiny": a TAESD/AutoencoderTiny ``.safetensors`` or an ONNX tiny encoder (file or
            folder); "" = distil one from this export's VAE on renders of the scene (cached).
        tiny_values: with "tiny": "tiny" (the UNet sees the tiny encoder's latents) or "exact" (the real
            encoder's latents, one onnxruntime forward more; the gradient still from the tiny one).
        tiny_distill: the distillation's options (:class:`~gaussedit_onnx.tiny_vae.DistillOptions`).
        decoded_target_step: h of the decoded-target finite difference (1 = the decoded target itself).
        resolution: (H, W) of the model's images; default: read from the export (static input shape, VAE or
            UNet config), else 512 (SD) / 256 (MVDream).
        scaling_factor: override the VAE latent scaling factor (default: the VAE config's, else 0.18215).
        verify_twin: check the twin against onnxruntime on a probe image at load (refused beyond the tolerance).
        twin_rtol: the relative difference the check allows for an fp32 graph.
        twin_rtol_fp16: the same for an fp16 graph (the twin computes in float32, onnxruntime in half precision).
        twin_probe_size: side of the square probe image of the twin check (None: the model's resolution, capped
            at 256: large enough for a full-size VAE's attention to see real-size token counts).
        unet_batch: rows per UNet call (a CFG step of B images is 2B rows); None: as many as fit in the memory
            budget, from the per-row cost measured on the first call of each latent size (docs/models.md,
            "Memory"). Ignored for a static batch axis (its size is used).
        memory_budget_gib: memory one model call may take beyond what is resident (UNet chunks, the twin's
            stored activations); None: a third of the memory available at the call. On a CPU a UNet call also
            stays within 2 GiB of activations (more rows per call buy no speed there).
        vae_backward: how the twin keeps what its backward needs: "store" (all activations of the batch, fastest),
            "checkpoint" (each image's forward is run again in the backward, one image's activations at a time:
            ~1/B of the memory for one more forward), or "auto" (the last images of the batch stored, as many as
            the budget holds, the others checkpointed).
        cpu_mem_arena: onnxruntime's CPU memory arena. On (its default) it keeps its largest allocation for
            reuse; off, a call's activations go back to the allocator when it ends, which lowers the peak of a
            run whose UNet, text encoder and VAE calls follow each other.
        graph_optimization: onnxruntime's graph optimisation level ("all", "extended", "basic", "disabled").
        shrink_arena: after every call, give the arena's free memory back to the system (onnxruntime's
            ``memory.enable_memory_arena_shrinkage``), so a UNet call's activations are not held through the
            VAE's backward that follows; costs a re-allocation per call (~1% at full size).
        unet_quantization: "int8": run an int8 dynamic quantization of the UNet (its MatMul weights; made once
            into the cache, :mod:`gaussedit_onnx.quantize`), "none": the export's UNet as it is.
    """

    path: str
    providers: list[str] = field(default_factory=lambda: ["CPUExecutionProvider"])
    intra_op_threads: int = 0
    inter_op_threads: int = 0
    vae_gradient: Literal["twin", "decoded-target", "tiny"] = "twin"
    tiny_encoder: str = ""
    tiny_values: Literal["tiny", "exact"] = "tiny"
    tiny_distill: DistillOptions = field(default_factory=DistillOptions)
    decoded_target_step: float = 1.0
    resolution: tuple[int, int] | None = None
    scaling_factor: float | None = None
    verify_twin: bool = True
    twin_rtol: float = 1e-4
    twin_rtol_fp16: float = 1e-2
    twin_probe_size: int | None = None
    unet_batch: int | None = None
    memory_budget_gib: float | None = None
    vae_backward: Literal["auto", "store", "checkpoint"] = "auto"
    cpu_mem_arena: bool = True
    graph_optimization: Literal["all", "extended", "basic", "disabled"] = "all"
    shrink_arena: bool = True
    unet_quantization: Literal["none", "int8"] = "none"

    def __post_init__(self) -> None:
        if isinstance(self.tiny_distill, dict):
            self.tiny_distill = DistillOptions(**self.tiny_distill)
        if self.twin_probe_size is not None and (self.twin_probe_size < 8 or self.twin_probe_size % 8):
            raise ConfigError(f"twin_probe_size is {self.twin_probe_size}; use a multiple of 8, at least 8, or null")
        if self.unet_batch is not None and self.unet_batch < 1:
            raise ConfigError(f"unet_batch is {self.unet_batch}; use a positive row count, or null for automatic")
        if self.memory_budget_gib is not None and not self.memory_budget_gib > 0:
            raise ConfigError(f"memory_budget_gib is {self.memory_budget_gib}; use a positive size in GiB, or null")
        if self.decoded_target_step <= 0:
            raise ConfigError(f"decoded_target_step is {self.decoded_target_step}; it must be positive")
        if self.resolution is not None and (len(self.resolution) != 2 or min(self.resolution) < 8):
            raise ConfigError(f"resolution is {self.resolution!r}; give [height, width], each at least 8 pixels")
        if self.intra_op_threads < 0 or self.inter_op_threads < 0:
            raise ConfigError("intra_op_threads and inter_op_threads must be >= 0 (0: onnxruntime's default)")


@dataclass
class MVDreamOnnxConfig(OnnxModelConfig):
    """Parameters of ``mvdream-onnx``: those of ``sd-onnx`` plus

    Attributes:
        frames: views per sample (MVDream: 4); they share one timestep and attend to each other.
        azimuth_offset_deg: added to MVDream's camera azimuth (``docs/models.md``).
    """

    frames: int = 4
    azimuth_offset_deg: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.frames < 1:
            raise ConfigError(f"frames is {self.frames}; it must be at least 1")


# ---------------------------------------------------------------------------------------------- components
class OnnxImageModel:
    """A VAE half on onnxruntime as a callable ``(B, C, H, W) -> (B, C', H', W')`` float32 (no gradient)."""

    def __init__(self, session: OnnxSession, input_name: str, meaning: str, output: str | None = None) -> None:
        self.spec = session.require(input_name, 4, meaning, float_only=True)
        self.session, self.input_name = session, input_name
        self.output = session.output(output).name

    def __call__(self, x: Tensor) -> Tensor:
        def run(rows: slice, pad: int) -> Tensor:
            return self.session.run({self.input_name: padded(x[rows].detach(), pad)}, [self.output])[self.output]

        return run_in_batches(x.shape[0], self.spec.static_batch, run).to(x.device)


class TwinEncoder(torch.nn.Module):
    """The VAE encoder's torch twin as ``(B, 3, H, W) -> encoder output``, in chunks for a static batch.

    Args:
        twin: the encoder graph's :class:`~gaussedit_onnx.twin.OnnxTwin`.
        input_name: the graph's image input.
        batch: the graph's static batch (None: dynamic).
        backward: "store", "checkpoint" or "auto" (:class:`OnnxModelConfig`'s ``vae_backward``).
        budget: the memory budget "auto" compares the stored activations with.
        estimate: input shape (C, H, W) -> bytes autograd keeps per image (from the graph's shapes,
            :func:`gaussedit_onnx.plan.graph_profile`); without one (or when it fails) the first differentiable
            call of each size measures its first chunk (which then stays stored through that backward).

    The twin always runs one chunk (one image, or the static batch) at a time, so its values do not depend on
    the batch size or on the backward route (torch's convolutions pick kernels by batch size: a batch of 4 and
    4 batches of 1 differ in the last bits). With "checkpoint" each chunk runs under
    :func:`torch.utils.checkpoint.checkpoint`: the forward keeps only the chunk's input, and the backward runs
    the chunk's forward again and differentiates it, so one chunk's activations are alive at a time. Values and
    gradients are bit-identical to the stored route's.
    """

    def __init__(
        self,
        twin: torch.nn.Module,
        input_name: str,
        batch: int | None,
        *,
        backward: str = "store",
        budget: RowBudget | None = None,
        estimate: Callable[[tuple[int, ...]], int] | None = None,
    ) -> None:
        super().__init__()
        self.twin, self.input_name, self.batch, self.backward = twin, input_name, batch, backward
        self.budget = budget or RowBudget("vae_encoder twin")
        self.estimate = estimate

    @property
    def chunk(self) -> int:
        """Images per twin call: the static batch, else 1."""
        return self.batch or 1

    def _chunk(self, x: Tensor) -> Tensor:
        return self.twin(**{self.input_name: x})[0].to(x.dtype)

    def _run(self, x: Tensor, checkpointed: bool | int) -> Tensor:
        """All chunks, the first ``checkpointed`` of them (all when True, none when False) checkpointed."""
        from torch.utils.checkpoint import checkpoint

        first_stored = x.shape[0] if checkpointed is True else int(checkpointed)

        def run(rows: slice, pad: int) -> Tensor:
            part = padded(x[rows], pad)
            if rows.start < first_stored:
                return checkpoint(self._chunk, part, use_reentrant=False)
            return self._chunk(part)

        return run_in_batches(x.shape[0], self.chunk, run, static=self.batch is not None)

    def stored_images(self, images: int, cost: int) -> int:
        """How many images "auto" stores: the batch's last ones, whose backward autograd runs first (freeing them
        before the checkpointed ones are recomputed one at a time)."""
        return min(images, self.budget.budget() // max(cost, 1))

    def forward(self, x: Tensor) -> Tensor:
        differentiable = torch.is_grad_enabled() and x.requires_grad
        if not differentiable or self.backward == "store" or x.shape[0] <= self.chunk:
            return self._run(x, checkpointed=False)
        if self.backward == "checkpoint":
            return self._run(x, checkpointed=True)
        key = tuple(x.shape[1:])
        cost = self.budget.row_cost.get(key)
        if cost is None and self.estimate is not None:
            try:
                cost = self.budget.row_cost[key] = max(int(self.estimate(key)), MIN_ROW_COST)
            except Exception as exc:  # an estimate only: fall back to measuring
                logger.debug("%s: no shape estimate (%s); measuring", self.budget.label, exc)
        if cost is None:  # "auto", first call at this size: measure the first chunk stored, then decide the rest
            with measure_peak() as window:
                first = self._run(x[: self.chunk], checkpointed=False)
            cost = max(window.growth // self.chunk, MIN_ROW_COST)
            self.budget.row_cost[key] = cost
            stored = self.stored_images(x.shape[0], cost)
            logger.info(
                "%s: %.2f GiB of stored activations per image at %s; %d of %d images stored, the others "
                "checkpointed", self.budget.label, cost / GIB, list(key[1:]), max(stored, 1), x.shape[0],
            )  # fmt: skip
            rest = x[self.chunk :]
            return torch.cat([first, self._run(rest, checkpointed=rest.shape[0] - max(0, stored - self.chunk))])
        stored = self.stored_images(x.shape[0], cost)
        return self._run(x, checkpointed=x.shape[0] - stored)


# ---------------------------------------------------------------------------------------------- loading
def _schedule(export: ExportFolder) -> tuple[dict[str, Any], str]:
    config = export.scheduler
    if config.get("trained_betas") not in (None, []):
        raise ConfigError(f"{export.root}: scheduler_config.json has trained_betas, which gaussedit does not support")
    schedule = dict(STABLE_DIFFUSION_SCHEDULE)
    schedule.update({k: config[k] for k in SCHEDULE_KEYS if k in config})
    prediction = check_prediction_type(
        str(config.get("prediction_type", "epsilon")), f"{export.root}: scheduler prediction_type"
    )
    return schedule, prediction


def _resolution(config: OnnxModelConfig, export: ExportFolder, encoder: OnnxSession, default: int) -> tuple[int, int]:
    if config.resolution is not None:
        return (int(config.resolution[0]), int(config.resolution[1]))
    shape = encoder.inputs["sample"].shape if "sample" in encoder.inputs else ()
    if len(shape) == 4 and shape[2] and shape[3]:
        return (int(shape[2]), int(shape[3]))
    if isinstance(export.vae_config.get("sample_size"), int):
        return (export.vae_config["sample_size"],) * 2
    if isinstance(export.unet_config.get("sample_size"), int):
        return (export.unet_config["sample_size"] * 8,) * 2
    return (default, default)


def _encoder_output(session: OnnxSession) -> tuple[str, str]:
    """(output name, what it holds): ``latent_sample`` -> "mean" (the sample with its noise removed) or
    ``latent_parameters`` -> "moments"."""
    if "latent_parameters" in session.outputs:
        return "latent_parameters", "moments"
    if "latent_sample" in session.outputs:
        return "latent_sample", "mean"
    have = ", ".join(session.outputs)
    raise ConfigError(
        f"{session.label} outputs {have}; expected latent_sample or latent_parameters ({ACCEPTED_LAYOUTS})"
    )


def budget_bytes(config: OnnxModelConfig) -> int | None:
    """``memory_budget_gib`` in bytes (None: automatic)."""
    return None if config.memory_budget_gib is None else int(config.memory_budget_gib * GIB)


def build_codec(
    config: OnnxModelConfig,
    export: ExportFolder,
    sessions: dict[str, OnnxSession],
    device: torch.device,
    fingerprint: str | None = None,
) -> ModuleCodec:
    """The VAE: onnxruntime decoder, and an encoder with gradient by ``config.vae_gradient``. ``fingerprint``:
    the export's (before an int8 UNet replaced its graph), which a distilled tiny encoder is cached by."""
    encoder_session = sessions["vae_encoder"]
    output_name, holds = _encoder_output(encoder_session)
    scaling = LatentScaling(
        scaling_factor=float(config.scaling_factor or export.vae_config.get("scaling_factor") or SD15_SCALING_FACTOR),
        shift_factor=float(export.vae_config.get("shift_factor") or 0.0),
    )
    decoder = OnnxImageModel(sessions["vae_decoder"], "latent_sample", "latents (B, 4, h, w)", "sample")
    encoder_session.require("sample", 4, "images (B, 3, H, W) in [-1, 1]", float_only=True)
    label = export.label("vae_encoder")
    graph, replaced = without_random_ops(load_model(export.models["vae_encoder"], label=label))
    if replaced:
        logger.info(
            "%s samples its latents in the graph: %d random op(s) set to zero (posterior mean)", label, replaced
        )
        encoder_session = OnnxSession(graph.SerializeToString(), label=label, **session_options(config))
    batch = encoder_session.inputs["sample"].static_batch
    if config.vae_gradient == "tiny":
        return _tiny_codec(config, export, graph, encoder_session, decoder, scaling, output_name, holds, device,
                           fingerprint or export_fingerprint(export))  # fmt: skip
    if config.vae_gradient == "decoded-target":
        ort_encoder = OnnxImageModel(encoder_session, "sample", "images (B, 3, H, W)", output_name)
        mean = DecodedTargetEncoder(
            lambda x: posterior_mean(ort_encoder(x), holds), decoder, config.decoded_target_step
        )
        return ModuleCodec(mean, decoder, scaling=scaling, encoder_output="mean")
    from gaussedit_onnx.twin import OnnxTwin
    from gaussedit_onnx.twin_check import check_twin

    twin = OnnxTwin(graph, name=label).to(device)
    if config.verify_twin:
        h, w = _probe_size(encoder_session, config.twin_probe_size or _probe_side(config, export, encoder_session))
        start = time.perf_counter()
        g = torch.Generator().manual_seed(0)
        probe = (torch.rand(batch or 1, 3, h, w, generator=g) * 2 - 1).numpy()
        probe = probe.astype(encoder_session.inputs["sample"].dtype)
        half = encoder_session.inputs["sample"].dtype == np.float16
        rtol = config.twin_rtol_fp16 if half else config.twin_rtol
        difference = check_twin(twin, graph, {"sample": probe}, rtol=rtol)
        logger.info("%s: torch twin matches onnxruntime at %dx%d (max relative difference %.2e, %.1f s)", label,
                    w, h, difference, time.perf_counter() - start)  # fmt: skip
    budget = RowBudget(f"{label} twin", budget_bytes=budget_bytes(config), call_cap_bytes=None)
    path = export.models["vae_encoder"]
    encoder = TwinEncoder(
        twin, "sample", batch, backward=config.vae_backward, budget=budget,
        estimate=lambda shape: graph_profile(path, (("sample", (1, *shape)),)).saved,
    )  # fmt: skip
    return ModuleCodec(encoder, decoder, scaling=scaling, encoder_output=holds)


def _tiny_codec(
    config: OnnxModelConfig,
    export: ExportFolder,
    graph: Any,
    encoder_session: OnnxSession,
    decoder: OnnxImageModel,
    scaling: LatentScaling,
    output_name: str,
    holds: str,
    device: torch.device,
    fingerprint: str,
) -> Any:
    """``vae_gradient = "tiny"``: a tiny encoder (loaded, or distilled by the run) with the real encoder as its
    teacher and the twin, built on first use, for the agreement figure."""
    from gaussedit_onnx.tiny_vae import TinyCodec, load_tiny_encoder

    ort_encoder = OnnxImageModel(encoder_session, "sample", "images (B, 3, H, W)", output_name)
    twin_holder: list[Any] = []

    def exact() -> Any:
        if not twin_holder:
            from gaussedit_onnx.twin import OnnxTwin

            twin = TwinEncoder(OnnxTwin(graph, name=export.label("vae_encoder")), "sample", None)
            twin_holder.append(lambda x: scaling.scale(posterior_mean(twin(x), holds)))
        return twin_holder[0]

    tiny = load_tiny_encoder(config.tiny_encoder).to(device) if config.tiny_encoder else None
    channels = int(export.unet_config.get("in_channels", 4))
    return TinyCodec(
        tiny,
        teacher=lambda x: scaling.scale(posterior_mean(ort_encoder(x), holds)),
        exact=exact,
        decoder=lambda z: decoder(scaling.unscale(z)),
        latent_channels=channels,
        fingerprint=fingerprint,
        options=config.tiny_distill,
        values=config.tiny_values,
    )


def _probe_side(config: OnnxModelConfig, export: ExportFolder, encoder: OnnxSession) -> int:
    """The twin check's default probe side: the model's resolution, at most 256 and at least 64 (a full-size VAE
    at 256²: its mid-block attends over 1,024 tokens, as at real size, for ~6 s at load on 2 cores)."""
    side = min(_resolution(config, export, encoder, 512))
    return max(64, min(256, side - side % 8))


def _probe_size(encoder: OnnxSession, side: int) -> tuple[int, int]:
    """The probe image size the encoder accepts: its static size, else ``side`` x ``side``."""
    shape = encoder.inputs["sample"].shape
    return (shape[2] or side, shape[3] or side)


def load_onnx_model(
    config: OnnxModelConfig, *, device: torch.device | str = "cpu", multiview: bool = False, what: str = "sd-onnx"
) -> DiffusionModel:
    """Load an export folder as a :class:`DiffusionModel` (see the module docstring).

    Raises:
        ConfigError: a missing file, a renamed input, a wrong rank, an unknown provider, or a twin that disagrees
            with onnxruntime; one line, naming what is wrong.
    """
    device = torch.device(device)
    export = find_export(config.path, what=what)
    fingerprint = export_fingerprint(export)
    if config.unet_quantization == "int8":
        from gaussedit_onnx.quantize import cached_quantized_unet

        export = dataclasses.replace(
            export, models={**export.models, "unet": cached_quantized_unet(export.models["unet"], fingerprint)}
        )
    sessions = {
        name: OnnxSession(path, label=export.label(name), **session_options(config))
        for name, path in export.models.items()
    }
    schedule, prediction = _schedule(export)
    num_train = int(schedule.pop("num_train_timesteps"))
    frames = config.frames if isinstance(config, MVDreamOnnxConfig) else 1
    unet = OnnxUNet(
        sessions["unet"],
        alphas_cumprod=NoiseSchedule(num_train_timesteps=num_train, **schedule).alphas_cumprod,
        prediction_type=prediction,
        camera=multiview,
        frames=frames,
        azimuth_offset_deg=getattr(config, "azimuth_offset_deg", 0.0),
        budget=RowBudget(export.label("unet"), fixed=config.unet_batch, budget_bytes=budget_bytes(config),
                         call_cap_bytes=call_cap(config.providers), estimate=unet_row_estimate(export.models["unet"])),
    )
    text_encoder = OnnxTextEncoder(sessions["text_encoder"], load_clip_tokenizer(export.tokenizer))
    codec = build_codec(config, export, sessions, device, fingerprint=fingerprint)
    return DiffusionModel(
        denoiser=unet,
        text_encoder=text_encoder,
        codec=codec,
        resolution=_resolution(config, export, sessions["vae_encoder"], 256 if multiview else 512),
        num_train_timesteps=num_train,
        schedule=schedule,
        multiview=multiview,
        name=f"{what}:{export.root.name}",
        frames=frames,
        fingerprint=fingerprint,
        concepts=OnnxConceptSupport(export, config, device),
    )


def _build_sd(config: OnnxModelConfig, context: BuildContext) -> DiffusionModel:
    return load_onnx_model(config, device=context.device, what="sd-onnx")


def _build_mvdream(config: MVDreamOnnxConfig, context: BuildContext) -> DiffusionModel:
    return load_onnx_model(config, device=context.device, multiview=True, what="mvdream-onnx")


SD_SPEC = ComponentSpec(
    kind="model",
    description="Stable Diffusion from an ONNX export folder (diffusers or optimum layout), gradients via a torch twin",
    config=OnnxModelConfig,
    build=_build_sd,
    plan=plan_model,
    doctor=doctor_model,
)

MVDREAM_SPEC = ComponentSpec(
    kind="model",
    description="MVDream (4-view, camera-conditioned) from an ONNX export folder, gradients via a torch twin",
    config=MVDreamOnnxConfig,
    build=_build_mvdream,
    plan=plan_model,
    doctor=doctor_model,
)
