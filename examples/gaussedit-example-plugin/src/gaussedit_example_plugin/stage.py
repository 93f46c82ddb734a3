"""``example-smooth-colors``: a stage of its own, run between the SDS loop and refinement: it smooths the edited
Gaussians' colours over their nearest neighbours, a few steps of Laplacian smoothing.

A stage plugin implements :class:`gaussedit.protocols.Stage` (``run``, ``state``, ``restore``, ``report``) and
exports a :class:`gaussedit.registry.ComponentSpec` of kind ``"stage"`` under the ``gaussedit.stages`` entry-point
group. A pipeline puts it in its sequence::

    [stages]
    order = ["initialize", "optimize", "example-smooth-colors", "refine"]
    [stages.params.example-smooth-colors]
    steps = 8
    rate = 0.5

Each step moves every edited Gaussian's degree-0 colour ``rate`` of the way to the mean colour of its
``neighbours`` nearest edited Gaussians (centres, Euclidean): ``c ← c + rate (mean_knn(c) − c)``. The stage checks
``should_stop()`` before each step and checkpoints every ``checkpoint_every`` steps, so Ctrl-C stops it between two
steps and ``--resume`` continues with the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.protocols import RunContext, StageState
from gaussedit.registry import BuildContext, ComponentSpec

_ROWS_PER_BLOCK = 2048  # neighbour search in blocks of rows: (2048, N) distances at a time


@dataclass
class SmoothColorsConfig:
    """Parameters of ``example-smooth-colors``.

    Attributes:
        steps: smoothing steps.
        rate: the share of the way to the neighbours' mean colour each step moves, in (0, 1].
        neighbours: how many nearest edited Gaussians make the mean (the Gaussian itself excluded).
        checkpoint_every: write a checkpoint every this many steps (0: only at the end).
    """

    steps: int = 8
    rate: float = 0.5
    neighbours: int = 8
    checkpoint_every: int = 0

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise ConfigError(f"steps is {self.steps}; use 0 or more")
        if not 0.0 < self.rate <= 1.0:
            raise ConfigError(f"rate is {self.rate}; use a value in (0, 1]")
        if self.neighbours < 1:
            raise ConfigError(f"neighbours is {self.neighbours}; use at least 1")
        if self.checkpoint_every < 0:
            raise ConfigError(f"checkpoint_every is {self.checkpoint_every}; use 0 (only at the end) or more")


def nearest_neighbours(points: Tensor, k: int) -> Tensor:
    """(N, k) int64 indices of each point's k nearest other points (ties broken by index), in blocks of rows."""
    n = points.shape[0]
    k = min(k, n - 1)
    out = []
    for start in range(0, n, _ROWS_PER_BLOCK):
        block = points[start : start + _ROWS_PER_BLOCK]
        distances = torch.cdist(block.double(), points.double())
        distances[torch.arange(block.shape[0]), torch.arange(start, start + block.shape[0])] = float("inf")
        out.append(torch.topk(distances, k, dim=1, largest=False, sorted=True).indices)
    return torch.cat(out) if out else torch.zeros(0, k, dtype=torch.int64)


class SmoothColorsStage:
    """The stage (see the module docstring); ``step`` counts the smoothing steps done."""

    def __init__(self, config: SmoothColorsConfig) -> None:
        self.config = config
        self.step = 0
        self.change = 0.0  # mean absolute change of the colours' DC coefficients in the last step

    def run(self, context: RunContext) -> None:
        edited = context.edited()
        if len(edited) < 2 or self.step >= self.config.steps:
            return
        neighbours = nearest_neighbours(edited.means, self.config.neighbours)
        colours = edited.sh_dc.clone()
        while self.step < self.config.steps:
            if context.should_stop():
                break
            delta = self.config.rate * (colours[neighbours].mean(dim=1) - colours)
            colours = colours + delta
            self.change = float(delta.abs().mean())
            self.step += 1
            every = self.config.checkpoint_every
            if every and self.step % every == 0 and self.step < self.config.steps:  # the run checkpoints the end
                edited.sh_dc = colours.clone()
                context.set_edited(edited)
                context.checkpoint(self.state())
        edited.sh_dc = colours
        context.set_edited(edited)

    def state(self) -> StageState:
        return StageState(step=self.step, data={"change": self.change})

    def restore(self, state: StageState) -> None:
        self.step = int(state.step)
        self.change = float(state.data.get("change", 0.0))

    def report(self) -> dict[str, Any]:
        return {"steps": self.step, "last_step_mean_change": self.change}


def _build(config: SmoothColorsConfig, context: BuildContext) -> SmoothColorsStage:
    return SmoothColorsStage(config)


SPEC = ComponentSpec(
    kind="stage",
    description="Example stage: Laplacian smoothing of the edited Gaussians' colours over their nearest neighbours",
    config=SmoothColorsConfig,
    build=_build,
)
