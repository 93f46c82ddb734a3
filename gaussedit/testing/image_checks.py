"""Conformance checks of refiners, image/text encoders and concepts (:mod:`gaussedit.testing.conformance` lists every check)."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from gaussedit.contracts import check_refined_images
from gaussedit.registry import ComponentSpec, Registry
from gaussedit.testing.checker import (
    ConformanceReport,
    _build,
    _check_config,
    _check_rebuilt,
    _check_same,
    _check_tensor,
    _gen,
    _resolve,
    _shape,
)
from gaussedit.testing.fixtures import (
    DEFAULT_PROMPT,
    TINY_RESOLUTION,
    make_cameras,
    random_images,
    scene_context,
)

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------- refiner
def check_refiner(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.refiners`` component (:class:`~gaussedit.protocols.Refiner`): (B, H, W, 3) images in
    [0, 1], same dtype, no gradient, finite; inputs untouched; seeded determinism; the global RNG untouched.
    Arguments as :func:`check_model`.
    """
    from gaussedit.protocols import Prompt

    c, t = _resolve(None, "refiner", spec_or_name, params, registry, name, "check_refiner")
    config = _check_config(c, t)
    refiner = _build(c, t, config)
    if not callable(getattr(refiner, "refine", None)):
        c.fail("refiner-type", f"build returned a {type(refiner).__name__} without refine(); implement "
                               "gaussedit.protocols.Refiner")  # fmt: skip
    c.passed("refiner-type")
    frames = int(getattr(refiner, "frames", 1) or 1)
    batch = max(2, frames)
    images = random_images(batch, TINY_RESOLUTION, seed=2)
    original = images.clone()
    cameras = make_cameras(batch, TINY_RESOLUTION)

    def call(r: Any) -> Tensor:
        return r.refine(images, Prompt(DEFAULT_PROMPT), cameras, strength=0.5, generator=_gen(3),
                        context=scene_context(batch, size=TINY_RESOLUTION))  # fmt: skip

    with c.check("refine", f"refining {batch} images of {TINY_RESOLUTION} px at strength 0.5"):
        with c.global_rng("call-leaves-global-rng", "refine"):
            out = call(refiner)
        _check_tensor(c, "refine", out, "the refined images", tuple(images.shape),
                      fix="return (B, H, W, 3) images of the input's size")  # fmt: skip
        c.holds(check_refined_images, out, images)
    if not torch.equal(images, original):
        c.fail("refine-inputs", "refine modified the input images in place; work on a copy")
    c.passed("refine-inputs")
    _check_same(c, "call-deterministic", out, call(refiner), "refining twice with equally seeded generators")
    _check_rebuilt(c, t, config, out, call, "building twice and refining")
    logger.info("%s", c.report)
    return c.report


