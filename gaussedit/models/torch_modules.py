"""A :class:`~gaussedit.protocols.DiffusionModel` from torch modules that follow diffusers' call conventions.

This is how a plugin that has torch modules (its own, diffusers', or a torch twin of an ONNX graph) gets the core
SDS with full autograd. The modules are called as:

* UNet: ``unet(sample (B, c, h, w), timestep (B,), encoder_hidden_states (B, L, D)[, camera=(B, 16)])``
  returning a tensor, a tuple whose first item is the prediction, or an object with ``.sample``;
* text encoder: ``text_encoder(input_ids (B, L))`` returning the last hidden state first (B, L, D);
* VAE encoder: ``vae_encoder(sample (B, 3, H, W) in [-1, 1])`` returning the posterior ``"moments"``
  (B, 2c, h, w: mean then log-variance; optimum's ``latent_parameters``, diffusers' ``quant_conv`` output) or its
  ``"mean"`` (B, c, h, w) (a twin of a diffusers export, whose in-graph sample evaluates to the mean);
* VAE decoder: ``vae_decoder(latent_sample (B, c, h, w))`` returning (B, 3, H, W) in [-1, 1].

Latents are scaled as in diffusers: z = (mean − shift_factor) · scaling_factor (0.18215 for SD 1.5), and
decoding divides it back. Encoding always takes the posterior mean, never a sample, so the same seed gives the
same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Literal, Mapping

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError
from gaussedit.models.mvdream import mvdream_camera_from_context
from gaussedit.models.prediction import check_prediction_type, epsilon_from_prediction
from gaussedit.models.tokenizer import ClipTokenizer
from gaussedit.protocols import DiffusionModel
from gaussedit.samplers.schedule import STABLE_DIFFUSION_SCHEDULE, NoiseSchedule

SD15_SCALING_FACTOR = 0.18215
"""Stable Diffusion 1.x/2.x VAE latent scaling factor (used when an export's VAE config does not say)."""

EncoderOutput = Literal["moments", "mean"]


def first_tensor(output: Any) -> Tensor:
    """The prediction of a module output: a tensor, the first item of a tuple/list, or ``.sample``."""
    if isinstance(output, Tensor):
        return output
    if isinstance(output, (tuple, list)) and output and isinstance(output[0], Tensor):
        return output[0]
    sample = getattr(output, "sample", None)
    if isinstance(sample, Tensor):
        return sample
    raise TypeError(f"module returned {type(output).__name__}; expected a tensor, a tuple of tensors or .sample")


def posterior_mean(output: Tensor, encoder_output: EncoderOutput) -> Tensor:
    """(B, c, h, w) mean of a VAE encoder output: the first half of the channels of ``"moments"``, or as is."""
    if encoder_output == "mean":
        return output
    if output.shape[1] % 2:
        raise ConfigError(f"VAE encoder moments have {output.shape[1]} channels; expected 2c (mean, log-variance)")
    return output[:, : output.shape[1] // 2]


@dataclass
class LatentScaling:
    """diffusers' latent scaling: z = (mean − shift_factor) · scaling_factor."""

    scaling_factor: float = SD15_SCALING_FACTOR
    shift_factor: float = 0.0

    def scale(self, mean: Tensor) -> Tensor:
        return (mean - self.shift_factor) * self.scaling_factor

    def unscale(self, latents: Tensor) -> Tensor:
        return latents / self.scaling_factor + self.shift_factor


class ModuleTextEncoder:
    """Prompts -> (B, L, D) conditioning through a tokenizer and a text-encoder module (no grad unless asked).

    Args:
        module: ``module(input_ids) -> last_hidden_state first``.
        tokenizer: the CLIP tokenizer (its ``max_length`` is L).
        ids_dtype: dtype the module takes its ids in (int64 or int32).
        device: where ids are created.
    """

    def __init__(
        self,
        module: Callable[..., Any],
        tokenizer: ClipTokenizer,
        *,
        ids_dtype: torch.dtype = torch.int64,
        device: torch.device | str = "cpu",
    ) -> None:
        self.module = module
        self.tokenizer = tokenizer
        self.ids_dtype = ids_dtype
        self.device = torch.device(device)

    def encode(self, texts: list[str]) -> Tensor:
        ids = self.tokenizer(list(texts)).to(self.device, self.ids_dtype)
        return first_tensor(self.module(ids)).to(torch.float32)


class ModuleCodec:
    """Images <-> scaled latents through a VAE encoder module (differentiable) and a decoder callable.

    Args:
        encoder: ``encoder(sample) -> moments | mean`` (see ``encoder_output``).
        decoder: ``decoder(latent_sample) -> image`` in [-1, 1]; any callable (a module or an onnxruntime session).
        scaling: the latent scaling.
        encoder_output: what the encoder returns.
    """

    def __init__(
        self,
        encoder: Callable[..., Any],
        decoder: Callable[..., Any] | None,
        *,
        scaling: LatentScaling | None = None,
        encoder_output: EncoderOutput = "moments",
    ) -> None:
        self.encoder = encoder
        self.decoder = decoder
        self.scaling = scaling or LatentScaling()
        self.encoder_output = encoder_output

    def encode(self, images: Tensor) -> Tensor:
        """(B, 3, H, W) in [-1, 1] -> (B, c, h, w) scaled posterior means, differentiable through the encoder."""
        return self.scaling.scale(posterior_mean(first_tensor(self.encoder(images)), self.encoder_output))

    def decode(self, latents: Tensor) -> Tensor:
        """(B, c, h, w) scaled latents -> (B, 3, H, W) in [-1, 1]."""
        if self.decoder is None:
            raise ConfigError("this model has no VAE decoder; add vae_decoder to the export")
        return first_tensor(self.decoder(self.scaling.unscale(latents)))


class ModuleDenoiser:
    """ε-prediction through a UNet module with diffusers' call convention.

    Args:
        unet: the UNet (see the module docstring).
        alphas_cumprod: (T,) ᾱ of the training schedule (for v- and x0-prediction).
        prediction_type: ``"epsilon"``, ``"v_prediction"`` or ``"sample"``.
        timestep_dtype: dtype of the timestep argument (int64, or float for exports that take float timesteps).
        camera_conditioning: for MVDream-like UNets: pass ``camera=`` (B, 16) built from the cameras and the
            scene frame in ``context`` (:func:`~gaussedit.models.mvdream.mvdream_camera_from_context`).
        azimuth_offset_deg: MVDream camera azimuth offset.
        extra_kwargs: constant keyword arguments for every call (e.g. ``num_frames``).
    """

    def __init__(
        self,
        unet: Callable[..., Any],
        *,
        alphas_cumprod: Tensor,
        prediction_type: str = "epsilon",
        timestep_dtype: torch.dtype = torch.int64,
        camera_conditioning: bool = False,
        azimuth_offset_deg: float = 0.0,
        extra_kwargs: Mapping[str, Any] | None = None,
    ) -> None:
        self.unet = unet
        self.alphas_cumprod = alphas_cumprod
        self.prediction_type = check_prediction_type(prediction_type)
        self.timestep_dtype = timestep_dtype
        self.camera_conditioning = camera_conditioning
        self.azimuth_offset_deg = azimuth_offset_deg
        self.extra_kwargs = dict(extra_kwargs or {})

    def predict_noise(
        self,
        noisy: Tensor,
        timesteps: Tensor,
        conditioning: Tensor,
        *,
        cameras: Cameras | None = None,
        context: dict[str, Any] | None = None,
    ) -> Tensor:
        kwargs = dict(self.extra_kwargs)
        if self.camera_conditioning:
            if cameras is None:
                raise ValueError("a camera-conditioned UNet needs the cameras of the batch")
            kwargs["camera"] = mvdream_camera_from_context(
                cameras, context, azimuth_offset_deg=self.azimuth_offset_deg
            ).to(noisy.device, noisy.dtype)
        out = first_tensor(self.unet(noisy, timesteps.to(self.timestep_dtype), conditioning.to(noisy.dtype), **kwargs))
        return epsilon_from_prediction(out, noisy, timesteps, self.alphas_cumprod, self.prediction_type)


@dataclass
class TorchModules:
    """What a torch-module model plugin supplies (see the module docstring for the call conventions).

    Attributes:
        unet, text_encoder, tokenizer: required.
        vae_encoder, vae_decoder: the codec (None for a pixel-space model: both None).
        encoder_output: what ``vae_encoder`` returns ("moments" or "mean").
        scaling: latent scaling.
        resolution: (H, W) of the model's images.
        schedule: :class:`~gaussedit.samplers.NoiseSchedule` kwargs of the training schedule.
        prediction_type: what the UNet predicts.
        timestep_dtype: dtype of the UNet's timestep argument.
        multiview, frames: MVDream-like camera conditioning and views per sample.
        unet_kwargs: constant extra UNet keyword arguments.
        name: for logs and reports.
    """

    unet: Callable[..., Any]
    text_encoder: Callable[..., Any]
    tokenizer: ClipTokenizer
    vae_encoder: Callable[..., Any] | None = None
    vae_decoder: Callable[..., Any] | None = None
    encoder_output: EncoderOutput = "moments"
    scaling: LatentScaling = field(default_factory=LatentScaling)
    resolution: tuple[int, int] = (512, 512)
    schedule: dict[str, Any] = field(default_factory=lambda: dict(STABLE_DIFFUSION_SCHEDULE))
    prediction_type: str = "epsilon"
    timestep_dtype: torch.dtype = torch.int64
    multiview: bool = False
    frames: int = 1
    azimuth_offset_deg: float = 0.0
    unet_kwargs: dict[str, Any] = field(default_factory=dict)
    name: str = "torch-modules"


def diffusion_model_from_modules(modules: TorchModules, *, device: torch.device | str = "cpu") -> DiffusionModel:
    """The :class:`DiffusionModel` SDS uses, from torch modules (gradients flow through ``vae_encoder``)."""
    schedule = dict(modules.schedule)
    num_train = int(schedule.pop("num_train_timesteps", 1000))
    alphas_cumprod = NoiseSchedule(num_train_timesteps=num_train, **schedule).alphas_cumprod
    codec = None
    if modules.vae_encoder is not None:
        codec = ModuleCodec(
            modules.vae_encoder, modules.vae_decoder, scaling=modules.scaling, encoder_output=modules.encoder_output
        )
    denoiser = ModuleDenoiser(
        modules.unet,
        alphas_cumprod=alphas_cumprod,
        prediction_type=modules.prediction_type,
        timestep_dtype=modules.timestep_dtype,
        camera_conditioning=modules.multiview,
        azimuth_offset_deg=modules.azimuth_offset_deg,
        extra_kwargs=modules.unet_kwargs,
    )
    return DiffusionModel(
        denoiser=denoiser,
        text_encoder=ModuleTextEncoder(modules.text_encoder, modules.tokenizer, device=device),
        codec=codec,
        resolution=tuple(modules.resolution),
        num_train_timesteps=num_train,
        schedule=schedule,
        multiview=modules.multiview,
        name=modules.name,
        frames=modules.frames,
    )
