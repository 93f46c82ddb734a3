"""Stage 2: the adaptive global-local SDS loop with category-guided regularization, on an :class:`EditContext`.

Each iteration i (its generator is ``iteration_generator(seed, i)``, :mod:`gaussedit.edit.schedule`)::

    r ~ U[0,1]; local if r < p else global; regulariser or primary guidance by the schedule
    cameras from the step's view sampler (around the ROI, or the ROI / scene at a larger distance for global)
    render G_e alone over a solid background (local) or G_all = G_n ⊕ G_e (global; G_n's rows frozen)
    loss terms from the guidance (SDS) with the step's prompt, timestep range and context
    Adam step on G_e (one parameter group per attribute); optional densify/prune of G_e

Global steps hand the mock denoisers renders of G_n alone from the same cameras (``background_images``,
``background_depths``; without gradients, composited from the main render's projection of G_n, see
``edit.scene_context`` and :mod:`gaussedit.edit.rendering`).

Checkpoints every ``edit.checkpoint_every`` iterations and on Ctrl-C (after the iteration in progress: the SIGINT
guard never lets one land half-way through an Adam step); a resumed run gives the same bytes as one straight
through.
"""

from __future__ import annotations

import logging
import time

import torch

from gaussedit.contracts import check_guidance_output, component_boundary
from gaussedit.edit.adapt import adapt_codecs
from gaussedit.edit.context import EditContext
from gaussedit.edit.densify import DensifyStats, densify_and_prune, is_densify_step, remap_adam_state
from gaussedit.edit.rendering import wants_scene_renders
from gaussedit.edit.schedule import plan_step
from gaussedit.edit.views import step_cameras
from gaussedit.run import folder as run_folder
from gaussedit.run.interrupts import EditInterrupted, SigintGuard
from gaussedit.run.progress import LoopProgress
from gaussedit.run.streams import iteration_generator
from gaussedit.scene.gaussians import TENSOR_FIELDS

logger = logging.getLogger(__name__)

LOOP_PHASES = ("views", "context", "render", "guidance", "backward", "optimizer", "densify")
"""The timed phases of one iteration (``timings_s.loop_<phase>`` in the report)."""


