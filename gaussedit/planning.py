"""Resource plans: what a component will need in memory and time, computed before anything is loaded.

A model plugin may give its :class:`~gaussedit.registry.spec.ComponentSpec` a ``plan`` callable,
``plan(config, request) -> ResourcePlan``, that reads only its files' headers and shapes (an ONNX export's
graphs, not their weights) and an optional short calibration of this machine (no model is loaded). The edit
command's ``--plan`` and the check before every run (:mod:`gaussedit.edit.plan`) add the core's own parts
(Gaussians, Adam state, renders) and compare the sum with the memory available.

Sizes are bytes (int), times seconds (float).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class PlanRequest:
    """What one SDS call of a guidance asks of its model.

    Attributes:
        role: "guidance" or "regularizer".
        images: renders per call (``edit.batch_size``).
        resolution: (H, W) of the model's input images.
        cfg: classifier-free guidance on (the denoiser sees 2 x images rows).
        budget_bytes: the memory a call may use beyond what is resident (the model's chunking uses it).
        calibrate: whether the plan may time this machine briefly (a second or two; no model is loaded).
    """

    role: str
    images: int
    resolution: tuple[int, int]
    cfg: bool
    budget_bytes: int
    calibrate: bool = False


@dataclass(frozen=True)
class PlanItem:
    """One line of a plan: ``bytes`` held or ``seconds`` spent, and how it was found."""

    label: str
    bytes: int = 0
    seconds: float = 0.0
    note: str = ""


@dataclass
class ResourcePlan:
    """A component's plan.

    Attributes:
        resident: memory held for the whole run (weights, caches).
        transient: memory alive at the call's peak on top of ``resident`` (activations); the run's peak takes
            the largest transient of the components that run one after another.
        time: seconds per call, by part.
        settings: the choices the plan assumes (rows per UNet call, checkpointing, ...), as the run will make them.
        minimum_transient: the least transient memory the component can run with (one row, one image at a time).
        options: what the user can change to need less memory or time, one short line each.
    """

    resident: list[PlanItem] = field(default_factory=list)
    transient: list[PlanItem] = field(default_factory=list)
    time: list[PlanItem] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    minimum_transient: int = 0
    options: list[str] = field(default_factory=list)

    @property
    def resident_bytes(self) -> int:
        return sum(i.bytes for i in self.resident)

    @property
    def transient_bytes(self) -> int:
        return sum(i.bytes for i in self.transient)

    @property
    def seconds(self) -> float:
        return sum(i.seconds for i in self.time)
