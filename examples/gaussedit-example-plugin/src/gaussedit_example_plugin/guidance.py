"""``example-brightness``: a guidance term that is not SDS: it pulls the renders' mean brightness to a target.

A guidance plugin implements :class:`gaussedit.protocols.Guidance` (a ``multiview`` attribute and a
``__call__`` returning scalar tensors, ``loss_*`` ones optimised) and exports one
:class:`gaussedit.registry.ComponentSpec` named ``SPEC`` under the ``gaussedit.guidance`` entry-point group. It
can run alone (``[guidance] name = "example-brightness"``) or as one term of the core ``compose`` guidance::

    [[guidance.terms]]
    name = "example-brightness"
    weight = 0.5
    target = 0.8
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.registry import BuildContext, ComponentSpec


@dataclass
class BrightnessConfig:
    """Parameters of ``example-brightness``.

    Attributes:
        target: the mean brightness in [0, 1] the renders should have (brightness = mean of R, G and B).
        loss_weight: factor on ``loss_brightness``.
    """

    target: float = 0.5
    loss_weight: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.target <= 1.0:
            raise ConfigError(f"target is {self.target}; use a brightness in [0, 1]")


class BrightnessGuidance:
    """``loss_brightness = loss_weight · (mean(images) − target)²``; logs ``brightness`` (the mean itself).

    It uses neither the prompt, the cameras nor the generator (so it changes no other term's random draws).
    """

    multiview = False

    def __init__(self, config: BrightnessConfig) -> None:
        self.config = config

    def __call__(self, images: Tensor, prompt: Any, cameras: Any, *, timestep_range: tuple[float, float],
                 generator: torch.Generator, context: dict[str, Any] | None = None) -> dict[str, Tensor]:
        brightness = images.mean()
        loss = self.config.loss_weight * (brightness - self.config.target) ** 2
        return {"loss_brightness": loss, "brightness": brightness.detach()}


def build(config: BrightnessConfig, context: BuildContext) -> BrightnessGuidance:
    return BrightnessGuidance(config)


SPEC = ComponentSpec(
    kind="guidance",
    description="Example guidance: pulls the renders' mean brightness towards a target (not SDS)",
    config=BrightnessConfig,
    build=build,
)
