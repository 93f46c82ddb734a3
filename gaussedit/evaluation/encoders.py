"""Mock encoders for the evaluation metrics: known, deterministic functions of colour that stand in for CLIP and
DINOv2, so the metrics and ``gaussedit eval`` can be tested exactly and run without downloads.

Both implement :class:`gaussedit.protocols.Encoder` and are registered under the entry-point group
``gaussedit.encoders`` (``mock-clip``, ``mock-dino``). They take (B, H, W, 3) float images in [0, 1] and return
(B, D) float32 embeddings (computed in float64, then rounded to float32), without gradients. The formulas are
written out in each class docstring and in ``docs/evaluation.md``; a test can recompute them with numpy.

Real encoders (``clip-onnx``, ``dino-onnx``) are plugins; these exist so that the metric code, the CLI and the
reports are exercised end to end on a CPU.
"""

from __future__ import annotations

import hashlib
import logging
import math
from dataclasses import dataclass

import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.registry.spec import BuildContext, ComponentSpec

logger = logging.getLogger(__name__)

MOCK_CLIP_DIM = 6
"""Length of a ``mock-clip`` embedding: [mean RGB of the image, mean RGB of its object pixels]."""


def _check_images(images: Tensor, who: str) -> Tensor:
    """``images`` as a (B, H, W, 3) float64 CPU tensor; ValueError for another shape or a non-float dtype."""
    if not isinstance(images, Tensor) or images.ndim != 4 or images.shape[-1] != 3 or not images.is_floating_point():
        shape = tuple(images.shape) if isinstance(images, Tensor) else type(images).__name__
        raise ValueError(f"{who}: images must be a (B, H, W, 3) float tensor in [0, 1], got {shape}")
    if images.shape[1] < 1 or images.shape[2] < 1:
        raise ValueError(f"{who}: images have no pixels (shape {tuple(images.shape)})")
    return images.detach().to("cpu", torch.float64)


def _fingerprint(text: str) -> str:
    """First 16 hex digits of the SHA-256 of a mock's formula version and parameters."""
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def border_colour(images: Tensor) -> Tensor:
    """(B, 3) float64 per-channel median of each image's outermost pixel ring.

    The ring is every pixel in the first or last row or the first or last column (each pixel once; the whole
    image when H or W is 1 or 2). The median is numpy's: the mean of the two middle values for an even count
    (``torch.quantile(q=0.5)``, linear interpolation).

    Args:
        images: (B, H, W, 3) float images.
    """
    x = images.detach().to(torch.float64)
    _, h, w, _ = x.shape
    ring = torch.zeros(h, w, dtype=torch.bool)
    ring[0, :] = ring[-1, :] = True
    ring[:, 0] = ring[:, -1] = True
    pixels = x[:, ring]  # (B, P, 3)
    return torch.quantile(pixels, 0.5, dim=1)


@dataclass
class MockClipConfig:
    """Parameters of ``mock-clip``.

    Attributes:
        object_threshold: a pixel belongs to the object when one of its channels differs from the border colour
            by more than this (in [0, 1)).
    """

    object_threshold: float = 0.05


class MockClipEncoder:
    """A text-image mock of CLIP: images and prompts embed as colours, D = 6.

    **Images** (B, H, W, 3) in [0, 1] -> (B, 6) float32. For each image x with pixels x_p (p over all H·W pixels):

    * m = mean_p x_p, the image's mean RGB;
    * b = the border colour: per-channel median over the outermost pixel ring (:func:`border_colour`);
    * M = {p : max_c |x_pc − b_c| > τ}, the "object" pixels (τ = ``object_threshold``, default 0.05);
    * o = mean_{p ∈ M} x_p, or o = m when M is empty;
    * E_I(x) = [m_r, m_g, m_b, o_r, o_g, o_b].

    **Texts** -> (B, 6) float32: c = :func:`gaussedit.guidance.mock_vocab.parse_prompt` ``(text).rgb``, the RGB of
    the first colour word of the mock vocabulary (``"a red cube"`` -> (1, 0, 0)); a prompt naming no colour gets
    the vocabulary's default light grey (0.8, 0.8, 0.8), with a warning; the blank prompt gets (0, 0, 0).
    E_T(text) = [c_r, c_g, c_b, c_r, c_g, c_b].

    So a uniform image of colour c embeds exactly as a prompt naming c, and "a red sphere" lies close to renders
    of a red object. Embeddings are not normalised (the metrics do that). An all-black image and the blank prompt
    embed as the zero vector.
    """

    has_text = True

    def __init__(self, config: MockClipConfig | None = None) -> None:
        self.config = config if config is not None else MockClipConfig()
        t = float(self.config.object_threshold)
        if not (math.isfinite(t) and 0.0 <= t < 1.0):
            raise ConfigError(f"mock-clip object_threshold is {t}; expected a number in [0, 1)")
        self.name = "mock-clip"
        self.fingerprint = _fingerprint(f"mock-clip/1:object_threshold={t!r}")
        self._warned: set[str] = set()

    def embed_images(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) float in [0, 1] -> (B, 6) float32 [mean RGB, object mean RGB] (see the class docstring)."""
        x = _check_images(images, self.name)
        with torch.no_grad():
            mean = x.mean(dim=(1, 2))  # (B, 3)
            border = border_colour(x)  # (B, 3)
            mask = (x - border[:, None, None, :]).abs().amax(dim=-1) > float(self.config.object_threshold)
            count = mask.sum(dim=(1, 2))  # (B,)
            total = (x * mask[..., None]).sum(dim=(1, 2))
            obj = torch.where(count[:, None] > 0, total / count.clamp_min(1)[:, None].to(x.dtype), mean)
            return torch.cat([mean, obj], dim=1).to(torch.float32)

    def embed_texts(self, texts: list[str]) -> Tensor:
        """B prompts -> (B, 6) float32 [c, c] with c the prompt's mock-vocabulary colour (see the class docstring)."""
        from gaussedit.guidance.mock_vocab import parse_prompt

        rows = []
        for text in texts:
            parsed = parse_prompt(text)
            if parsed.conditional and parsed.colour is None and text not in self._warned:
                self._warned.add(text)
                logger.warning(
                    "mock-clip: prompt %r names no colour of the mock vocabulary; embedding it as %s "
                    "(see docs/mock-denoisers.md for the colour words)", text, parsed.rgb,
                )  # fmt: skip
            rows.append([*parsed.rgb, *parsed.rgb])
        return torch.tensor(rows, dtype=torch.float32).reshape(len(texts), MOCK_CLIP_DIM)


