"""The memory and time plan of an edit, before anything is loaded (``gaussedit edit --plan``, and the check
that refuses a run that cannot fit).

For each guidance whose model's spec has a ``plan`` (:mod:`gaussedit.planning`), the model's resident memory
(weights) and its call's transient memory (activations, with the chunking and checkpointing the run will choose)
come from the plugin; the core adds the process itself, the scene's Gaussians and the edited Gaussians' Adam
state, and the step's renders. The peak is everything resident plus the largest transient (the primary
guidance and the regulariser alternate, they never run at once). The time per iteration mixes the guidances'
call times by the schedule's share of regulariser steps.

A model without a plan contributes nothing and the plan says so: the figures are then a lower bound.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from typing import Any

from gaussedit.errors import ConfigError
from gaussedit.memory import GIB, available_memory, current_rss
from gaussedit.planning import PlanItem, PlanRequest, ResourcePlan
from gaussedit.registry import Registry

logger = logging.getLogger(__name__)

PROCESS_BASE = int(0.6 * GIB)
"""Python, torch, onnxruntime and numba loaded, before any model (measured: 0.5-0.7 GiB)."""

BYTES_PER_GAUSSIAN = 4 * (3 + 4 + 3 + 1 + 3)
"""float32 means, quats, log-scales, opacity and DC colour; higher SH bands add 4 x 3 x (K - 1) bytes."""

RENDER_BUFFERS = 12
"""float32 buffers per pixel of a step's renders (colour, alpha, depth, their gradients, the kernels' slots)."""


@dataclass
class EditPlan:
    """The plan of one edit.

    Attributes:
        items: (where, item) pairs: where is "process", "scene", "guidance" or "regularizer".
        models: role -> the model's :class:`ResourcePlan` (absent: no plan for that model).
        unplanned: roles whose model has no plan.
        peak_bytes: the expected peak resident set.
        available_bytes: what the machine has free now.
        seconds_per_iteration, iterations: the expected mean time of one iteration, and their number.
        minimum_bytes: the least this edit can run with (one UNet row, one image at a time).
    """

    items: list[tuple[str, PlanItem]] = field(default_factory=list)
    models: dict[str, ResourcePlan] = field(default_factory=dict)
    unplanned: list[str] = field(default_factory=list)
    peak_bytes: int = 0
    available_bytes: int = 0
    seconds_per_iteration: float = 0.0
    iterations: int = 0
    minimum_bytes: int = 0

    @property
    def fits(self) -> bool:
        return self.peak_bytes <= self.available_bytes

    @property
    def can_fit(self) -> bool:
        return self.minimum_bytes <= self.available_bytes

    def options(self) -> list[str]:
        return [o for plan in self.models.values() for o in plan.options]

    def as_dict(self) -> dict[str, Any]:
        """JSON-able figures (``report.json``'s ``plan``)."""
        return {
            "peak_gib": round(self.peak_bytes / GIB, 2),
            "available_gib": round(self.available_bytes / GIB, 2),
            "minimum_gib": round(self.minimum_bytes / GIB, 2),
            "seconds_per_iteration": round(self.seconds_per_iteration, 2),
            "total_hours": round(self.seconds_per_iteration * self.iterations / 3600, 2),
            "settings": {role: plan.settings for role, plan in self.models.items()},
            "items": [{"where": w, "label": i.label, "gib": round(i.bytes / GIB, 3), "seconds": round(i.seconds, 2),
                       "note": i.note} for w, i in self.items],  # fmt: skip
            "unplanned": self.unplanned,
        }

    def lines(self) -> list[str]:
        """The plan as a table for the terminal."""
        out = [f"{'where':<12} {'what':<40} {'GiB':>7} {'s/call':>8}  how"]
        for where, item in self.items:
            size = f"{item.bytes / GIB:7.2f}" if item.bytes else " " * 7
            secs = f"{item.seconds:8.1f}" if item.seconds else " " * 8
            out.append(f"{where:<12} {item.label:<40} {size} {secs}  {item.note}")
        total = self.seconds_per_iteration * self.iterations
        out.append(f"expected peak {self.peak_bytes / GIB:.2f} GiB of {self.available_bytes / GIB:.2f} GiB available"
                   f" (the least it can run with: {self.minimum_bytes / GIB:.2f} GiB)")  # fmt: skip
        out.append(f"expected {self.seconds_per_iteration:.1f} s per iteration, {total / 3600:.2f} h for "
                   f"{self.iterations} iterations")  # fmt: skip
        for role in self.unplanned:
            out.append(f"{role}: its model has no plan; its memory and time are not counted")
        return out


def _model_ref(params: dict[str, Any]) -> tuple[str, dict[str, Any]] | None:
    model = params.get("model")
    if not isinstance(model, str):
        return None
    return model, dict(params.get("model_params") or {})


def edit_plan(config: Any, registry: Registry, *, scene_count: int, sh_degree: int = 0, calibrate: bool = False) -> EditPlan:
    """The :class:`EditPlan` of a validated pipeline ``config`` for a scene of ``scene_count`` Gaussians.

    Raises:
        ConfigError: a model's plan could not read its files (one line, as building it would say).
    """
    from gaussedit.edit.resolution import with_render_resolution

    plan = EditPlan(available_bytes=available_memory() + current_rss(), iterations=config.edit.iterations)
    batch = config.edit.batch_size
    budget = int(available_memory() * 0.8)
    plan.items.append(("process", PlanItem("python, torch, onnxruntime, numba", PROCESS_BASE)))
    per_gaussian = BYTES_PER_GAUSSIAN + 12 * ((sh_degree + 1) ** 2 - 1)
    edited = min(config.init.num_points, scene_count)
    plan.items.append(("scene", PlanItem("Gaussians (input, untouched, output)", 3 * scene_count * per_gaussian)))
    plan.items.append(("scene", PlanItem("edited Gaussians: values, gradients, Adam", 4 * edited * BYTES_PER_GAUSSIAN)))
    sizes = {"guidance": tuple(config.edit.resolution),
             "regularizer": tuple(config.edit.regularizer.resolution or config.edit.resolution)}  # fmt: skip
    w, h = sizes["guidance"]
    plan.items.append(("scene", PlanItem("step renders and their gradients", batch * w * h * 4 * RENDER_BUFFERS)))
    refs = {"guidance": config.guidance}
    if config.regularizer is not None:
        refs["regularizer"] = config.regularizer
    transient = {}
    seconds = {}
    minimum = {}
    seen_weights: set[tuple[str, str]] = set()
    for role, ref in refs.items():
        params = with_render_resolution(registry, ref.params, sizes[role])
        found = _model_ref(params)
        if found is None:
            continue
        name, model_params = found
        spec = registry.spec("model", name)
        if spec.plan is None:
            plan.unplanned.append(role)
            continue
        model_config = registry.validate("model", name, model_params, where=f"{role}.model_params")
        cfg_scale = float(params.get("cfg_scale", 1.0))
        width, height = sizes[role]
        request = PlanRequest(role, batch, (int(height), int(width)), cfg_scale != 1.0, budget, calibrate)
        try:
            model_plan = spec.plan(model_config, request)
        except ConfigError:
            raise
        except Exception as exc:  # a plan is an estimate: say what failed, never stop the run for it
            logger.warning("%s: model %r's plan failed (%s: %s); its memory is not counted", role, name,
                           type(exc).__name__, exc)  # fmt: skip
            plan.unplanned.append(role)
            continue
        plan.models[role] = model_plan
        key = (name, str(getattr(model_config, "path", "")))
        for item in model_plan.resident:
            if key not in seen_weights:  # the same model loaded once (the build context's cache)
                plan.items.append((role, item))
        seen_weights.add(key)
        plan.items += [(role, item) for item in model_plan.transient]
        plan.items += [(role, dataclasses.replace(item, bytes=0)) for item in model_plan.time]
        transient[role] = model_plan.transient_bytes
        seconds[role] = model_plan.seconds
        minimum[role] = model_plan.minimum_transient
    resident = sum(i.bytes for w_, i in plan.items) - sum(transient.values())
    plan.peak_bytes = resident + max(transient.values(), default=0)
    plan.minimum_bytes = resident + max(minimum.values(), default=0)
    share = regularizer_share(config) if "regularizer" in seconds else 0.0
    render = 2 * batch * w * h * 2.5e-7  # forward + backward of the cpu renderer, ~0.25 µs a pixel (plant.splat)
    plan.seconds_per_iteration = (1 - share) * seconds.get("guidance", 0.0) + share * seconds.get("regularizer", 0.0) + render
    return plan


def regularizer_share(config: Any) -> float:
    """The share of iterations the regulariser takes under ``edit.regularizer`` ("alternate": 1/every,
    "probability": its probability, "windows": the iterations its windows cover)."""
    reg = config.edit.regularizer
    if reg.mode == "alternate":
        return 1.0 / max(int(reg.every), 1)
    if reg.mode == "probability":
        return float(reg.probability)
    covered = sum(max(0, min(end, config.edit.iterations) - begin) for begin, end in reg.windows)
    return covered / max(config.edit.iterations, 1)


def check_fits(plan: EditPlan) -> None:
    """Refuse, before anything is loaded, an edit whose least memory exceeds what the machine has free.

    Raises:
        ConfigError: one line with the figures and the options that lower them.
    """
    if plan.can_fit or plan.unplanned and not plan.models:
        return
    options = "; ".join(plan.options()[:3])
    raise ConfigError(
        f"this edit needs at least {plan.minimum_bytes / GIB:.1f} GiB (expected peak {plan.peak_bytes / GIB:.1f} GiB) "
        f"but {plan.available_bytes / GIB:.1f} GiB are free; lower it with: {options} "
        "(gaussedit edit --plan shows the whole plan)"
    )
