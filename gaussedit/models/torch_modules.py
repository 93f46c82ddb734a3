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

Concept tokens (:mod:`gaussedit.concepts`): when the text encoder is an ``nn.Module`` the model gets a
:class:`TorchConceptSupport`. Applying a concept never touches the modules: the text encoder is evaluated with
``torch.func.functional_call`` and an extended copy of its token-embedding table (the module at
:attr:`TorchModules.token_embedding`, (V, D) -> (V + 1, D), the new token's id is V), and the UNet with the
concept's cross-attention weights in place of its own (``{"<path>.weight": (out, in)}``). So the base model and any
number of concept models share one set of weights, and a prompt without the token gives bit-identical
conditioning. The model's :attr:`~gaussedit.protocols.DiffusionModel.fingerprint` (what a learned concept records
as its base model) is :func:`modules_fingerprint`.
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Callable, Literal, Mapping

import torch
from torch import Tensor, nn

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError
from gaussedit.models.mvdream import mvdream_camera_from_context
from gaussedit.models.prediction import check_prediction_type, epsilon_from_prediction
from gaussedit.models.tokenizer import ClipTokenizer
from gaussedit.protocols import DiffusionModel
from gaussedit.samplers.schedule import STABLE_DIFFUSION_SCHEDULE, NoiseSchedule

if TYPE_CHECKING:
    from gaussedit.concepts.concept import Concept, ConceptTrainingParts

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


