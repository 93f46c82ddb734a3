"""A run's sequence of stages: ``[stages] order``, plugin stages, and the :class:`~gaussedit.protocols.RunContext`
they run on.

The paper's three stages are built in: ``initialize`` (farthest-point sampling and the reset, always first),
``optimize`` (the adaptive global-local SDS loop) and ``refine`` (texture refinement, when
``refine.iterations`` > 0). Any other name in ``order`` is a plugin stage: a ``gaussedit.stages`` entry point whose
:class:`~gaussedit.registry.ComponentSpec` (kind ``"stage"``) builds a :class:`~gaussedit.protocols.Stage` from the
``[stages.params.<name>]`` table. A pipeline drops ``optimize`` or ``refine`` by leaving it out, and puts plugin
stages anywhere after ``initialize`` and before ``refine``::

    [stages]
    order = ["initialize", "optimize", "smooth-colors", "refine"]
    [stages.params.smooth-colors]
    steps = 20

Checkpoints: a plugin stage's :meth:`~gaussedit.protocols.Stage.state` goes into every checkpoint written during it
(``buffers/stage/<name>/<tensor>`` and the state's ``stage_state``), and one is written when it ends, so a resume
continues inside it, or after it, with the same bytes as a run straight through. Checkpoint files are numbered by
the run's total count of steps: SDS iterations, then each plugin stage's steps, then refinement steps.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError
from gaussedit.protocols import StageState
from gaussedit.run.streams import make_generator
from gaussedit.scene.gaussians import Gaussians

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext

BUILTIN_STAGES = ("initialize", "optimize", "refine")
"""The paper's stages, in the only order they may take."""

STREAM_STAGES = 20
"""First stream id of plugin stages' generators (stage k of ``order`` draws from stream 20 + k)."""

_TENSOR_PREFIX = "stage/"


@dataclass
class StagesConfig:
    """``[stages]``: the sequence of a run (see the module docstring).

    Attributes:
        order: stage names: the built-in ``initialize`` first, then ``optimize`` and ``refine`` (each optional,
            in that order, ``refine`` last) with plugin stages anywhere between them.
        params: ``[stages.params.<name>]``: each plugin stage's parameters (validated against its config).
    """

    __pydantic_config__ = {"extra": "forbid"}

    order: list[str] = field(default_factory=lambda: list(BUILTIN_STAGES))
    params: dict[str, dict[str, Any]] = field(default_factory=dict)

    def plugin_stages(self) -> list[str]:
        """The plugin stages of ``order``, in order."""
        return [name for name in self.order if name not in BUILTIN_STAGES]


def check_stages(stages: StagesConfig, label: str) -> None:
    """The order's rules; raises a one-line :class:`ConfigError`."""
    order = stages.order
    if not order or order[0] != "initialize":
        raise ConfigError(
            f"{label}: stages.order must start with 'initialize', got {order}; to keep the Gaussians inside the ROI "
            "as they are, set init.enabled = false"
        )
    seen: set[str] = set()
    for name in order:
        if name in seen:
            raise ConfigError(f"{label}: stages.order names {name!r} twice; a stage runs once")
        seen.add(name)
    builtins = [name for name in order if name in BUILTIN_STAGES]
    if builtins != [name for name in BUILTIN_STAGES if name in seen]:
        raise ConfigError(
            f"{label}: stages.order has the built-in stages as {builtins}; they run in the order initialize, "
            "optimize, refine"
        )
    if "refine" in seen and order.index("refine") != len(order) - 1:
        raise ConfigError(
            f"{label}: stages.order puts {order[order.index('refine') + 1]!r} after 'refine'; plugin stages run "
            "before refinement (or leave 'refine' out)"
        )
    unknown = sorted(set(stages.params) - set(stages.plugin_stages()))
    if unknown:
        raise ConfigError(
            f"{label}: stages.params.{unknown[0]}: no such stage in stages.order {order}; add it to the order or "
            "remove its table"
        )


def state_to_checkpoint(name: str, state: StageState) -> tuple[dict[str, Tensor], dict[str, Any]]:
    """(buffers, JSON state) of a plugin stage's state in a checkpoint."""
    buffers = {f"{_TENSOR_PREFIX}{name}/{key}": t.detach().clone() for key, t in state.tensors.items()}
    return buffers, {"stage": name, "stage_step": int(state.step), "stage_state": state.data}


def state_from_checkpoint(name: str, buffers: dict[str, Tensor], state: dict[str, Any]) -> StageState:
    """The :class:`StageState` a checkpoint holds for plugin stage ``name``."""
    prefix = f"{_TENSOR_PREFIX}{name}/"
    tensors = {key[len(prefix):]: t.clone() for key, t in buffers.items() if key.startswith(prefix)}
    return StageState(step=int(state.get("stage_step", 0)), tensors=tensors, data=dict(state.get("stage_state", {})))


class StageRunContext:
    """The :class:`~gaussedit.protocols.RunContext` a plugin stage runs on: a narrow view of the edit's
    :class:`~gaussedit.edit.context.EditContext` (what the protocol names, nothing more).

    Args:
        ctx: the edit's run context.
        name, index: the stage's name and place in ``[stages] order`` (its generators' stream).
        stop: the run's SIGINT guard (``requested`` is :meth:`should_stop`).
    """

    def __init__(self, ctx: "EditContext", name: str, index: int, stop: Any) -> None:
        self._ctx, self._name, self._index, self._stop = ctx, name, index, stop
        self.seed = ctx.config.seed
        self.device, self.dtype = ctx.device, ctx.dtype
        self.renderer = ctx.renderer
        self.view_sampler = ctx.view_sampler
        self.roi_center = ctx.roi.center.to(ctx.device, ctx.dtype)
        self.roi_radius = float(ctx.roi.radius_scale)
        self.up_axis = ctx.up_axis
        self.out_dir: Path | None = ctx.out_dir

    def edited(self) -> Gaussians:
        return self._ctx.edited()

    def set_edited(self, gaussians: Gaussians) -> None:
        self._ctx.replace_edited(gaussians)

    def untouched(self) -> Gaussians:
        return self._ctx.untouched

    def render(self, gaussians: Gaussians, cameras: Cameras) -> tuple[Tensor, Tensor]:  # no grad: render_views
        return self._ctx.render_views(gaussians, cameras)

    def generator(self, *keys: int) -> torch.Generator:
        return make_generator(self.seed, STREAM_STAGES + self._index, *keys)

    def checkpoint(self, state: StageState) -> Path | None:
        return self._ctx.save_stage_checkpoint(self._name, state)

    def should_stop(self) -> bool:
        return bool(self._stop.requested)
