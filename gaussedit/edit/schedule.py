"""Per-iteration decisions of the loop: random streams, timestep ranges, the local/global draw, the regulariser.

Every draw of iteration ``i`` (r ~ U[0,1], the regulariser coin, the cameras, the SDS timesteps and noise) comes
from that iteration's own generator (:func:`gaussedit.run.streams.iteration_generator`), in a fixed order.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import torch

from gaussedit.edit.config import EditConfig, PiecewiseValue, RegularizerSchedule, TimestepSchedule


def piecewise_index(milestones: list[int], iteration: int) -> int:
    """Index of the piece that holds 0-based ``iteration``: 0 before ``milestones[0]``, then 1, ..."""
    return bisect.bisect_right(milestones, iteration)


def timestep_range(schedule: TimestepSchedule, iteration: int) -> tuple[float, float]:
    """(lo, hi) timestep fractions for 0-based ``iteration`` (e.g. (0.02, 0.98) then (0.02, 0.55) from 600)."""
    lo, hi = schedule.ranges[piecewise_index(schedule.milestones, iteration)]
    return float(lo), float(hi)


def piecewise_value(schedule: PiecewiseValue, iteration: int) -> float:
    """The value of a :class:`PiecewiseValue` at 0-based ``iteration``."""
    return float(schedule.values[piecewise_index(schedule.milestones, iteration)])


def p_local_at(config: EditConfig, iteration: int) -> float:
    """The local-step probability p at ``iteration`` (``p_local_schedule`` when set, else ``p_local``)."""
    if config.p_local_schedule is not None:
        return piecewise_value(config.p_local_schedule, iteration)
    return float(config.p_local)


def regularizer_active(schedule: RegularizerSchedule, iteration: int, draw: float) -> bool:
    """Whether 0-based ``iteration`` uses the regulariser instead of the primary guidance.

    Args:
        schedule: the configured schedule.
        iteration: 0-based iteration.
        draw: this iteration's U[0, 1) number, used by ``mode = "probability"`` (drawn every iteration whatever
            the mode, so the random stream does not depend on it).
    """
    if iteration < schedule.start or (schedule.stop is not None and iteration >= schedule.stop):
        return False
    if schedule.mode == "alternate":
        return (iteration - schedule.start) % schedule.every == schedule.every - 1
    if schedule.mode == "probability":
        return draw < schedule.probability
    return any(begin <= iteration < end for begin, end in schedule.windows)


@dataclass(frozen=True)
class StepPlan:
    """What one iteration does.

    Attributes:
        iteration: 0-based iteration.
        mode: "local" (render G_e alone, local prompt) or "global" (render G_all, global prompt).
        guidance: "primary" or "regularizer".
        r: the U[0, 1) draw compared with p.
        p_local: p at this iteration.
        timestep_range: (lo, hi) fractions for SDS.
    """

    iteration: int
    mode: str
    guidance: str
    r: float
    p_local: float
    timestep_range: tuple[float, float]


def plan_step(
    config: EditConfig, iteration: int, generator: torch.Generator, *, has_regularizer: bool
) -> StepPlan:
    """Draw this iteration's decisions from its generator: first r (local iff r < p), then the regulariser coin.

    The draws happen in this order on every iteration, whatever the configuration, so that the cameras and
    noise drawn next from the same generator do not depend on the schedule's mode.
    """
    draws = torch.rand(2, generator=generator, dtype=torch.float64)
    r, coin = float(draws[0]), float(draws[1])
    p = p_local_at(config, iteration)
    mode = "local" if r < p else "global"
    guidance = "primary"
    if has_regularizer and regularizer_active(config.regularizer, iteration, coin):
        guidance = "regularizer"
        if config.regularizer.view != "adaptive":
            mode = config.regularizer.view
    return StepPlan(iteration, mode, guidance, r, p, timestep_range(config.timesteps, iteration))
