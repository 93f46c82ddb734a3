"""SDEdit (Meng et al. 2022) img2img refinement: the one SDEdit implementation of gaussedit (GaussEdit stage 3).

Like the one SDS (:mod:`gaussedit.guidance.sds`), it works for every :class:`~gaussedit.protocols.DiffusionModel`
(mock, ONNX, torch) and any :class:`~gaussedit.protocols.Sampler` (DDIM by default). It is diffusers' img2img
pipeline (``get_timesteps``, ``prepare_latents``, the denoising loop) for renders of a 3D scene:

1. the renders (B, H, W, 3) in [0, 1] are resized to ``model.resolution`` (bilinear, antialiased), mapped to
   [-1, 1] channel first (:func:`~gaussedit.guidance.sds.images_to_model_input`) and encoded with the codec if
   the model has one (no grad): x_0 (B, c, h, w);
2. ``sampler.set_timesteps(steps, strength=s)`` prepares the full schedule of ``steps`` inference steps and keeps
   its last ``int(s · steps)`` timesteps (floor, as diffusers' ``get_timesteps``; the config refuses a strength
   that keeps none): t_1 > t_2 > ... > t_k;
3. ε ~ N(0, I) of x_0's shape is drawn from the generator, and x = ``sampler.add_noise(x_0, ε, t_1)``;
4. for each t_i: ε̂ with classifier-free guidance (:func:`~gaussedit.guidance.sds.guided_noise`, the code SDS
   uses: one denoiser call on [uncond; cond], only cond when ``cfg_scale`` = 1; the negative prompt is the
   unconditional prompt), in chunks of ``batch_size`` views, then x = ``sampler.step(ε̂, t_i, x).prev_sample`` on
   the whole batch;
5. x is decoded (codec) or taken as pixels, mapped back to [0, 1], channel last, resized (bilinear, antialiased)
   to the input (H, W) and clamped to [0, 1]. Nothing carries a gradient.

Random draws, all from the passed generator (on its device), in this order: (1) ε, one ``torch.randn`` of shape
(B, c, h, w) in x_0's dtype; (2) whatever ``sampler.step`` draws, step by step on the whole batch: the DDPM sampler
draws one (B, c, h, w) normal at every kept t > 0, DDIM one per step only when ``eta`` > 0 (nothing with the
default eta = 0). The chunking into model calls draws nothing, so ``batch_size`` does not change the draws.

The denoiser sees timesteps as (n,) int64, the cameras resized to the model resolution (doubled like the batch
when CFG is on), and ``context`` with its per-sample tensors (:data:`PER_SAMPLE_CONTEXT_KEYS`) sliced to the chunk;
other values are passed unchanged. A model with ``frames`` = F > 1 (MVDream: F views form one sample) needs a
batch that is a multiple of F, and every chunk holds whole samples (``batch_size`` is rounded down to a multiple of
F, at least F).

The denoiser of every :class:`DiffusionModel` returns ε (a v-prediction model converts), so the sampler must be
configured for ``prediction_type = "epsilon"`` and for the model's training schedule; :class:`SDEditRefiner`
checks both.
"""

from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError, PluginError
from gaussedit.guidance.sds import (
    build_model,
    cached_text_encoding,
    guided_noise,
    images_to_model_input,
    model_cameras,
    schedule_for,
)
from gaussedit.protocols import DiffusionModel, Prompt, Sampler
from gaussedit.registry.spec import BuildContext, ComponentSpec

logger = logging.getLogger(__name__)

PER_SAMPLE_CONTEXT_KEYS = ("background_images", "background_depths")
"""Context keys whose tensors are per sample (B, ...) (see :data:`gaussedit.protocols.SCENE_CONTEXT_KEYS`); they
are sliced with the batch when a refinement is split into model calls."""


def kept_steps(steps: int, strength: float) -> int:
    """How many of ``steps`` inference steps a strength keeps: ``min(int(steps · strength), steps)`` (diffusers)."""
    return min(int(steps * strength), steps)


def check_strength(strength: float, steps: int, where: str = "strength") -> float:
    """``strength`` as a float, or a one-line ConfigError unless it is in (0, 1] and keeps at least one step."""
    strength = float(strength)
    if not (math.isfinite(strength) and 0.0 < strength <= 1.0):
        raise ConfigError(f"{where} is {strength}; an SDEdit strength must be in (0, 1]")
    if kept_steps(steps, strength) < 1:
        raise ConfigError(
            f"{where} {strength} with steps = {steps} keeps no denoising step (int(steps · strength) = 0); raise "
            f"it to at least {math.ceil(1e4 / steps) / 1e4:g} or raise steps"
        )
    return strength


