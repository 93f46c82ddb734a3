"""Score Distillation Sampling (DreamFusion, Poole et al. 2022): the one SDS implementation of gaussedit.

Every diffusion model (mock, ONNX, torch) plugs in as a :class:`~gaussedit.protocols.DiffusionModel` (an
ε-prediction denoiser, a text encoder, an optional latent codec); the maths below is shared by all of them:

1. resize the renders (B, H, W, 3) in [0, 1] to ``model.resolution`` (bilinear, antialiased), map to [-1, 1],
   channel first, and encode with the codec if the model has one: x (B, c, h, w);
2. draw per-sample timesteps t ~ U{⌊lo·T⌋, ..., ⌊hi·T⌋} (clipped to T − 1), then noise ε ~ N(0, I), both from the
   passed generator (in that order); x_t = sqrt(ᾱ_t) x + sqrt(1 − ᾱ_t) ε. A model with ``frames`` = F > 1 (F views
   form one sample, MVDream) gets B / F timesteps, each repeated for F consecutive images (B must be a multiple
   of F); with F = 1 that is one timestep per image;
3. ε̂ = ε_u + s (ε_c − ε_u), classifier-free guidance from ONE batched denoiser call on [uncond; cond]
   (the negative prompt is the unconditional prompt; with s = 1 only the conditional half is evaluated):
   :func:`guided_noise`, which SDEdit (:mod:`gaussedit.refine.sdedit`) shares;
4. grad = w(t) (ε̂ − ε), with w = 1 − ᾱ_t ("sds", DreamFusion), 1 ("uniform") or sqrt((1 − ᾱ_t) / ᾱ_t) ("snr",
   1/sqrt(SNR)). For a denoiser whose clean estimate is x̂_0, ε̂ − ε = sqrt(ᾱ_t / (1 − ᾱ_t)) (x − x̂_0), so "snr"
   makes grad the x_0-space residual x − x̂_0 and "sds" makes it sqrt(ᾱ_t (1 − ᾱ_t)) (x − x̂_0);
5. NaN guard: samples whose grad is not finite get a zero grad (and a logged warning); optional element-wise
   clipping to [−grad_clip, grad_clip];
6. loss = loss_weight · 0.5 · Σ (x − sg(x − grad))² / B, so ∂loss/∂x_b = loss_weight · grad_b / B: the
   gradient reaches the renders through the codec and the resize.

The denoiser sees the cameras resized to the model resolution (intrinsics scaled), doubled like the batch when
CFG is on, and the ``context`` dict unchanged (per-sample context tensors keep the batch size B; a mock that uses
them tiles them to the doubled batch).

A model with a latent codec must encode differentiably: when the renders need gradients and the latents do not,
:meth:`ScoreDistillation.encode_images` raises a :class:`~gaussedit.errors.ConfigError` naming the model.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.contracts import check_noise_prediction, component_boundary
from gaussedit.errors import ConfigError
from gaussedit.protocols import DiffusionModel, Prompt
from gaussedit.registry.spec import BuildContext, ComponentSpec
from gaussedit.samplers.schedule import NoiseSchedule

logger = logging.getLogger(__name__)

WEIGHTINGS = ("sds", "uniform", "snr")
"""Names of the timestep weightings w(t)."""


@dataclass
class SDSConfig:
    """Parameters of the SDS guidance.

    Attributes:
        model: entry-point name of the diffusion model in ``gaussedit.models`` (e.g. "mock-shape").
        model_params: that model's config values.
        cfg_scale: classifier-free guidance scale s (1 = conditional only, no unconditional pass).
        weighting: w(t): "sds" (1 − ᾱ_t, DreamFusion), "uniform" (1) or "snr" (sqrt((1 − ᾱ_t) / ᾱ_t)).
        grad_clip: clip the per-element gradient to [−grad_clip, grad_clip]; None = no clipping.
        loss_weight: factor on ``loss_sds``.
    """

    model: str = "mock-shape"
    model_params: dict[str, Any] = field(default_factory=dict)
    cfg_scale: float = 7.5
    weighting: str = "sds"
    grad_clip: float | None = None
    loss_weight: float = 1.0

    def __post_init__(self) -> None:
        if self.weighting not in WEIGHTINGS:
            raise ConfigError(f"weighting is {self.weighting!r}; use one of {', '.join(WEIGHTINGS)}")
        if self.grad_clip is not None and self.grad_clip <= 0:
            raise ConfigError(f"grad_clip is {self.grad_clip}; it must be positive, or null for no clipping")
        if self.cfg_scale < 0:
            raise ConfigError(f"cfg_scale is {self.cfg_scale}; it must be >= 0")


@dataclass
class SDSOutput:
    """Everything one SDS evaluation computed (for tests, debugging and custom losses).

    Attributes:
        loss: scalar ``loss_weight · 0.5 · Σ (x − sg(x − grad))² / B``, differentiable wrt the images.
        latents: (B, c, h, w) x, the model input the loss is taken on (differentiable).
        grad: (B, c, h, w) the SDS gradient after the NaN guard and clipping (no grad).
        timesteps: (B,) int64 sampled timesteps (equal within each group of ``frames`` consecutive samples).
        noise: (B, c, h, w) ε.
        noise_pred: (B, c, h, w) ε̂ after classifier-free guidance.
        weights: (B,) w(t).
        nonfinite: (B,) bool, samples whose gradient was zeroed by the NaN guard.
    """

    loss: Tensor
    latents: Tensor
    grad: Tensor
    timesteps: Tensor
    noise: Tensor
    noise_pred: Tensor
    weights: Tensor
    nonfinite: Tensor


# ---------------------------------------------------------------------------------------------- pure functions
def images_to_model_input(images: Tensor, resolution: tuple[int, int]) -> Tensor:
    """Renders to the model's image space.

    Shape:
        images: (B, H, W, 3) in [0, 1] -> (B, 3, h, w) in [-1, 1], (h, w) = ``resolution``; bilinear with
        antialiasing when the size changes, differentiable.
    """
    x = images.permute(0, 3, 1, 2)
    if tuple(x.shape[-2:]) != tuple(resolution):
        x = F.interpolate(x, size=tuple(resolution), mode="bilinear", align_corners=False, antialias=True)
    return x * 2.0 - 1.0


def timestep_bounds(timestep_range: tuple[float, float], num_train_timesteps: int) -> tuple[int, int]:
    """Integer bounds [⌊lo·T⌋, min(⌊hi·T⌋, T − 1)] of a (lo, hi) fraction range.

    Raises:
        ConfigError: unless 0 <= lo <= hi <= 1.
    """
    lo, hi = (float(v) for v in timestep_range)
    if not 0.0 <= lo <= hi <= 1.0:
        raise ConfigError(f"timestep range ({lo}, {hi}) is invalid; use fractions with 0 <= lo <= hi <= 1")
    last = num_train_timesteps - 1
    t_lo = min(int(lo * num_train_timesteps), last)
    t_hi = max(min(int(hi * num_train_timesteps), last), t_lo)
    return t_lo, t_hi


def sample_timesteps(
    batch: int,
    timestep_range: tuple[float, float],
    num_train_timesteps: int,
    generator: torch.Generator,
    *,
    frames: int = 1,
) -> Tensor:
    """(B,) int64 timesteps uniform on the bounds of :func:`timestep_bounds`, drawn on the generator's device.

    With ``frames`` = F > 1, B / F timesteps are drawn and each is repeated for F consecutive samples
    (``repeat_interleave``), so every group of F images shares one; F = 1 draws exactly as before (B numbers).

    Raises:
        ValueError: when F < 1 or B is not a multiple of F.
    """
    t_lo, t_hi = timestep_bounds(timestep_range, num_train_timesteps)
    if frames < 1:
        raise ValueError(f"frames is {frames}; it must be at least 1")
    if batch % frames:
        raise ValueError(f"a batch of {batch} is not a multiple of frames = {frames}")
    t = torch.randint(t_lo, t_hi + 1, (batch // frames,), generator=generator, device=generator.device)
    return t.repeat_interleave(frames) if frames > 1 else t


def classifier_free_guidance(eps_uncond: Tensor, eps_cond: Tensor, scale: float) -> Tensor:
    """ε̂ = ε_u + s (ε_c − ε_u). Shape: (B, ...) twice -> (B, ...)."""
    return eps_uncond + scale * (eps_cond - eps_uncond)


def cached_text_encoding(model: DiffusionModel, cache: dict[str, Tensor], text: str) -> Tensor:
    """(1, ...) conditioning of one prompt string from ``model.text_encoder``, no grad, memoised in ``cache``
    (keyed by the string; one cache per model instance)."""
    cached = cache.get(text)
    if cached is None:
        with torch.no_grad():
            cached = model.text_encoder.encode([text]).detach()
        cache[text] = cached
    return cached


def model_cameras(model: DiffusionModel, cameras: Cameras) -> Cameras:
    """The cameras as the denoiser sees them: resized (intrinsics scaled) to ``model.resolution`` (H, W)."""
    h, w = model.resolution
    if (cameras.width, cameras.height) != (w, h):
        cameras = cameras.resized(w, h)
    return cameras


def guided_noise(
    model: DiffusionModel,
    noisy: Tensor,
    timesteps: Tensor,
    cond: Tensor,
    uncond: Tensor | None,
    cameras: Cameras,
    context: dict[str, Any] | None,
    scale: float,
    name: str = "model",
) -> Tensor:
    """ε̂ with classifier-free guidance from ONE denoiser call on [uncond; cond] (only cond when ``scale`` = 1).

    Shared by SDS and SDEdit (:mod:`gaussedit.refine.sdedit`). The batch, timesteps, conditioning and cameras are
    doubled (uncond first); ``context`` is passed unchanged (per-sample context tensors keep the batch size B).

    Args:
        model: the diffusion model whose ``denoiser`` is called.
        noisy: (B, c, h, w) x_t.
        timesteps: (B,) int64 training timesteps.
        cond: (B, ...) conditional text encoding; uncond: (B, ...) unconditional one (the negative prompt), not
            used (and may be None) when ``scale`` = 1.
        cameras: the B cameras at the model resolution (:func:`model_cameras`).
        context: scene facts for the denoiser.
        scale: the guidance scale s: ε̂ = ε_u + s (ε_c − ε_u).
        name: the model's entry-point name, blamed when the denoiser's output breaks its contract
            (:func:`gaussedit.contracts.check_noise_prediction`).

    Returns:
        (B, c, h, w) ε̂, in the denoiser's output dtype.
    """
    denoiser = model.denoiser
    if scale == 1.0:
        with component_boundary("model", name):
            return check_noise_prediction(denoiser.predict_noise(noisy, timesteps, cond, cameras=cameras,
                                                                 context=context), noisy)  # fmt: skip
    if uncond is None:
        raise ValueError(f"classifier-free guidance with scale {scale} needs the unconditional encoding")
    doubled = torch.cat([noisy, noisy])
    eps = denoiser.predict_noise(
        doubled,
        torch.cat([timesteps, timesteps]),
        torch.cat([uncond, cond]),
        cameras=Cameras.cat([cameras, cameras]),
        context=context,
    )
    with component_boundary("model", name):
        check_noise_prediction(eps, doubled)
    eps_uncond, eps_cond = eps.chunk(2)
    return classifier_free_guidance(eps_uncond, eps_cond, scale)


def sds_weights(alpha_bar: Tensor, weighting: str) -> Tensor:
    """w(t) from ᾱ_t, same shape and dtype: "sds" 1 − ᾱ, "uniform" 1, "snr" sqrt((1 − ᾱ) / ᾱ)."""
    if weighting == "sds":
        return 1.0 - alpha_bar
    if weighting == "uniform":
        return torch.ones_like(alpha_bar)
    if weighting == "snr":
        return ((1.0 - alpha_bar) / alpha_bar).sqrt()
    raise ConfigError(f"weighting is {weighting!r}; use one of {', '.join(WEIGHTINGS)}")


def guard_nonfinite(grad: Tensor) -> tuple[Tensor, Tensor]:
    """Zero the gradient of every sample with a NaN/inf anywhere in it.

    Shape:
        grad: (B, ...) -> (grad (B, ...) finite, bad (B,) bool).
    """
    bad = ~torch.isfinite(grad).flatten(1).all(dim=1)
    keep = (~bad).reshape(-1, *([1] * (grad.ndim - 1)))
    grad = torch.where(keep, torch.nan_to_num(grad, nan=0.0, posinf=0.0, neginf=0.0), torch.zeros_like(grad))
    return grad, bad


def sds_loss(latents: Tensor, grad: Tensor) -> Tensor:
    """0.5 · Σ (x − sg(x − grad))² / B: a scalar whose gradient wrt ``latents`` (B, ...) is grad / B."""
    target = (latents - grad).detach()
    return 0.5 * F.mse_loss(latents, target, reduction="sum") / latents.shape[0]


def schedule_for(model: DiffusionModel) -> NoiseSchedule:
    """The :class:`NoiseSchedule` of a model (its ``schedule`` kwargs and ``num_train_timesteps``).

    Raises:
        ConfigError: when ``schedule['num_train_timesteps']`` contradicts ``model.num_train_timesteps``.
    """
    kwargs = dict(model.schedule)
    t = kwargs.setdefault("num_train_timesteps", model.num_train_timesteps)
    if t != model.num_train_timesteps:
        raise ConfigError(
            f"model {model.name!r} declares {model.num_train_timesteps} training timesteps but its schedule says "
            f"{t}; make them agree"
        )
    return NoiseSchedule(**kwargs)


# ---------------------------------------------------------------------------------------------- the guidance
class ScoreDistillation:
    """SDS guidance (implements :class:`gaussedit.protocols.Guidance`) for any :class:`DiffusionModel`.

    Args:
        model: the diffusion model.
        config: SDS parameters (``model``/``model_params`` are only used by the registry build).

    Attributes:
        multiview: the model's flag (camera-conditioned models get the batch cameras).
        frames: the model's ``frames`` (consecutive images per sample, sharing one timestep); batches must be a
            multiple of it.
        schedule: the model's :class:`NoiseSchedule`.

    Raises:
        ConfigError: when the model's ``frames`` is not a positive integer.
    """

    def __init__(self, model: DiffusionModel, config: SDSConfig | None = None) -> None:
        self.model = model
        self.config = config or SDSConfig()
        self.schedule = schedule_for(model)
        self.multiview = bool(model.multiview)
        self.context_keys = tuple(getattr(model, "context_keys", ()))
        self.frames = int(getattr(model, "frames", 1))
        if self.frames < 1:
            raise ConfigError(f"model {model.name!r} declares frames = {self.frames}; it must be at least 1")
        self._text_cache: dict[str, Tensor] = {}

    def with_concept(self, concept: Any) -> "ScoreDistillation":
        """The same guidance over ``model.with_concept(concept)`` (a new model, so a fresh text cache)."""
        return ScoreDistillation(self.model.with_concept(concept), self.config)

    # ------------------------------------------------------------------ helpers
    def encode_text(self, text: str) -> Tensor:
        """(1, ...) conditioning of one prompt string, cached per string, no grad."""
        return cached_text_encoding(self.model, self._text_cache, text)

    def encode_images(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) renders in [0, 1] -> (B, c, h, w) model input x (latents with a codec), differentiable.

        Raises:
            ConfigError: the renders need gradients (and grad mode is on) but the codec's latents have none.
        """
        x = images_to_model_input(images, self.model.resolution)
        if self.model.codec is None:
            return x
        latents = self.model.codec.encode(x)
        if images.requires_grad and torch.is_grad_enabled() and not latents.requires_grad:
            raise ConfigError(
                f"model {self.model.name!r}'s codec returned latents without gradient; its encoder must be "
                "differentiable (for ONNX models use vae_gradient = 'twin' or 'decoded-target')"
            )
        return latents

    def _model_cameras(self, cameras: Cameras) -> Cameras:
        return model_cameras(self.model, cameras)

    def predict(
        self,
        noisy: Tensor,
        timesteps: Tensor,
        prompt: Prompt,
        cameras: Cameras,
        context: dict[str, Any] | None = None,
    ) -> Tensor:
        """ε̂ with classifier-free guidance: one denoiser call on [uncond; cond] (cond only when s = 1), see
        :func:`guided_noise`.

        Shape:
            noisy: (B, c, h, w); timesteps: (B,) int64 -> (B, c, h, w).
        """
        b = noisy.shape[0]
        cams = self._model_cameras(cameras)
        cond = self.encode_text(prompt.text).to(noisy.device)
        cond = cond.expand(b, *cond.shape[1:])
        scale = float(self.config.cfg_scale)
        uncond = None
        if scale != 1.0:
            uncond = self.encode_text(prompt.negative).to(noisy.device)
            uncond = uncond.expand(b, *uncond.shape[1:])
        return guided_noise(self.model, noisy, timesteps, cond, uncond, cams, context, scale, self.config.model)

    # ------------------------------------------------------------------ evaluation
    def compute(
        self,
        images: Tensor,
        prompt: Prompt,
        cameras: Cameras,
        *,
        timestep_range: tuple[float, float],
        generator: torch.Generator,
        context: dict[str, Any] | None = None,
    ) -> SDSOutput:
        """One SDS evaluation with all intermediates (see the module docstring for the steps).

        Args:
            images: (B, H, W, 3) renders in [0, 1], differentiable.
            prompt: text and negative (unconditional) prompt.
            cameras: the B cameras of the renders.
            timestep_range: (lo, hi) fractions of T.
            generator: the only randomness (timesteps, then noise).
            context: scene facts forwarded to the denoiser (the mocks' ROI and backgrounds).
        """
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images have shape {tuple(images.shape)}; expected (B, H, W, 3)")
        if len(cameras) != images.shape[0]:
            raise ValueError(f"{len(cameras)} cameras for {images.shape[0]} images; pass one camera per image")
        if images.shape[0] % self.frames:
            raise ConfigError(
                f"model {self.model.name!r} takes {self.frames} views per sample (frames = {self.frames}) but got a "
                f"batch of {images.shape[0]}; pass a multiple of {self.frames} images"
            )
        latents = self.encode_images(images)
        b = latents.shape[0]
        t = sample_timesteps(b, timestep_range, self.schedule.num_train_timesteps, generator, frames=self.frames)
        noise = torch.randn(latents.shape, generator=generator, device=generator.device, dtype=latents.dtype)
        t, noise = t.to(latents.device), noise.to(latents.device)
        with torch.no_grad():
            noisy = self.schedule.add_noise(latents.detach(), noise, t)
            eps_hat = self.predict(noisy, t, prompt, cameras, context).to(latents.dtype)
            ab = self.schedule.alpha_bar(t, latents)
            weights = sds_weights(ab, self.config.weighting)
            grad, bad = guard_nonfinite(weights * (eps_hat - noise))
            if bool(bad.any()):
                logger.warning(
                    "SDS: %d of %d samples had a non-finite gradient (NaN/inf) and were skipped; check the "
                    "denoiser and the renders",
                    int(bad.sum()),
                    b,
                )
            if self.config.grad_clip is not None:
                grad = grad.clamp(-self.config.grad_clip, self.config.grad_clip)
        loss = self.config.loss_weight * sds_loss(latents, grad)
        return SDSOutput(
            loss=loss,
            latents=latents,
            grad=grad,
            timesteps=t,
            noise=noise,
            noise_pred=eps_hat,
            weights=weights.flatten(),
            nonfinite=bad,
        )

    def __call__(
        self,
        images: Tensor,
        prompt: Prompt,
        cameras: Cameras,
        *,
        timestep_range: tuple[float, float],
        generator: torch.Generator,
        context: dict[str, Any] | None = None,
    ) -> dict[str, Tensor]:
        """``{"loss_sds", "grad_norm" (mean per-sample L2 norm of grad), "timestep_mean"}`` scalars."""
        out = self.compute(
            images, prompt, cameras, timestep_range=timestep_range, generator=generator, context=context
        )
        return {
            "loss_sds": out.loss,
            "grad_norm": out.grad.flatten(1).norm(dim=1).mean().detach(),
            "timestep_mean": out.timesteps.to(torch.float32).mean(),
        }


def build_model(context: BuildContext, name: str, params: dict[str, Any]) -> DiffusionModel:
    """The diffusion model ``name`` with ``params``, through the registry (shared via the context's model cache)."""
    model = context.registry.create("model", name, dict(params), context)
    if not isinstance(model, DiffusionModel):
        raise ConfigError(
            f"model {name!r} built a {type(model).__name__}, not a DiffusionModel; pick a gaussedit.models entry point"
        )
    return model


def _build(config: SDSConfig, context: BuildContext) -> ScoreDistillation:
    return ScoreDistillation(build_model(context, config.model, config.model_params), config)


SPEC = ComponentSpec(
    kind="guidance",
    description="Score Distillation Sampling with classifier-free guidance over any gaussedit.models diffusion model",
    config=SDSConfig,
    build=_build,
)
