"""The ``color-prior`` guidance: a simple, non-SDS term that pulls the object's pixels towards one colour.

For renders x (B, H, W, 3) and a background b (``context["background_images"]`` (B, H, W, 3) when the step has
one, else ``context["background_color"]`` (3,); with neither every pixel counts), each pixel gets an object
weight

    w = clamp(||x − b||₂ / softness, 0, 1)          (detached: the prior never rewards looking like background)

and the loss is the w-weighted mean squared distance to the colour c:

    loss_color = loss_weight · Σ w ||x − c||² / max(Σ w, 1)

It is differentiable in x (a gradient of 2 w (x − c) / Σ w per pixel), draws nothing from the generator and
ignores the cameras (``multiview = False``). It also returns ``mean_r``, ``mean_g``, ``mean_b``: the w-weighted
mean colour of the object pixels, and ``coverage``: the mean of w (the object's share of the image).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError
from gaussedit.protocols import Prompt
from gaussedit.registry.spec import BuildContext, ComponentSpec

logger = logging.getLogger(__name__)


@dataclass
class ColorPriorConfig:
    """Parameters of the ``color-prior`` guidance.

    Attributes:
        color: the target RGB in [0, 1].
        softness: RGB distance from the background at which a pixel counts fully as object (smaller distances
            count proportionally).
        loss_weight: factor on ``loss_color``.
    """

    color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    softness: float = 0.1
    loss_weight: float = 1.0

    def __post_init__(self) -> None:
        if not all(0.0 <= c <= 1.0 for c in self.color):
            raise ConfigError(f"color is {list(self.color)}; use RGB values in [0, 1]")
        if not (self.softness > 0 and math.isfinite(self.softness)):
            raise ConfigError(f"softness is {self.softness}; it must be a positive RGB distance, e.g. 0.1")
        if not math.isfinite(self.loss_weight):
            raise ConfigError(f"loss_weight is {self.loss_weight}; it must be a finite number")


def object_weights(images: Tensor, context: dict[str, Any] | None, softness: float) -> Tensor:
    """(B, H, W, 1) detached object weights w in [0, 1] of the renders (see the module docstring).

    Shape:
        images: (B, H, W, 3) -> (B, H, W, 1).
    """
    context = context or {}
    background = context.get("background_images")
    if background is None:
        background = context.get("background_color")
    if not isinstance(background, Tensor):
        return torch.ones_like(images[..., :1])
    background = background.to(images.device, images.dtype)
    if background.ndim == 1:
        background = background.view(1, 1, 1, -1)
    with torch.no_grad():
        distance = (images.detach() - background).norm(dim=-1, keepdim=True)
        return (distance / softness).clamp(0.0, 1.0)


class ColorPrior:
    """``color-prior`` (implements :class:`gaussedit.protocols.Guidance`): see the module docstring.

    Args:
        config: the colour, softness and loss weight.
    """

    multiview = False
    frames = 1
    context_keys = ("background_images",)

    def __init__(self, config: ColorPriorConfig | None = None) -> None:
        self.config = config or ColorPriorConfig()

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
        """``{"loss_color", "mean_r", "mean_g", "mean_b", "coverage"}`` scalars."""
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ValueError(f"images have shape {tuple(images.shape)}; expected (B, H, W, 3)")
        w = object_weights(images, context, self.config.softness)
        total = w.sum().clamp_min(1.0)
        color = torch.tensor(self.config.color, device=images.device, dtype=images.dtype)
        loss = (w * (images - color).pow(2).sum(dim=-1, keepdim=True)).sum() / total
        with torch.no_grad():
            mean = (w * images.detach()).flatten(0, 2).sum(dim=0) / total
        return {
            "loss_color": self.config.loss_weight * loss,
            "mean_r": mean[0],
            "mean_g": mean[1],
            "mean_b": mean[2],
            "coverage": w.mean(),
        }


def _build(config: ColorPriorConfig, context: BuildContext) -> ColorPrior:
    return ColorPrior(config)


SPEC = ComponentSpec(
    kind="guidance",
    description="Colour prior: pulls the object's pixels (those unlike the background) towards one RGB colour",
    config=ColorPriorConfig,
    build=_build,
)