@dataclass
class SDEditConfig:
    """Parameters of the SDEdit refiner.

    Attributes:
        model: entry-point name of the diffusion model in ``gaussedit.models`` (the same name and params as the
            SDS guidance share one loaded instance through the build context).
        model_params: that model's config values.
        sampler: entry-point name in ``gaussedit.samplers`` ("ddim" or "ddpm").
        sampler_params: extra sampler config (e.g. ``eta``, ``timestep_spacing``); the build fills in the model's
            training schedule and ``prediction_type = "epsilon"``.
        steps: inference steps of the full schedule; a strength s runs its last ``int(s · steps)`` (diffusers).
        strength: the default strength in (0, 1]; ``refine(strength=...)`` overrides it per call.
        cfg_scale: classifier-free guidance scale (1 = conditional only, no unconditional pass).
        batch_size: views per denoiser call (chunks of the batch; CFG doubles each call).
    """

    model: str = "mock-shape"
    model_params: dict[str, Any] = field(default_factory=dict)
    sampler: str = "ddim"
    sampler_params: dict[str, Any] = field(default_factory=dict)
    steps: int = 20
    strength: float = 0.3
    cfg_scale: float = 7.5
    batch_size: int = 4

    def __post_init__(self) -> None:
        if not isinstance(self.sampler, str) or not self.sampler:
            raise ConfigError(f"sampler is {self.sampler!r}; name a gaussedit.samplers entry point (ddim, ddpm)")
        if self.steps < 1:
            raise ConfigError(f"steps is {self.steps}; it must be at least 1")
        check_strength(self.strength, self.steps)
        if not (math.isfinite(self.cfg_scale) and self.cfg_scale >= 0):
            raise ConfigError(f"cfg_scale is {self.cfg_scale}; it must be >= 0")
        if self.batch_size < 1:
            raise ConfigError(f"batch_size is {self.batch_size}; it must be at least 1 (views per model call)")


def _slice_context(context: dict[str, Any] | None, batch: int, start: int, stop: int) -> dict[str, Any] | None:
    """``context`` with the per-sample tensors of :data:`PER_SAMPLE_CONTEXT_KEYS` cut to rows [start, stop)."""
    if context is None or (start == 0 and stop == batch):
        return context
    out = dict(context)
    for key in PER_SAMPLE_CONTEXT_KEYS:
        value = out.get(key)
        if isinstance(value, Tensor) and value.ndim > 0 and value.shape[0] == batch:
            out[key] = value[start:stop]
    return out