def call_module(module: Callable[..., Any], parameters: Mapping[str, Tensor] | None, *args: Any, **kwargs: Any) -> Any:
    """``module(*args, **kwargs)``, with ``parameters`` (name -> tensor) in place of the module's own when given
    (``torch.func.functional_call``: the module is not modified, and gradients flow to the tensors passed)."""
    if not parameters:
        return module(*args, **kwargs)
    if not isinstance(module, nn.Module):
        raise ConfigError(f"{type(module).__name__} is not a torch module; its weights cannot be replaced")
    return torch.func.functional_call(module, dict(parameters), args, kwargs)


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
        parameters: tensors used in place of the module's own, by parameter name (a concept's extended
            token-embedding table); None: the module as it is.
    """

    def __init__(
        self,
        module: Callable[..., Any],
        tokenizer: ClipTokenizer,
        *,
        ids_dtype: torch.dtype = torch.int64,
        device: torch.device | str = "cpu",
        parameters: Mapping[str, Tensor] | None = None,
    ) -> None:
        self.module = module
        self.tokenizer = tokenizer
        self.ids_dtype = ids_dtype
        self.device = torch.device(device)
        self.parameters = dict(parameters or {})

    def encode(self, texts: list[str]) -> Tensor:
        ids = self.tokenizer(list(texts)).to(self.device, self.ids_dtype)
        return first_tensor(call_module(self.module, self.parameters, ids)).to(torch.float32)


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
        parameters: tensors used in place of the UNet's own, by parameter name (a concept's cross-attention
            weights ``"<path>.weight"``); None: the UNet as it is.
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
        parameters: Mapping[str, Tensor] | None = None,
    ) -> None:
        self.unet = unet
        self.parameters = dict(parameters or {})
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
        return self.predict_noise_with(
            self.parameters, noisy, timesteps, conditioning, cameras=cameras, context=context
        )

    def predict_noise_with(
        self,
        parameters: Mapping[str, Tensor] | None,
        noisy: Tensor,
        timesteps: Tensor,
        conditioning: Tensor,
        *,
        cameras: Cameras | None = None,
        context: dict[str, Any] | None = None,
    ) -> Tensor:
        """ε-prediction with ``parameters`` (name -> tensor, differentiable) in place of the UNet's own."""
        kwargs = dict(self.extra_kwargs)
        if self.camera_conditioning:
            if cameras is None:
                raise ValueError("a camera-conditioned UNet needs the cameras of the batch")
            kwargs["camera"] = mvdream_camera_from_context(
                cameras, context, azimuth_offset_deg=self.azimuth_offset_deg
            ).to(noisy.device, noisy.dtype)
        out = first_tensor(
            call_module(
                self.unet, parameters, noisy, timesteps.to(self.timestep_dtype), conditioning.to(noisy.dtype), **kwargs
            )
        )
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
        token_embedding: module path of the text encoder's token-embedding ``nn.Embedding`` (V, D), for concept
            tokens ("token_embedding" for :class:`~gaussedit.models.tiny.TinyTextEncoder`,
            "text_model.embeddings.token_embedding" for transformers' ``CLIPTextModel``).
        fingerprint: identifies the weights; "" computes :func:`modules_fingerprint` (a plugin that knows its
            export's hash passes that instead).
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
    token_embedding: str = "token_embedding"
    fingerprint: str = ""


FINGERPRINTED_MODULES = ("unet", "text_encoder", "vae_encoder", "vae_decoder")
"""The :class:`TorchModules` fields :func:`modules_fingerprint` hashes, in this order."""


def modules_fingerprint(modules: TorchModules) -> str:
    """SHA-256 (hex, first 16 characters) of the weights of the UNet, the text encoder and both VAE halves.

    For each of :data:`FINGERPRINTED_MODULES` in turn: its name, then, for every entry of its ``state_dict()`` in
    sorted key order, the key, dtype and shape and the tensor's raw bytes (CPU, contiguous, native byte order).
    A field that is None or has no ``state_dict`` (an onnxruntime session) contributes its name and a marker only.
    Same weights give the same fingerprint whatever the device; a single changed value changes it. It reads every
    weight once (a second or two for Stable Diffusion).
    """
    h = hashlib.sha256()
    for role in FINGERPRINTED_MODULES:
        module = getattr(modules, role)
        h.update(role.encode("utf-8") + b"\0")
        state_dict = getattr(module, "state_dict", None)
        if not callable(state_dict):
            h.update(b"-\0")
            continue
        state = state_dict()
        for key in sorted(state):
            value = state[key]
            if not isinstance(value, Tensor):
                continue
            t = value.detach().cpu().contiguous()
            h.update(f"{key}\0{str(t.dtype).removeprefix('torch.')}\0{tuple(t.shape)}\0".encode("utf-8"))
            h.update(t.reshape(-1).view(torch.uint8).numpy())
    return h.hexdigest()[:16]


def diffusion_model_from_modules(modules: TorchModules, *, device: torch.device | str = "cpu") -> DiffusionModel:
    """The :class:`DiffusionModel` SDS uses, from torch modules (gradients flow through ``vae_encoder``).

    Its ``fingerprint`` is ``modules.fingerprint`` or :func:`modules_fingerprint`; its ``concepts`` a
    :class:`TorchConceptSupport` when the text encoder is an ``nn.Module`` (else None: no concept tokens).
    """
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
    concepts = TorchConceptSupport(modules) if isinstance(modules.text_encoder, nn.Module) else None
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
        fingerprint=modules.fingerprint or modules_fingerprint(modules),
        concepts=concepts,
    )


KV_SUFFIXES = ("attn2.to_k", "attn2.to_v")
"""Module-path endings of the cross-attention key/value projections Custom Diffusion fine-tunes."""


class TorchConceptSupport:
    """:class:`~gaussedit.protocols.ConceptSupport` of a model built by :func:`diffusion_model_from_modules`.

    Concepts are applied without modifying the modules (see the module docstring): the new token gets id V (the
    embedding table's row count; the tokenizer must have exactly V ids), the table grows to (V + 1, D), and the
    concept's attention weights replace the UNet's own by module path. Torch-module models take one-row
    concepts (Custom Diffusion's single token).

    Args:
        modules: the modules the model was built from.
    """

    def __init__(self, modules: TorchModules) -> None:
        self.modules = modules

    # ------------------------------------------------------------------ ConceptSupport
    def apply(self, model: DiffusionModel, concept: "Concept") -> DiffusionModel:
        """A new model whose tokenizer knows ``concept.token`` and whose modules run with its weights.

        Raises:
            ConfigError: a model that already has a concept, a concept with several rows or of another width D,
                a token the tokenizer already has, an attention layer the UNet does not have or of another shape.
        """
        if model.concept is not None:
            raise ConfigError(f"model {model.name!r} already has concept {model.concept.token!r}; apply "
                              f"{concept.token!r} to the base model instead")  # fmt: skip
        if concept.embedding.shape[0] != 1:
            raise ConfigError(f"concept {concept.token!r} has {concept.embedding.shape[0]} embedding rows; "
                              f"{model.name!r} takes one-row concepts (Custom Diffusion's single token)")  # fmt: skip
        param, weight = self._embedding()
        if concept.dim != weight.shape[1]:
            raise ConfigError(f"concept {concept.token!r} has {concept.dim}-channel embeddings but {model.name!r}'s "
                              f"text encoder has {weight.shape[1]}; it was learned on another model")  # fmt: skip
        tokenizer, _ = self._extended_tokenizer(concept.token, int(weight.shape[0]))
        text_encoder = model.text_encoder
        denoiser = model.denoiser
        if not isinstance(text_encoder, ModuleTextEncoder) or not isinstance(denoiser, ModuleDenoiser):
            raise ConfigError(f"model {model.name!r} was not built by diffusion_model_from_modules; "
                              "it cannot take concept tokens")  # fmt: skip
        table = torch.cat([weight.detach(), concept.embedding.to(weight.device, weight.dtype)])
        text_encoder = copy.copy(text_encoder)
        text_encoder.tokenizer = tokenizer
        text_encoder.parameters = {param: table}
        if concept.attention:
            denoiser = copy.copy(denoiser)
            denoiser.parameters = self._attention_parameters(concept.attention, what=f"concept {concept.token!r}")
        return dataclasses.replace(
            model, text_encoder=text_encoder, denoiser=denoiser, concept=concept, name=f"{model.name}+{concept.token}"
        )

    def training_parts(self, model: DiffusionModel, token: str, rows: int) -> "ConceptTrainingParts":
        """Differentiable pieces for learning ``token`` (see :class:`~gaussedit.concepts.ConceptTrainingParts`).

        ``encode_text(ids, table)`` runs the text encoder with ``table`` (V + 1, D) as its token embedding;
        ``predict_noise(noisy, t, cond, weights)`` the UNet with ``weights`` (path -> (out, in)) in place of its
        own, converted to ε like the model's denoiser (the modules' other parameters are frozen: gradients reach
        only ``table`` and ``weights``, never the modules' ``.grad``); ``attention`` holds float32 copies of every
        ``attn2.to_k`` / ``attn2.to_v`` ``nn.Linear`` weight; ``init_rows(word)`` is the mean of the word's token
        rows, (1, D) float32; ``base_table`` a float32 copy of the table, (V, D).

        Raises:
            ConfigError: ``rows`` other than 1, a camera-conditioned model, a model that already has a concept,
                a token the tokenizer already has, or a tokenizer/table mismatch.
        """
        from gaussedit.concepts.concept import ConceptTrainingParts

        if rows != 1:
            raise ConfigError(f"{model.name!r} learns one-row concepts (Custom Diffusion's single token), "
                              f"not {rows} rows")  # fmt: skip
        if model.concept is not None:
            raise ConfigError(f"model {model.name!r} already has concept {model.concept.token!r}; learn from the "
                              "base model")  # fmt: skip
        if self.modules.multiview:
            raise ConfigError(f"{model.name!r} is camera-conditioned; learn the concept with a single-view model")
        denoiser = model.denoiser
        if not isinstance(model.text_encoder, ModuleTextEncoder) or not isinstance(denoiser, ModuleDenoiser):
            raise ConfigError(f"model {model.name!r} was not built by diffusion_model_from_modules; "
                              "it cannot learn concept tokens")  # fmt: skip
        param, weight = self._embedding()
        vocab = int(weight.shape[0])
        tokenizer, new_id = self._extended_tokenizer(token, vocab)
        text_module = self.modules.text_encoder
        ids_dtype = model.text_encoder.ids_dtype
        unet = self._unet()
        # The modules' own parameters enter as detached views: gradients reach only the table and the weights
        # passed, and backward neither computes nor accumulates .grad for the frozen model.
        frozen_text = {name: p.detach() for name, p in text_module.named_parameters()}
        frozen_unet = {name: p.detach() for name, p in unet.named_parameters()}

        def encode_text(ids: Tensor, table: Tensor) -> Tensor:
            if table.ndim != 2 or table.shape[0] != vocab + 1 or table.shape[1] != weight.shape[1]:
                raise ValueError(f"table has shape {tuple(table.shape)}; expected ({vocab + 1}, {weight.shape[1]})")
            parameters = {**frozen_text, param: table.to(weight.device, weight.dtype)}
            ids = ids.to(weight.device, ids_dtype)
            return first_tensor(call_module(text_module, parameters, ids)).to(torch.float32)

        def predict_noise(noisy: Tensor, timesteps: Tensor, conditioning: Tensor, weights: dict[str, Tensor]) -> Tensor:
            parameters = {**frozen_unet, **self._attention_parameters(weights, what="the trained weights")}
            return denoiser.predict_noise_with(parameters, noisy, timesteps, conditioning)

        codec = model.codec

        def encode_images(images: Tensor) -> Tensor:
            with torch.no_grad():
                return codec.encode(images) if codec is not None else images

        base_tokenizer = self.modules.tokenizer

        def init_rows(word: str) -> Tensor:
            encoding = base_tokenizer.tokenizer.encode(word, special_tokens=False)
            ids = [i for i, keep in zip(encoding.ids, encoding.mask) if keep]  # drop the padding
            if not word.strip() or not ids:
                raise ConfigError(f"initial word {word!r} has no tokens; give a word such as the category")
            with torch.no_grad():
                rows_ = weight.detach()[torch.tensor(ids, device=weight.device)].to(torch.float32)
            return rows_.mean(dim=0, keepdim=True)

        attention = {
            name: module.weight.detach().to(torch.float32).clone()
            for name, module in unet.named_modules()
            if name.endswith(KV_SUFFIXES) and isinstance(module, nn.Linear)
        }
        return ConceptTrainingParts(
            tokenizer=tokenizer,
            token_ids=torch.tensor([new_id], dtype=torch.int64),
            base_table=weight.detach().to(torch.float32).clone(),
            encode_text=encode_text,
            attention=attention,
            predict_noise=predict_noise,
            encode_images=encode_images,
            resolution=tuple(model.resolution),
            schedule=dict(model.schedule, num_train_timesteps=model.num_train_timesteps),
            init_rows=init_rows,
        )

    # ------------------------------------------------------------------ internals
    def _embedding(self) -> tuple[str, Tensor]:
        """(parameter name, (V, D) weight) of the text encoder's token embedding."""
        module = self.modules.text_encoder
        path = self.modules.token_embedding
        if not isinstance(module, nn.Module):
            raise ConfigError(f"the text encoder of {self.modules.name!r} is not a torch module; "
                              "it cannot take concept tokens")  # fmt: skip
        try:
            embedding = module.get_submodule(path)
        except AttributeError:
            raise ConfigError(
                f"the text encoder of {self.modules.name!r} has no module {path!r}; set "
                "TorchModules.token_embedding to the path of its token nn.Embedding"
            ) from None
        weight = getattr(embedding, "weight", None)
        if not isinstance(weight, Tensor) or weight.ndim != 2:
            raise ConfigError(f"{path!r} of {self.modules.name!r}'s text encoder has no (V, D) weight; set "
                              "TorchModules.token_embedding to the path of its token nn.Embedding")  # fmt: skip
        return f"{path}.weight" if path else "weight", weight

    def _extended_tokenizer(self, token: str, vocab: int) -> tuple[ClipTokenizer, int]:
        """A copy of the tokenizer with ``token`` added as id ``vocab`` (the table's row count)."""
        base = self.modules.tokenizer
        if base.tokenizer.token_to_id(token) is not None:
            raise ConfigError(f"token {token!r} is already in {self.modules.name!r}'s vocabulary; "
                              "choose a new one such as '<v1>'")  # fmt: skip
        tokenizer = base.with_max_length(base.max_length)
        new_id = tokenizer.add_token(token)
        if new_id != vocab:
            raise ConfigError(
                f"the tokenizer of {self.modules.name!r} gives the new token {token!r} id {new_id}, but "
                f"the embedding table has {vocab} rows; its tokenizer and text encoder do not match"
            )
        return tokenizer, new_id

    def _unet(self) -> nn.Module:
        unet = self.modules.unet
        if not isinstance(unet, nn.Module):
            raise ConfigError(f"the UNet of {self.modules.name!r} is not a torch module; "
                              "its cross-attention weights cannot be replaced")  # fmt: skip
        return unet

    def _attention_parameters(self, weights: Mapping[str, Tensor], *, what: str) -> dict[str, Tensor]:
        """``{"<path>.weight": weight}`` checked against the UNet (module exists, same shape), on its device."""
        unet = self._unet()
        out = {}
        for path, w in weights.items():
            try:
                module = unet.get_submodule(path)
            except AttributeError:
                raise ConfigError(
                    f"{what}: attention layer {path!r} is not a module of {self.modules.name!r}'s "
                    "UNet; the concept was learned on another model"
                ) from None
            current = getattr(module, "weight", None)
            if not isinstance(current, Tensor):
                raise ConfigError(f"{what}: attention layer {path!r} of {self.modules.name!r}'s UNet has no weight")
            if tuple(w.shape) != tuple(current.shape):
                raise ConfigError(f"{what}: attention layer {path!r} has shape {tuple(w.shape)} but "
                                  f"{self.modules.name!r}'s UNet has {tuple(current.shape)}; the concept was "
                                  "learned on another model")  # fmt: skip
            out[f"{path}.weight"] = w.to(current.device, current.dtype)
        return out
