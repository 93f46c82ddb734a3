"""A personalised concept token (V*) and what a model needs to learn one.

GaussEdit turns a reference image into a token V* with Custom Diffusion (Kumari et al. 2023): a new token is
added to the tokenizer, with a learned row in the text encoder's token-embedding table, and optionally the UNet's
cross-attention key/value projections (``attn2.to_k`` / ``attn2.to_v``) are fine-tuned. A :class:`Concept` holds
the result, independent of how the model runs (ONNX, torch, mock); a model applies it with
:meth:`DiffusionModel.with_concept <gaussedit.protocols.DiffusionModel.with_concept>`, which returns a new model
(so no text-embedding cache can serve a stale token).

Conventions:

* ``embedding``: (n, D) float32, the rows of the new token(s) (n = 1 for Custom Diffusion's one token);
* ``attention``: module path of a cross-attention projection in diffusers' naming
  (``"down_blocks.0.attentions.0.transformer_blocks.0.attn2.to_k"``) -> its full weight (out_features,
  in_features) as a torch ``nn.Linear`` holds it (Custom Diffusion stores fine-tuned weights, not deltas);
* ``base_model``: the fingerprint of the model it was learned on (:attr:`DiffusionModel.fingerprint`); "" when
  unknown (published files do not carry one).
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from typing import Any, Callable

import torch
from torch import Tensor

from gaussedit.errors import ConfigError

logger = logging.getLogger(__name__)

DEFAULT_TOKEN = "<v1>"


@dataclass
class Concept:
    """A learned concept token (see the module docstring).

    Attributes:
        token: the added token string ("<v1>"); one piece of the tokenizer, never split.
        embedding: (n, D) float32 embedding rows of the token.
        category: the category word it personalises ("horse"); the regulariser's prompt uses it instead.
        attention: cross-attention projection weights by module path, (out, in) each.
        base_model: fingerprint of the model it was learned on ("" = unknown).
        metadata: free-form strings (steps, seed, source file, ...).
    """

    token: str
    embedding: Tensor
    category: str = ""
    attention: dict[str, Tensor] = field(default_factory=dict)
    base_model: str = ""
    metadata: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.token or any(c.isspace() for c in self.token):
            raise ConfigError(f"concept token {self.token!r} must be one word without spaces, e.g. '<v1>'")
        emb = torch.as_tensor(self.embedding).detach().to(torch.float32)
        if emb.ndim == 1:
            emb = emb[None]
        if emb.ndim != 2 or emb.shape[0] < 1 or not torch.isfinite(emb).all():
            raise ConfigError(
                f"concept {self.token!r}: embedding has shape {tuple(emb.shape)}; expected finite (n, D) rows"
            )
        self.embedding = emb.contiguous()
        attention = {}
        for path, weight in self.attention.items():
            w = torch.as_tensor(weight).detach().to(torch.float32)
            if w.ndim != 2 or not torch.isfinite(w).all():
                raise ConfigError(
                    f"concept {self.token!r}: attention weight {path!r} has shape {tuple(w.shape)}; "
                    "expected a finite (out, in) matrix"
                )
            attention[str(path)] = w.contiguous()
        self.attention = dict(sorted(attention.items()))
        self.metadata = {str(k): str(v) for k, v in self.metadata.items()}

    @property
    def dim(self) -> int:
        """D, the text encoder's embedding width."""
        return int(self.embedding.shape[1])

    @property
    def fingerprint(self) -> str:
        """SHA-256 (hex, 16 characters) of the token, category, base model and every tensor's bytes."""
        h = hashlib.sha256()
        for text in (self.token, self.category, self.base_model):
            h.update(text.encode("utf-8") + b"\0")
        h.update(self.embedding.numpy().tobytes())
        for path, weight in self.attention.items():
            h.update(path.encode("utf-8") + b"\0" + weight.numpy().tobytes())
        return h.hexdigest()[:16]

    def check_base(self, model_fingerprint: str, model_name: str) -> None:
        """Refuse a concept learned on another model; warn when either side does not say which model it is."""
        if self.base_model and model_fingerprint and self.base_model != model_fingerprint:
            raise ConfigError(
                f"concept {self.token!r} was learned on model {self.base_model}, not on {model_name} "
                f"({model_fingerprint}); learn it again with this model (gaussedit concept learn)"
            )
        if not self.base_model:
            logger.warning(
                "concept %r does not say which model it was learned on; using it with %s", self.token, model_name
            )


@dataclass
class ConceptTrainingParts:
    """What a model offers :func:`gaussedit.concepts.learn_concept` (all torch, differentiable where it says).

    Attributes:
        tokenizer: a tokenizer that already knows ``token`` (a :class:`~gaussedit.models.tokenizer.ClipTokenizer`
            or any callable ``texts -> (B, L) int64 ids`` with ``token_to_id``).
        token_ids: the ids of the concept token's rows in the extended table, (n,) int64.
        base_table: (V, D) the text encoder's frozen token-embedding table (without the new rows).
        encode_text: ``(ids (B, L) int64, table (V + n, D)) -> conditioning``, differentiable w.r.t. ``table``.
        attention: the model's current cross-attention K/V weights by module path (frozen copies), {} when the
            model has none to fine-tune.
        predict_noise: ``(noisy, timesteps (B,) int64, conditioning, attention weights by path) -> ε``,
            differentiable w.r.t. the conditioning and the weights.
        encode_images: ``(B, 3, H, W) in [-1, 1] -> model input`` (latents or pixels), no gradient.
        resolution: (H, W) of the model's images.
        schedule: :class:`~gaussedit.samplers.NoiseSchedule` keyword arguments (num_train_timesteps included).
        init_rows: ``word -> (n, D)`` initial rows for the new token (the word's own embedding rows, averaged to n).
    """

    tokenizer: Any
    token_ids: Tensor
    base_table: Tensor
    encode_text: Callable[[Tensor, Tensor], Tensor]
    attention: dict[str, Tensor]
    predict_noise: Callable[[Tensor, Tensor, Tensor, dict[str, Tensor]], Tensor]
    encode_images: Callable[[Tensor], Tensor]
    resolution: tuple[int, int]
    schedule: dict[str, Any]
    init_rows: Callable[[str], Tensor]