# ---------------------------------------------------------------------------------------------- the refiner
class SDEditRefiner:
    """SDEdit img2img refinement (implements :class:`gaussedit.protocols.Refiner`) for any :class:`DiffusionModel`.

    Args:
        model: the diffusion model (ε-prediction denoiser, text encoder, optional codec).
        sampler: a :class:`~gaussedit.protocols.Sampler` on the model's training schedule, ε-prediction.
        config: SDEdit parameters (``model``/``sampler`` names and params are only used by the registry build).

    Attributes:
        multiview: the model's flag.
        frames: the model's ``frames``; batches must be a multiple of it.
        chunk: views per denoiser call (``batch_size`` rounded down to a multiple of ``frames``, at least it).

    Raises:
        ConfigError: the model's ``frames`` is not positive, or the sampler's schedule or prediction type does not
            match the model.
    """

    def __init__(self, model: DiffusionModel, sampler: Sampler, config: SDEditConfig | None = None) -> None:
        self.model = model
        self.sampler = sampler
        self.config = config or SDEditConfig()
        self.multiview = bool(model.multiview)
        self.frames = int(getattr(model, "frames", 1))
        if self.frames < 1:
            raise ConfigError(f"model {model.name!r} declares frames = {self.frames}; it must be at least 1")
        self.chunk = max(self.frames, self.config.batch_size // self.frames * self.frames)
        if self.chunk != self.config.batch_size:
            logger.debug("SDEdit: batch_size %d -> %d (whole samples of %d frames)", self.config.batch_size,
                         self.chunk, self.frames)  # fmt: skip
        _check_sampler(model, sampler)
        self._text_cache: dict[str, Tensor] = {}

    def with_concept(self, concept: Any) -> SDEditRefiner:
        """The same refiner over ``model.with_concept(concept)`` (a new model, so a fresh text cache; the sampler
        is shared, it is reset by every :meth:`refine`)."""
        return SDEditRefiner(self.model.with_concept(concept), self.sampler, self.config)

    # ------------------------------------------------------------------ helpers
    def encode_text(self, text: str) -> Tensor:
        """(1, ...) conditioning of one prompt string, cached per string, no grad."""
        return cached_text_encoding(self.model, self._text_cache, text)

    @torch.no_grad()
    def encode_images(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) in [0, 1] -> (B, c, h, w) x_0 at the model resolution (codec latents or [-1, 1] pixels),
        in chunks of :attr:`chunk`, no grad."""
        parts = []
        for i in range(0, images.shape[0], self.chunk):
            x = images_to_model_input(images[i : i + self.chunk].detach(), self.model.resolution)
            parts.append(x if self.model.codec is None else self.model.codec.encode(x))
        return torch.cat(parts)

    @torch.no_grad()
    def decode_images(self, x: Tensor, size: tuple[int, int]) -> Tensor:
        """(B, c, h, w) latents or [-1, 1] pixels -> (B, H, W, 3) in [0, 1], (H, W) = ``size`` (bilinear,
        antialiased), clamped; decoded in chunks of :attr:`chunk`, no grad."""
        parts = []
        for i in range(0, x.shape[0], self.chunk):
            pixels = x[i : i + self.chunk]
            if self.model.codec is not None:
                pixels = self.model.codec.decode(pixels)
            pixels = (pixels.float() + 1.0) / 2.0
            if tuple(pixels.shape[-2:]) != tuple(size):
                pixels = F.interpolate(pixels, size=tuple(size), mode="bilinear", align_corners=False, antialias=True)
            parts.append(pixels.clamp(0.0, 1.0).permute(0, 2, 3, 1))
        return torch.cat(parts)

    def timesteps(self, strength: float | None = None) -> Tensor:
        """Prepare the sampler for one refinement; return its (k,) int64 descending timesteps."""
        strength = check_strength(self.config.strength if strength is None else strength, self.config.steps)
        return self.sampler.set_timesteps(self.config.steps, strength=strength).to(torch.int64)

    def predict(
        self,
        noisy: Tensor,
        timestep: int,
        prompt: Prompt,
        cameras: Cameras,
        context: dict[str, Any] | None = None,
    ) -> Tensor:
        """ε̂ at one timestep for the whole batch, in denoiser calls of :attr:`chunk` views, with CFG.

        Shape:
            noisy: (B, c, h, w); cameras: B (any size; resized to the model's) -> (B, c, h, w) in noisy's dtype.
        """
        b = noisy.shape[0]
        cams = model_cameras(self.model, cameras)
        scale = float(self.config.cfg_scale)
        cond = self.encode_text(prompt.text).to(noisy.device)
        uncond = self.encode_text(prompt.negative).to(noisy.device) if scale != 1.0 else None
        parts = []
        for i in range(0, b, self.chunk):
            j = min(i + self.chunk, b)
            n = j - i
            t = torch.full((n,), int(timestep), dtype=torch.int64, device=noisy.device)
            c = cond.expand(n, *cond.shape[1:])
            u = None if uncond is None else uncond.expand(n, *uncond.shape[1:])
            eps = guided_noise(self.model, noisy[i:j], t, c, u, cams[i:j], _slice_context(context, b, i, j), scale,
                               self.config.model)  # fmt: skip
            parts.append(eps.to(noisy.dtype))
        return torch.cat(parts)

    # ------------------------------------------------------------------ the Refiner protocol
    @torch.no_grad()
    def refine(
        self,
        images: Tensor,
        prompt: Prompt,
        cameras: Cameras,
        *,
        strength: float | None = None,
        generator: torch.Generator,
        context: dict[str, Any] | None = None,
    ) -> Tensor:
        """SDEdit of a batch of renders (see the module docstring for the steps and the draw order).

        Args:
            images: (B, H, W, 3) float renders in [0, 1].
            prompt: text and negative (unconditional) prompt.
            cameras: the B cameras of the renders (any image size; resized to the model resolution).
            strength: in (0, 1]; None uses ``config.strength``.
            generator: the only randomness (ε, then the sampler's step noise).
            context: scene facts forwarded to the denoiser (the mocks' ROI and backgrounds).

        Returns:
            (B, H, W, 3) refined images in [0, 1], images' dtype and device, no gradient.

        Raises:
            ValueError: images not (B, H, W, 3) or not one camera per image.
            ConfigError: a strength outside (0, 1] or keeping no step; a batch not a multiple of ``frames``.
        """
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images have shape {tuple(images.shape)}; expected (B, H, W, 3)")
        b, h, w = images.shape[0], images.shape[1], images.shape[2]
        if len(cameras) != b:
            raise ValueError(f"{len(cameras)} cameras for {b} images; pass one camera per image")
        if b % self.frames:
            raise ConfigError(
                f"model {self.model.name!r} takes {self.frames} views per sample (frames = {self.frames}) but got a "
                f"batch of {b}; pass a multiple of {self.frames} images"
            )
        timesteps = self.timesteps(strength)
        x0 = self.encode_images(images)
        noise = torch.randn(x0.shape, generator=generator, device=generator.device, dtype=x0.dtype).to(x0.device)
        first = timesteps[:1].to(x0.device).repeat(b)
        x = self.sampler.add_noise(x0, noise, first)
        logger.debug("SDEdit: %d views, %d steps from t = %d (strength %s)", b, len(timesteps),
                     int(timesteps[0]), self.config.strength if strength is None else strength)  # fmt: skip
        for t in timesteps.tolist():
            eps = self.predict(x, t, prompt, cameras, context)
            x = self.sampler.step(eps, t, x, generator=generator).prev_sample
        return self.decode_images(x, (h, w)).to(device=images.device, dtype=images.dtype)


def _check_sampler(model: DiffusionModel, sampler: Sampler) -> None:
    """ConfigError unless ``sampler`` predicts from ε and has the model's training ᾱ_t."""
    prediction = getattr(getattr(sampler, "config", None), "prediction_type", "epsilon")
    if prediction != "epsilon":
        raise ConfigError(
            f"the SDEdit sampler is configured for prediction_type = {prediction!r} but the denoiser of model "
            f"{model.name!r} returns ε (epsilon); remove prediction_type from sampler_params"
        )
    expected = schedule_for(model).alphas_cumprod
    got = torch.as_tensor(sampler.alphas_cumprod, dtype=torch.float64).cpu()
    if got.shape != expected.shape or not torch.allclose(got, expected, rtol=1e-5, atol=1e-7):
        raise ConfigError(
            f"the SDEdit sampler's noise schedule ({got.shape[0]} steps) differs from the training schedule of "
            f"model {model.name!r} ({schedule_for(model).config()}); remove the schedule keys from sampler_params"
        )


def _sampler_fields(context: BuildContext, name: str) -> set[str] | None:
    """Field names of the sampler's config dataclass, or None when the registry cannot say."""
    spec_of = getattr(context.registry, "spec", None)
    if spec_of is None:
        return None
    try:
        spec = spec_of("sampler", name)
    except PluginError as exc:
        raise ConfigError(f"refiner sampler: {exc}") from None
    config = getattr(spec, "config", None)
    return {f.name for f in dataclasses.fields(config)} if dataclasses.is_dataclass(config) else None


def _build(config: SDEditConfig, context: BuildContext) -> SDEditRefiner:
    model = build_model(context, config.model, config.model_params)
    fields = _sampler_fields(context, config.sampler)
    params: dict[str, Any] = dict(schedule_for(model).config())
    params["prediction_type"] = "epsilon"
    if fields is not None:  # a sampler plugin without some of these keys keeps its own (checked below)
        params = {k: v for k, v in params.items() if k in fields}
    params.update(config.sampler_params)
    try:
        sampler = context.registry.create("sampler", config.sampler, params, context, where="sampler_params")
    except PluginError as exc:
        raise ConfigError(f"refiner sampler: {exc}") from None
    return SDEditRefiner(model, sampler, config)


SPEC = ComponentSpec(
    kind="refiner",
    description="SDEdit img2img refinement (DDIM/DDPM, classifier-free guidance) over any gaussedit.models model",
    config=SDEditConfig,
    build=_build,
)

__all__ = [
    "PER_SAMPLE_CONTEXT_KEYS",
    "SPEC",
    "SDEditConfig",
    "SDEditRefiner",
    "check_strength",
    "kept_steps",
]