class OptimizeStage:
    """The SDS loop over ``ctx`` from ``ctx.step`` to ``edit.iterations`` (see the module docstring)."""

    name = "optimize"

    def __init__(self, ctx: EditContext) -> None:
        self.ctx = ctx

    def run(self) -> None:
        """The remaining iterations, with progress, hooks, periodic checkpoints and Ctrl-C handling.

        Raises:
            EditInterrupted: on Ctrl-C, after writing a checkpoint (when there is a run folder).
        """
        ctx, cfg = self.ctx, self.ctx.config.edit
        with ctx.timer("adaptation"):
            ctx.adaptation = adapt_codecs(ctx)  # scene-adaptive codecs (a distilled tiny encoder), cached
        t_loop = time.perf_counter()
        bar = LoopProgress(cfg.iterations, start=ctx.step, enabled=ctx.show_progress, log_every=cfg.log_every)
        with bar, SigintGuard(enabled=ctx.out_dir is not None) as guard:
            for i in range(ctx.step, cfg.iterations):
                try:
                    if guard.requested:
                        raise KeyboardInterrupt
                    losses = self.step_with_hooks(i)
                except KeyboardInterrupt:
                    raise self._interrupted() from None
                bar.update(ctx.step, losses["loss"], ctx.loss_curve["mode"][-1], ctx.loss_curve["guidance"][-1])
        ctx.timer.seconds["loop"] += time.perf_counter() - t_loop

    def step_with_hooks(self, i: int) -> dict[str, float]:
        """Iteration ``i``, its hook call and its periodic checkpoint; returns its float losses."""
        ctx = self.ctx
        every, total = ctx.config.edit.checkpoint_every, ctx.config.edit.iterations
        losses = self.iteration(i)
        ctx.hooks.gaussedit_iteration_end(
            step=ctx.step, losses=losses, mode=ctx.loss_curve["mode"][-1], guidance=ctx.loss_curve["guidance"][-1]
        )
        if every and ctx.step % every == 0 and ctx.step < total:
            ctx.save_checkpoint()
        return losses

    def iteration(self, i: int) -> dict[str, float]:
        """Run 0-based iteration ``i`` and commit it (``ctx.step`` becomes i + 1). Returns its float losses."""
        ctx = self.ctx
        cfg, t = ctx.config.edit, ctx.timer
        generator = iteration_generator(ctx.config.seed, i)
        with t("loop_views"):
            plan = plan_step(cfg, i, generator, has_regularizer=ctx.regularizer is not None)
            guidance = ctx.regularizer if plan.guidance == "regularizer" else ctx.guidance
            prompt = ctx.prompts.for_step(plan.mode, plan.guidance)
            cameras = step_cameras(ctx, plan.mode, generator, plan.guidance)
        with t("loop_render"):  # G_n first on global steps: its rows are frozen, its projection shared
            wants = wants_scene_renders(cfg, plan.mode, guidance)
            images, scene_renders = ctx.renders.step(plan.mode, cameras, wants, ctx.edit_render_inputs(),
                                                     ctx.untouched_act)  # fmt: skip
        with t("loop_context"):
            context = ctx.context_for(plan.mode, cameras, guidance, scene_renders) | {"iteration": i}
        with t("loop_guidance"):
            name = (ctx.config.regularizer if plan.guidance == "regularizer" else ctx.config.guidance).name
            with component_boundary("guidance", name):
                terms = check_guidance_output(guidance(
                    images, prompt, cameras, timestep_range=plan.timestep_range, generator=generator, context=context
                ))  # fmt: skip
            loss = torch.stack([v.reshape(()) for k, v in terms.items() if k.startswith("loss_")]).sum()
            ctx.numerics.check_losses(i + 1, terms, plan.guidance)
        with t("loop_backward"):
            ctx.optimizer.zero_grad(set_to_none=True)
            ctx.numerics.watch_images(images, plan.guidance)
            loss.backward()
            ctx.numerics.check_gradients(i + 1, ctx.params)
        ctx.mutating = True
        with t("loop_optimizer"):
            if cfg.densify.enabled:
                ctx.densify_stats.update(ctx.params["means"].grad)
            ctx.optimizer.step()
            ctx.numerics.check_parameters(i + 1, ctx.params)
        if is_densify_step(cfg.densify, i):
            with t("loop_densify"):
                self._densify(generator)
        losses = {"loss": float(loss.detach())} | {k: float(v.detach()) for k, v in terms.items()}
        curve = ctx.loss_curve
        curve["step"].append(i + 1)
        curve["loss"].append(losses["loss"])
        curve["mode"].append(plan.mode)
        curve["guidance"].append(plan.guidance)
        curve.setdefault("terms", []).append({k: v for k, v in losses.items() if k != "loss"})
        ctx.step = i + 1
        ctx.mutating = False
        return losses

    def _densify(self, generator: torch.Generator) -> None:
        ctx = self.ctx
        new, extras, result = densify_and_prune(
            {k: v.detach() for k, v in ctx.params.items()},
            ctx.extras,
            ctx.densify_stats,
            ctx.config.edit.densify,
            ctx.roi.radius_scale,
            generator,
        )
        for group in ctx.optimizer.param_groups:
            old = group["params"][0]
            fresh = new[group["name"]].requires_grad_(True)
            state = ctx.optimizer.state.pop(old, None)
            if state is not None:
                ctx.optimizer.state[fresh] = remap_adam_state(state, result)
            group["params"] = [fresh]
            ctx.params[group["name"]] = fresh
        for name in TENSOR_FIELDS:  # fields without a group (an empty SH block)
            if ctx.params[name].shape[0] != len(result.source):
                ctx.params[name] = new[name].requires_grad_(True)
        ctx.extras = extras
        ctx.densify_stats = DensifyStats.zeros(ctx.n_edit, device=ctx.device)
        logger.info(
            "densify at iteration %d: %d cloned, %d split, %d pruned -> %d Gaussians",
            ctx.step + 1, result.n_cloned, result.n_split, result.n_pruned, ctx.n_edit,
        )  # fmt: skip

    def _interrupted(self) -> EditInterrupted:
        ctx, path = self.ctx, None
        if ctx.out_dir is not None:
            if ctx.mutating:  # cannot happen with the SIGINT guard; keep the last periodic checkpoint
                logger.warning("interrupted during a parameter update; keeping the last periodic checkpoint")
                found = run_folder.list_checkpoints(ctx.out_dir)
                path = found[-1] if found else None
            else:
                path = ctx.save_checkpoint()
        return EditInterrupted(ctx.step, path, ctx.out_dir)
