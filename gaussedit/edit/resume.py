"""Resuming an edit from a checkpoint: the checks that it is the same edit, and the state put back.

A checkpoint resumes only the edit that wrote it: the same input scene (its fingerprint), the same concept and
the same pipeline except ``edit.iterations`` (which may grow, not drop below the checkpoint's iteration) and
``[hooks]`` (hooks observe a run, they do not change it). Where the checkpoint was taken decides where the run
goes on: inside or after the SDS loop, inside or at the end of a plugin stage, or inside texture refinement.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass
from typing import Any

import torch

from gaussedit.config import config_to_dict
from gaussedit.edit.concept_setup import check_resume_concept
from gaussedit.edit.config import edit_config_from_dict
from gaussedit.edit.context import EditContext
from gaussedit.edit.densify import DensifyStats
from gaussedit.edit.stages import state_from_checkpoint
from gaussedit.errors import ConfigError
from gaussedit.protocols import StageState
from gaussedit.run import checkpoint as ckpt
from gaussedit.run.optim import load_adam_state

logger = logging.getLogger(__name__)


@dataclass
class ResumePoint:
    """Where a restored run goes on after the SDS loop.

    Attributes:
        refine: the checkpoint to resume texture refinement from (taken inside it), or None.
        stage: (name, state) of the plugin stage to resume inside, or None.
    """

    refine: ckpt.CheckpointData | None = None
    stage: tuple[str, StageState] | None = None


def check_resumable(state: dict[str, Any], fingerprint: str, iterations: int) -> None:
    """The checks a resume can make before any work: the checkpoint's scene is this one (``fingerprint``,
    :func:`~gaussedit.scene.fingerprint.scene_fingerprint`) and its iteration is not past ``iterations``.

    Raises:
        CheckpointError: one line saying what differs and how to resume.
    """
    if state.get("scene_fingerprint") != fingerprint:
        raise ckpt.CheckpointError(
            "the checkpoint was made from a different input scene; pass the scene the run started from"
        )
    optimize_step = int(state.get("optimize_step", state.get("step", 0)) or 0)
    if optimize_step > iterations:
        raise ckpt.CheckpointError(f"the checkpoint is at iteration {optimize_step}, past --iterations {iterations}")


def check_same_edit(ctx: EditContext, state: dict[str, Any]) -> None:
    """Refuse a checkpoint of another edit (scene, concept, config, or an iteration past ``--iterations``).

    Raises:
        CheckpointError: one line saying what differs and how to resume.
    """
    if state.get("scene_fingerprint") != ctx.fingerprint:
        raise ckpt.CheckpointError(
            "the checkpoint was made from a different input scene; pass the scene the run started from"
        )
    refusal = check_resume_concept(state.get("concept"), ctx.concept)
    if refusal is not None:
        raise ckpt.CheckpointError(refusal)
    stored = dict(state.get("config", {}))
    with contextlib.suppress(ConfigError):  # fill keys added since the checkpoint was written with defaults
        stored = config_to_dict(edit_config_from_dict(stored, "checkpoint"))
    mine = config_to_dict(ctx.config)
    for d in (stored, mine):
        d.get("edit", {}).pop("iterations", None)
        d.pop("hooks", None)  # hooks observe the run; switching one off does not change the result
    if stored != mine:
        diff = sorted(k for k in set(stored) | set(mine) if stored.get(k) != mine.get(k))
        raise ckpt.CheckpointError(
            f"the checkpoint was made with another config (differs in: {', '.join(diff)}); resume without "
            "changing the pipeline (only --iterations may change)"
        )


def restore_run(ctx: EditContext, data: ckpt.CheckpointData, plugin_stages: dict[str, Any]) -> ResumePoint:
    """Put ``data`` (a checkpoint of this same edit) back into ``ctx``; returns where the run goes on.

    Raises:
        CheckpointError: the checkpoint belongs to another scene or config, or is past ``edit.iterations``.
    """
    state = data.state
    check_same_edit(ctx, state)
    optimize_step = int(state.get("optimize_step", data.step))  # later stages' checkpoints count on from there
    if optimize_step > ctx.config.edit.iterations:
        raise ckpt.CheckpointError(
            f"the checkpoint is at iteration {optimize_step}, past --iterations {ctx.config.edit.iterations}"
        )
    threads = state.get("torch_threads")
    if threads is not None and threads != torch.get_num_threads():
        logger.warning(
            "the run used %d torch threads, this process %d: CPU reductions may round differently, so the "
            "result can differ in the last bits from an uninterrupted run", threads, torch.get_num_threads(),
        )  # fmt: skip
    ctx.set_params(data.edited)
    ctx.optimizer = ctx.make_optimizer()
    load_adam_state(ctx.optimizer, data.optimizer)
    ctx.densify_stats = DensifyStats.zeros(ctx.n_edit, device=ctx.device)
    if "densify_grad_sum" in data.buffers:
        ctx.densify_stats = DensifyStats(data.buffers["densify_grad_sum"], data.buffers["densify_count"])
    ctx.loss_curve = {k: list(v) for k, v in state["loss_curve"].items()}
    ctx.step = ctx.resumed_from = optimize_step
    point = ResumePoint(refine=data if state.get("stage") == "refine" else None)
    ctx.stage_steps = {k: int(v) for k, v in state.get("stage_steps", {}).items()}  # the finished ones
    stage = state.get("stage")
    if stage in plugin_stages:  # inside or at the end of a plugin stage
        if state.get("stage_done"):
            ctx.stage_steps[stage] = int(state.get("stage_step", 0))
        else:
            point.stage = (stage, state_from_checkpoint(stage, data.buffers, state))
    logger.info("resuming at iteration %d of %d", ctx.step, ctx.config.edit.iterations)
    return point
