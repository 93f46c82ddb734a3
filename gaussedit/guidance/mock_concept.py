"""``mock-concept``: a learnable mock diffusion model for concept tokens, with a known answer.

Its clean estimate of every image is one flat colour decoded from the prompt's pooled token embedding:

    pooled(prompt) = mean of the embedding rows of the prompt's own tokens (no start/end/padding), (D,)
    colour(prompt) = sigmoid(W · pooled + b) in (0, 1)³, W (3, D) and b (3,) seeded
    x̂₀ = 2 · colour − 1 at every pixel (pixel space, [-1, 1]);  ε̂ = (x_t − sqrt(ᾱ_t) x̂₀) / sqrt(1 − ᾱ_t)

so SDS pulls renders towards ``colour(prompt)``, and learning a concept token from reference images of one colour
must move the token's row until ``colour("a <v1> horse")`` is that colour: a concept learner can be checked against
a known answer (:meth:`MockConceptModel.colour`). The unconditional prompt "" pools to zeros (colour sigmoid(b)).
The tokenizer is the tiny CLIP vocabulary of :mod:`gaussedit.models.tiny`, built in memory.

It implements :class:`~gaussedit.protocols.ConceptSupport`: ``with_concept`` adds the token and its row;
``training_parts`` gives the differentiable pieces :func:`gaussedit.concepts.learn.learn_concept` needs (it has no
cross-attention weights to fine-tune).
"""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.concepts.concept import Concept, ConceptTrainingParts
from gaussedit.errors import ConfigError
from gaussedit.models.tiny import tiny_clip_tokenizer
from gaussedit.models.tokenizer import ClipTokenizer
from gaussedit.protocols import DiffusionModel
from gaussedit.registry.spec import BuildContext, ComponentSpec
from gaussedit.samplers.schedule import STABLE_DIFFUSION_SCHEDULE, NoiseSchedule

MOCK_SCHEDULE = {k: v for k, v in STABLE_DIFFUSION_SCHEDULE.items() if k != "num_train_timesteps"}


@dataclass
class MockConceptConfig:
    """Config of ``mock-concept``.

    Attributes:
        dim: embedding width D.
        resolution: (H, W) of the model's images.
        seed: seed of the embedding table and the colour decoder.
        decoder_gain: scale of W (larger: colours saturate faster).
    """

    dim: int = 16
    resolution: tuple[int, int] = (32, 32)
    seed: int = 0
    decoder_gain: float = 1.0

    def __post_init__(self) -> None:
        if self.dim < 3:
            raise ConfigError(f"dim is {self.dim}; it must be at least 3")
        if len(self.resolution) != 2 or min(self.resolution) < 4:
            raise ConfigError(f"resolution is {self.resolution!r}; give [height, width], each at least 4")


class PooledColourEncoder:
    """Prompts -> (B, D) pooled token embeddings (the mock's conditioning)."""

    def __init__(self, tokenizer: ClipTokenizer, table: Tensor) -> None:
        self.tokenizer, self.table = tokenizer, table

    def pool(self, ids: Tensor, table: Tensor) -> Tensor:
        """(B, L) ids and a (V, D) table -> (B, D) mean of the content tokens' rows (zeros for none)."""
        special = torch.tensor([self.tokenizer.bos_id, self.tokenizer.eos_id, self.tokenizer.pad_id])
        mask = ~torch.isin(ids, special)
        rows = table[ids] * mask[..., None].to(table.dtype)
        return rows.sum(dim=1) / mask.sum(dim=1, keepdim=True).clamp_min(1).to(table.dtype)

    def encode(self, texts: list[str]) -> Tensor:
        return self.pool(self.tokenizer(list(texts)), self.table)


class ColourDenoiser:
    """ε̂ for a flat clean estimate decoded from the (B, D) conditioning (see the module docstring)."""

    def __init__(self, weight: Tensor, bias: Tensor, alphas_cumprod: Tensor) -> None:
        self.weight, self.bias, self.alphas_cumprod = weight, bias, alphas_cumprod

    def colour(self, conditioning: Tensor) -> Tensor:
        """(B, D) -> (B, 3) colours in (0, 1)."""
        return torch.sigmoid(conditioning @ self.weight.T + self.bias)

    def predict_noise(
        self,
        noisy: Tensor,
        timesteps: Tensor,
        conditioning: Tensor,
        *,
        cameras: Cameras | None = None,
        context: dict[str, Any] | None = None,
    ) -> Tensor:
        x0 = (2.0 * self.colour(conditioning) - 1.0)[:, :, None, None].to(noisy.dtype)
        ab = self.alphas_cumprod.to(noisy.device)[timesteps].to(noisy.dtype).reshape(-1, 1, 1, 1)
        return (noisy - ab.sqrt() * x0) / (1.0 - ab).sqrt()


