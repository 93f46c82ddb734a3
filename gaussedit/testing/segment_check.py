"""The conformance check of segmenters (:class:`~gaussedit.segment.protocol.Segmenter`, ``gaussedit.segmenters``)."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from gaussedit.contracts import check_segment_mask
from gaussedit.registry import ComponentSpec, Registry
from gaussedit.segment.protocol import SegmentPrompt
from gaussedit.testing.checker import ConformanceReport, _build, _check_config, _check_rebuilt, _check_same, _resolve

logger = logging.getLogger(__name__)


def two_shapes_view(height: int = 48, width: int = 64) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """A view the kit segments: a red disc (left, nearer) and a blue square (right, farther) on white.

    Returns:
        image (H, W, 3) float32 in [0, 1], depth (H, W) float32 (0 on the background), alpha (H, W) float32, and
        the disc's and the square's (H, W) bool masks.
    """
    ys, xs = torch.meshgrid(torch.arange(height) + 0.5, torch.arange(width) + 0.5, indexing="ij")
    disc = (xs - width * 0.3) ** 2 + (ys - height * 0.5) ** 2 <= (min(height, width) * 0.25) ** 2
    square = ((xs - width * 0.75).abs() <= width * 0.12) & ((ys - height * 0.5).abs() <= height * 0.2)
    image = torch.ones(height, width, 3)
    image[disc] = torch.tensor([0.85, 0.15, 0.1])
    image[square] = torch.tensor([0.1, 0.2, 0.85])
    depth = torch.where(disc, 2.0, torch.where(square, 3.0, 0.0))
    alpha = (disc | square).float()
    return image, depth, alpha, disc, square


def check_segmenter(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
    semantic: bool = False,
) -> ConformanceReport:
    """Check a ``gaussedit.segmenters`` component: ``name``/``fingerprint`` strings; for a click, a box alone and a
    click with a negative point, on :func:`two_shapes_view` with and without depth and alpha and at another size,
    an (H, W) float mask in [0, 1] without gradient (:func:`~gaussedit.contracts.check_segment_mask`); inputs
    untouched; determinism; the global RNG untouched. With ``semantic`` (for a segmenter whose weights know
    shapes: the built-in one, a real SAM; not a random-weight export) also: the clicked disc is masked (>= 0.9 of
    it) and the square is not (<= 0.1 of it). Arguments as :func:`~gaussedit.testing.check_model`.
    """
    c, t = _resolve(None, "segmenter", spec_or_name, params, registry, name, "check_segmenter")
    config = _check_config(c, t)
    segmenter = _build(c, t, config)
    with c.check("segmenter-attributes"):
        for attr in ("name", "fingerprint"):
            if not isinstance(getattr(segmenter, attr, None), str):
                c.fail("segmenter-attributes", f"attribute {attr!r} is {getattr(segmenter, attr, None)!r}; give a str")
        if not callable(getattr(segmenter, "segment", None)):
            c.fail("segmenter-attributes", f"build returned a {type(segmenter).__name__} without segment(); "
                                           "implement gaussedit.segment.Segmenter")  # fmt: skip
    who = str(getattr(segmenter, "name", t.label) or t.label)
    image, depth, alpha, disc, square = two_shapes_view()
    h, w = disc.shape
    click = SegmentPrompt(torch.tensor([[w * 0.3, h * 0.5]]), torch.tensor([True]))
    prompts = {
        "a click": click,
        "a box alone": SegmentPrompt(torch.zeros(0, 2), torch.zeros(0, dtype=torch.bool),
                                     torch.tensor([w * 0.05, h * 0.2, w * 0.55, h * 0.8])),  # fmt: skip
        "a click and a negative point": SegmentPrompt(torch.tensor([[w * 0.3, h * 0.5], [w * 0.75, h * 0.5]]),
                                                      torch.tensor([True, False])),  # fmt: skip
    }
    originals = [x.clone() for x in (image, depth, alpha)]

    def call(s: Any, prompt: SegmentPrompt = click, **extra: Tensor) -> Tensor:
        return s.segment(image, prompt, **({"depth": depth, "alpha": alpha} if not extra else extra))

    masks: dict[str, Tensor] = {}
    raw: dict[str, Tensor] = {}
    for label, prompt in prompts.items():
        with c.check("segment", f"segmenting {label} on a {w}x{h} view"):
            with c.global_rng("call-leaves-global-rng", "segment"):
                out = raw[label] = call(segmenter, prompt)
            masks[label] = c.holds(check_segment_mask, out, (h, w), f"{who} ({label})")
    with c.check("segment-optional-inputs", "segmenting without depth and alpha"):
        out = segmenter.segment(image, click)
        c.holds(check_segment_mask, out, (h, w), f"{who} (without depth and alpha)")
    with c.check("segment-any-size", "segmenting a 40x30 view"):
        small = two_shapes_view(30, 40)[0]
        out = segmenter.segment(small, SegmentPrompt(torch.tensor([[12.0, 15.0]]), torch.tensor([True])))
        c.holds(check_segment_mask, out, (30, 40), f"{who} (a 40x30 view)")
    if not all(torch.equal(a, b) for a, b in zip((image, depth, alpha), originals)):
        c.fail("segment-inputs", "segment modified its inputs in place; work on a copy")
    c.passed("segment-inputs")
    _check_same(c, "call-deterministic", raw["a click"], call(segmenter), "segmenting twice")
    _check_rebuilt(c, t, config, raw["a click"], call, "building twice and segmenting")
    if semantic:
        for label, mask in masks.items():
            on, off = float((mask[disc] > 0.5).float().mean()), float((mask[square] > 0.5).float().mean())
            if on < 0.9 or off > 0.1:
                c.fail("segment-semantic", f"for {label} on the disc the mask holds {on:.0%} of the disc and "
                                           f"{off:.0%} of the square; expected >= 90% and <= 10%")  # fmt: skip
        c.passed("segment-semantic")
    logger.info("%s", c.report)
    return c.report


__all__ = ["check_segmenter", "two_shapes_view"]