# ---------------------------------------------------------------------------------------------- encoder
def check_encoder(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.encoders`` component (:class:`~gaussedit.protocols.Encoder`): ``name``/``fingerprint``
    strings and a ``has_text`` bool; (B, D) float32 finite image embeddings without gradient, for any image size;
    text embeddings in the same D (the empty text included), or ``embed_texts`` raising when ``has_text`` is False;
    inputs untouched; determinism; the global RNG untouched. Arguments as :func:`check_model`.
    """
    c, t = _resolve(None, "encoder", spec_or_name, params, registry, name, "check_encoder")
    config = _check_config(c, t)
    encoder = _build(c, t, config)
    with c.check("encoder-attributes"):
        for attr, tp in (("name", str), ("fingerprint", str), ("has_text", bool)):
            if not isinstance(getattr(encoder, attr, None), tp):
                c.fail("encoder-attributes", f"attribute {attr!r} is {getattr(encoder, attr, None)!r}; give a "
                                             f"{tp.__name__}")  # fmt: skip
    images = random_images(2, 40, seed=2).requires_grad_(True)
    other = random_images(3, 24, seed=4)
    original = images.detach().clone()

    def embed(e: Any) -> Tensor:
        return e.embed_images(images)

    with c.check("embed-images", "embedding (2, 40, 40, 3) images"):
        with c.global_rng("call-leaves-global-rng", "embed_images"):
            emb = embed(encoder)
        _check_tensor(c, "embed-images", emb, "embed_images(images)")
        if emb.ndim != 2 or emb.shape[0] != 2 or emb.dtype != torch.float32:
            c.fail("embed-images", f"embed_images returned {emb.dtype} {_shape(emb)}; return (B, D) float32")
        if emb.requires_grad:
            c.fail("embed-images", "embeddings carry a gradient; embed under torch.no_grad()")
        emb_other = encoder.embed_images(other)
        if tuple(emb_other.shape) != (3, emb.shape[1]):
            c.fail("embed-images", f"images of another size gave {_shape(emb_other)}; resize inside the encoder so "
                                   f"any (B, H, W, 3) gives (B, {emb.shape[1]})")  # fmt: skip
    if not torch.equal(images.detach(), original):
        c.fail("embed-inputs", "embed_images modified its input in place; work on a copy")
    c.passed("embed-inputs")
    texts = [DEFAULT_PROMPT, ""]
    if encoder.has_text:
        with c.check("embed-texts", "embedding ['a red sphere', '']"):
            tx = encoder.embed_texts(list(texts))
            _check_tensor(c, "embed-texts", tx, "embed_texts(texts)", (2, emb.shape[1]),
                          fix="return (B, D) float32 in the image embedding space")  # fmt: skip
            if tx.dtype != torch.float32 or tx.requires_grad:
                c.fail("embed-texts", f"text embeddings are {tx.dtype} (requires_grad={tx.requires_grad}); return "
                                      "float32 without gradient")  # fmt: skip
    else:
        try:
            encoder.embed_texts(list(texts))
        except Exception:  # noqa: BLE001 - any refusal will do
            c.passed("embed-texts-refused")
        else:
            c.fail("embed-texts-refused", "has_text is False but embed_texts returned; raise (ConfigError) instead")
    _check_same(c, "call-deterministic", emb, embed(encoder), "embedding the same images twice")
    _check_rebuilt(c, t, config, emb, embed, "building twice and embedding")
    logger.info("%s", c.report)
    return c.report


# ---------------------------------------------------------------------------------------------- concept
def check_concept(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.concepts`` component: it builds a :class:`~gaussedit.concepts.concept.Concept` with a
    one-word token and finite float32 (n, D) embedding rows; building twice gives the same bytes; the build leaves
    the global RNG alone. Arguments as :func:`check_model` (``params`` usually ``{"path": ...}``).
    """
    from gaussedit.concepts.concept import Concept

    c, t = _resolve(None, "concept", spec_or_name, params, registry, name, "check_concept")
    config = _check_config(c, t)
    concept = _build(c, t, config)
    with c.check("concept"):
        if not isinstance(concept, Concept):
            c.fail("concept", f"build returned a {type(concept).__name__}; return gaussedit.concepts.Concept")
        if not concept.token or any(ch.isspace() for ch in concept.token):
            c.fail("concept", f"token {concept.token!r} must be one word without spaces")
        emb = _check_tensor(c, "concept", concept.embedding, "the embedding")
        if emb.ndim != 2 or emb.dtype != torch.float32:
            c.fail("concept", f"embedding is {emb.dtype} {_shape(emb)}; give (n, D) float32 rows")
        for path, weight in concept.attention.items():
            _check_tensor(c, "concept", weight, f"attention weight {path!r}")
    again = _build(c, t, config, "build-twice")

    def parts(x: Any) -> tuple[Any, ...]:
        return (x.token, x.embedding, dict(x.attention), x.category, x.base_model)

    _check_same(c, "build-deterministic", parts(concept), parts(again), "building the concept twice")
    logger.info("%s", c.report)
    return c.report