class MockConceptModel(DiffusionModel):
    """The ``mock-concept`` :class:`DiffusionModel` (a subclass only to add :meth:`colour`)."""

    def colour(self, text: str) -> Tensor:
        """(3,) the colour the model's clean estimate has for ``text``."""
        encoder: PooledColourEncoder = self.text_encoder  # type: ignore[assignment]
        denoiser: ColourDenoiser = self.denoiser  # type: ignore[assignment]
        with torch.no_grad():
            return denoiser.colour(encoder.encode([text]))[0]


class MockConceptSupport:
    """:class:`~gaussedit.protocols.ConceptSupport` of ``mock-concept``."""

    def apply(self, model: DiffusionModel, concept: Concept) -> DiffusionModel:
        encoder: PooledColourEncoder = model.text_encoder  # type: ignore[assignment]
        if model.concept is not None:
            raise ConfigError(f"model {model.name!r} already has concept {model.concept.token!r}; apply one concept")
        if concept.dim != encoder.table.shape[1]:
            raise ConfigError(
                f"concept {concept.token!r} has {concept.dim}-wide rows; {model.name} embeds in "
                f"{encoder.table.shape[1]}"
            )
        if concept.attention:
            raise ConfigError(f"concept {concept.token!r} carries attention weights; mock-concept has none to replace")
        tokenizer, table = _extended(encoder, concept.token, concept.embedding)
        return dataclasses.replace(
            model,
            text_encoder=PooledColourEncoder(tokenizer, table),
            concept=concept,
            name=f"{model.name}+{concept.token}",
        )

    def training_parts(self, model: DiffusionModel, token: str, rows: int) -> ConceptTrainingParts:
        if rows != 1:
            raise ConfigError(f"mock-concept learns one embedding row per token, not {rows}")
        encoder: PooledColourEncoder = model.text_encoder  # type: ignore[assignment]
        denoiser: ColourDenoiser = model.denoiser  # type: ignore[assignment]
        tokenizer, _ = _extended(encoder, token, torch.zeros(1, encoder.table.shape[1]))
        base = encoder.table.detach().clone()

        def init_rows(word: str) -> Tensor:
            ids = encoder.tokenizer.content_ids(word)
            if not ids:
                raise ConfigError(f"the category word {word!r} has no tokens; pass a word such as 'horse'")
            return base[ids].mean(dim=0, keepdim=True)

        return ConceptTrainingParts(
            tokenizer=tokenizer,
            token_ids=torch.tensor([base.shape[0]]),
            base_table=base,
            encode_text=lambda ids, table: encoder.pool(ids, table),
            attention={},
            predict_noise=lambda noisy, t, cond, weights: denoiser.predict_noise(noisy, t, cond),
            encode_images=lambda images: images.detach(),
            resolution=model.resolution,
            schedule={"num_train_timesteps": model.num_train_timesteps, **model.schedule},
            init_rows=init_rows,
        )


def _extended(encoder: PooledColourEncoder, token: str, rows: Tensor) -> tuple[ClipTokenizer, Tensor]:
    tokenizer = encoder.tokenizer.copy()
    new_id = tokenizer.add_token(token)
    if new_id != encoder.table.shape[0]:
        raise ConfigError(f"token {token!r} is already in the vocabulary (id {new_id}); choose another, e.g. '<v2>'")
    return tokenizer, torch.cat([encoder.table, rows.to(encoder.table.dtype)])


def build_concept_model(config: MockConceptConfig) -> MockConceptModel:
    """The ``mock-concept`` model (no registry needed)."""
    g = torch.Generator().manual_seed(config.seed)
    tokenizer = tiny_clip_tokenizer()
    table = torch.randn(tokenizer.vocab_size, config.dim, generator=g)
    weight = torch.randn(3, config.dim, generator=g) * (config.decoder_gain / config.dim**0.5)
    bias = torch.zeros(3)
    schedule = NoiseSchedule(num_train_timesteps=1000, **MOCK_SCHEDULE)
    digest = hashlib.sha256(b"".join(t.numpy().tobytes() for t in (table, weight, bias))).hexdigest()[:16]
    return MockConceptModel(
        denoiser=ColourDenoiser(weight, bias, schedule.alphas_cumprod),
        text_encoder=PooledColourEncoder(tokenizer, table),
        codec=None,
        resolution=tuple(config.resolution),
        num_train_timesteps=1000,
        schedule=dict(MOCK_SCHEDULE),
        name="mock-concept",
        fingerprint=f"mock-concept:{digest}",
        concepts=MockConceptSupport(),
    )


def _build(config: MockConceptConfig, context: BuildContext) -> MockConceptModel:
    return build_concept_model(config)


CONCEPT_SPEC = ComponentSpec(
    kind="model",
    description="mock: flat colour decoded from the pooled prompt embedding; learnable concept tokens (known answer)",
    config=MockConceptConfig,
    build=_build,
)