@dataclass
class MockDinoConfig:
    """Parameters of ``mock-dino``.

    Attributes:
        grid: the image is cut into ``grid`` x ``grid`` cells (at least 1); D = 3 · grid².
    """

    grid: int = 2


class MockDinoEncoder:
    """An image-only mock of DINOv2: the mean colour of each cell of a g x g grid, D = 3 g² (g = ``grid``, 2).

    **Images** (B, H, W, 3) in [0, 1] -> (B, 3 g²) float32. Rows are cut at r_i = floor(i · H / g) and columns at
    c_j = floor(j · W / g), i, j = 0..g; cell (i, j) holds rows [r_i, r_{i+1}) and columns [c_j, c_{j+1}).
    E(x) = concat over cells in row-major order (i, then j) of mean_{p ∈ cell(i, j)} x_p, i.e. for g = 2:
    [top-left RGB, top-right RGB, bottom-left RGB, bottom-right RGB]. It thus sees colour and where the colour
    is. Images need H >= g and W >= g. An all-black image embeds as the zero vector.

    ``has_text`` is False; :meth:`embed_texts` raises :class:`~gaussedit.errors.ConfigError`.
    """

    has_text = False

    def __init__(self, config: MockDinoConfig | None = None) -> None:
        self.config = config if config is not None else MockDinoConfig()
        g = self.config.grid
        if isinstance(g, bool) or not isinstance(g, int) or g < 1:
            raise ConfigError(f"mock-dino grid is {g!r}; expected an integer >= 1")
        self.name = "mock-dino"
        self.fingerprint = _fingerprint(f"mock-dino/1:grid={g}")

    def embed_images(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) float in [0, 1] -> (B, 3 g²) float32 grid-cell mean colours (see the class docstring)."""
        x = _check_images(images, self.name)
        g = int(self.config.grid)
        _, h, w, _ = x.shape
        if h < g or w < g:
            raise ConfigError(f"{self.name}: an image of {w}x{h} pixels is smaller than its {g}x{g} grid; use a larger "
                              "image or a smaller grid")
        rows = [i * h // g for i in range(g + 1)]
        cols = [j * w // g for j in range(g + 1)]
        with torch.no_grad():
            cells = [
                x[:, rows[i] : rows[i + 1], cols[j] : cols[j + 1]].mean(dim=(1, 2)) for i in range(g) for j in range(g)
            ]
            return torch.cat(cells, dim=1).to(torch.float32)

    def embed_texts(self, texts: list[str]) -> Tensor:
        """Always raises: mock-dino embeds images only."""
        raise ConfigError(f"{self.name} is an image-only encoder (has_text = False) and cannot embed texts")


def _build_clip(config: MockClipConfig, context: BuildContext) -> MockClipEncoder:
    return MockClipEncoder(config)


def _build_dino(config: MockDinoConfig, context: BuildContext) -> MockDinoEncoder:
    return MockDinoEncoder(config)


MOCK_CLIP_SPEC = ComponentSpec(
    kind="encoder",
    description="mock CLIP for tests: images -> [mean RGB, object-pixel mean RGB], texts -> the prompt's colour",
    config=MockClipConfig,
    build=_build_clip,
)

MOCK_DINO_SPEC = ComponentSpec(
    kind="encoder",
    description="mock DINO for tests (image-only): mean RGB of each cell of a grid x grid split of the image",
    config=MockDinoConfig,
    build=_build_dino,
)
