"""The paper's edit metrics: CLIP directional similarity and DINO similarity, per view and averaged.

All arithmetic is float64 on the CPU, whatever the encoder returns. Notation: ``n(v) = v / |v|`` is the L2
normalisation (a zero vector stays zero); V is the number of views; E_I, E_T are an encoder's image and text
embeddings. See ``docs/evaluation.md`` for how these relate to the figures the GaussEdit paper prints.

A figure that is undefined for a view (a zero direction, a zero embedding) is reported as ``None`` with a flag
saying why, and left out of the mean; the mean is ``None`` when no view is defined. Nothing here returns NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from gaussedit.protocols import Encoder

ZERO_EPS = 1e-12
"""A difference vector (or embedding) whose L2 norm is at most this counts as zero (float64)."""

DIRECTIONAL_FORMULA = "cos(n(E_I(edited)) - n(E_I(original)), n(E_T(prompt_edit)) - n(E_T(prompt_original)))"
DINO_FORMULA = "(cos(E(edited), E(reference)) + 1) / 2"


def l2_normalize(x: Tensor, eps: float = ZERO_EPS) -> Tensor:
    """Rows of ``x`` (..., D) divided by their L2 norm, in float64; rows with norm <= ``eps`` become zero."""
    x = x.detach().to("cpu", torch.float64)
    norm = x.norm(dim=-1, keepdim=True)
    return torch.where(norm > eps, x / norm.clamp_min(eps), torch.zeros_like(x))


def _rows(x: Tensor, what: str) -> Tensor:
    """(D,) or (B, D) -> (B, D) float64."""
    if not isinstance(x, Tensor) or x.ndim not in (1, 2):
        raise ValueError(f"{what} must be a (D,) or (B, D) tensor, got {getattr(x, 'shape', type(x).__name__)}")
    return x.detach().to("cpu", torch.float64).reshape(-1, x.shape[-1])


def _mean(values: list[float | None]) -> float | None:
    defined = [v for v in values if v is not None]
    return float(sum(defined) / len(defined)) if defined else None


def _x100(value: float | None) -> float | None:
    return None if value is None else 100.0 * value


@dataclass(frozen=True)
class DirectionalSimilarity:
    """CLIP directional similarity of V views.

    Attributes:
        per_view: (V,) cosine in [-1, 1] per view, or None where it is undefined (a zero image or text direction).
        mean: mean of the defined per-view values, or None when none is defined.
        zero_image_delta_views: indices of the views whose image direction is zero (the edited render embeds like
            the original one, e.g. a scene compared with itself).
        zero_text_delta: the two prompts embed alike (zero text direction): every view is undefined.
    """

    per_view: list[float | None]
    mean: float | None
    zero_image_delta_views: list[int] = field(default_factory=list)
    zero_text_delta: bool = False

    @property
    def zero_image_delta(self) -> bool:
        """True when at least one view's image direction is zero (its value is None)."""
        return bool(self.zero_image_delta_views)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready figures: cosines and the same ×100 (the paper's scale), counts, flags and the formula."""
        return {
            "formula": DIRECTIONAL_FORMULA,
            "per_view": list(self.per_view),
            "per_view_x100": [_x100(v) for v in self.per_view],
            "mean": self.mean,
            "mean_x100": _x100(self.mean),
            "views": len(self.per_view),
            "defined_views": sum(v is not None for v in self.per_view),
            "zero_image_delta": self.zero_image_delta,
            "zero_image_delta_views": list(self.zero_image_delta_views),
            "zero_text_delta": self.zero_text_delta,
        }


@dataclass(frozen=True)
class DinoSimilarity:
    """DINO similarity of V views.

    Attributes:
        per_view: (V,) value in [0, 1] per view, or None where an embedding is zero (cosine undefined).
        mean: mean of the defined per-view values, or None when none is defined.
        zero_embedding_views: indices of the views with a zero edited or reference embedding.
        reference: "per-view" (one reference image per view) or "broadcast" (one image for every view).
    """

    per_view: list[float | None]
    mean: float | None
    zero_embedding_views: list[int] = field(default_factory=list)
    reference: str = "per-view"

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready figures (values in [0, 1] and ×100), counts, flags and the formula."""
        return {
            "formula": DINO_FORMULA,
            "per_view": list(self.per_view),
            "per_view_x100": [_x100(v) for v in self.per_view],
            "mean": self.mean,
            "mean_x100": _x100(self.mean),
            "views": len(self.per_view),
            "defined_views": sum(v is not None for v in self.per_view),
            "zero_embedding_views": list(self.zero_embedding_views),
            "reference": self.reference,
        }


def cosine_rows(a: Tensor, b: Tensor, eps: float = ZERO_EPS) -> tuple[Tensor, Tensor]:
    """Row-wise cosine of (B, D) ``a`` and (B, D) ``b``.

    Returns:
        cos (B,) float64 ``n(a) · n(b)`` clamped to [-1, 1], exactly 1.0 where the rows are bit-identical, and 0
        where undefined; defined (B,) bool, False where either row has norm <= ``eps``.
    """
    a64, b64 = a.detach().to("cpu", torch.float64), b.detach().to("cpu", torch.float64)
    defined = (a64.norm(dim=-1) > eps) & (b64.norm(dim=-1) > eps)
    cos = (l2_normalize(a64, eps) * l2_normalize(b64, eps)).sum(dim=-1).clamp(-1.0, 1.0)
    cos = torch.where((a64 == b64).all(dim=-1) & defined, torch.ones_like(cos), cos)
    return torch.where(defined, cos, torch.zeros_like(cos)), defined


def directional_similarity(
    orig_image_emb: Tensor, edited_image_emb: Tensor, orig_text_emb: Tensor, edit_text_emb: Tensor
) -> DirectionalSimilarity:
    """CLIP directional similarity from embeddings (Gal et al. 2022; as in Instruct-NeRF2NeRF).

    Per view v: ΔI_v = n(E_I(edited_v)) − n(E_I(original_v)), ΔT = n(E_T(prompt_edit)) − n(E_T(prompt_original)),
    and ``s_v = cos(ΔI_v, ΔT) = n(ΔI_v) · n(ΔT)``; the mean is over the views where s_v is defined. s_v is
    undefined (None) when |ΔI_v| <= :data:`ZERO_EPS` (zero image delta) or |ΔT| <= ZERO_EPS (zero text delta).

    Args:
        orig_image_emb, edited_image_emb: (V, D) image embeddings of the original and edited renders of V views.
        orig_text_emb, edit_text_emb: (D,) or (1, D) text embeddings of the original and the edit prompt.
    """
    e_o, e_e = _rows(orig_image_emb, "orig_image_emb"), _rows(edited_image_emb, "edited_image_emb")
    t_o, t_e = _rows(orig_text_emb, "orig_text_emb"), _rows(edit_text_emb, "edit_text_emb")
    if e_o.shape != e_e.shape:
        raise ValueError(f"image embeddings differ in shape: {tuple(e_o.shape)} vs {tuple(e_e.shape)}")
    if t_o.shape != (1, e_o.shape[1]) or t_e.shape != t_o.shape:
        raise ValueError(f"text embeddings must be one (D,) row each with D = {e_o.shape[1]}, got "
                         f"{tuple(t_o.shape)} and {tuple(t_e.shape)}")  # fmt: skip
    d_image = l2_normalize(e_e) - l2_normalize(e_o)  # (V, D)
    d_text = (l2_normalize(t_e) - l2_normalize(t_o)).expand_as(d_image)
    zero_text = bool(d_text[0].norm() <= ZERO_EPS)
    zero_image = d_image.norm(dim=-1) <= ZERO_EPS
    cos, defined = cosine_rows(d_image, d_text)
    per_view = [float(c) if ok else None for c, ok in zip(cos.tolist(), defined.tolist())]
    return DirectionalSimilarity(
        per_view=per_view,
        mean=_mean(per_view),
        zero_image_delta_views=[i for i, z in enumerate(zero_image.tolist()) if z],
        zero_text_delta=zero_text,
    )


def clip_directional_similarity(
    orig_images: Tensor,
    edited_images: Tensor,
    orig_text_emb: Tensor,
    edit_text_emb: Tensor,
    encoder: Encoder,
) -> DirectionalSimilarity:
    """CLIP directional similarity of V views: :func:`directional_similarity` of the encoder's image embeddings.

    s_v = cos(n(E_I(edited_v)) − n(E_I(original_v)), n(E_T(prompt_edit)) − n(E_T(prompt_original))), mean over
    the defined views; a zero image delta (e.g. a scene against itself) gives None and the flag, never NaN.

    Args:
        orig_images, edited_images: (V, H, W, 3) float renders in [0, 1] of the original and edited scene from the
            same V cameras.
        orig_text_emb, edit_text_emb: (D,) or (1, D) ``encoder.embed_texts`` rows of the two prompts.
        encoder: a CLIP-like :class:`~gaussedit.protocols.Encoder` (its image space matches the text rows').
    """
    if orig_images.shape[0] != edited_images.shape[0]:
        raise ValueError(f"{orig_images.shape[0]} original but {edited_images.shape[0]} edited views")
    return directional_similarity(
        encoder.embed_images(orig_images), encoder.embed_images(edited_images), orig_text_emb, edit_text_emb
    )


def embedding_similarity(edited_emb: Tensor, reference_emb: Tensor) -> DinoSimilarity:
    """DINO similarity from embeddings: ``(cos(E(edited_v), E(ref_v)) + 1) / 2`` per view, averaged.

    Args:
        edited_emb: (V, D) embeddings of the edited renders.
        reference_emb: (V, D) per-view references, or (1, D) / (D,) one reference broadcast to every view.

    A view with a zero embedding (norm <= :data:`ZERO_EPS`) is None and left out of the mean; bit-identical
    embeddings give exactly 1.0.
    """
    e = _rows(edited_emb, "edited_emb")
    r = _rows(reference_emb, "reference_emb")
    if r.shape[1] != e.shape[1] or r.shape[0] not in (1, e.shape[0]):
        raise ValueError(f"reference embeddings {tuple(r.shape)} do not match edited {tuple(e.shape)}")
    mode = "broadcast" if r.shape[0] == 1 and e.shape[0] != 1 else "per-view"
    cos, defined = cosine_rows(e, r.expand_as(e))
    per_view = [(c + 1.0) / 2.0 if ok else None for c, ok in zip(cos.tolist(), defined.tolist())]
    return DinoSimilarity(
        per_view=per_view,
        mean=_mean(per_view),
        zero_embedding_views=[i for i, ok in enumerate(defined.tolist()) if not ok],
        reference=mode,
    )


def dino_similarity(edited_images: Tensor, reference_images: Tensor, encoder: Encoder) -> DinoSimilarity:
    """DINO similarity of V views: ``d_v = (cos(E(edited_v), E(reference_v)) + 1) / 2`` in [0, 1], averaged.

    Background: the renders are the object (or scene) on a plain background (``gaussedit eval`` renders on white);
    a reference photo should be on the same background, as the encoder sees every pixel.

    Args:
        edited_images: (V, H, W, 3) float renders in [0, 1] of the edited scene.
        reference_images: (V, H', W', 3) one reference per view (e.g. the original scene's renders), or
            (1, H', W', 3) one reference image for every view; H', W' may differ from H, W (the encoder resizes).
        encoder: any image :class:`~gaussedit.protocols.Encoder` (DINOv2-like).
    """
    if reference_images.shape[0] not in (1, edited_images.shape[0]):
        raise ValueError(f"{reference_images.shape[0]} reference images for {edited_images.shape[0]} views; "
                         "pass one, or one per view")  # fmt: skip
    return embedding_similarity(encoder.embed_images(edited_images), encoder.embed_images(reference_images))
