"""The edit engine: builds one run's :class:`~gaussedit.edit.context.EditContext` and runs its stages in order.

A run is ``[stages] order`` (:mod:`gaussedit.edit.stages`) over one context::

    scene --ROI--> G_in, G_n --initialize--> G_e (the only parameters), G_n (constant)     EditContext(...)
    optimize: the adaptive global-local SDS loop on G_e                                  gaussedit.edit.optimize
    plugin stages (``gaussedit.stages`` entry points), each checkpointed at its end     gaussedit.edit.stages
    refine: texture refinement against SDEdit targets                                    gaussedit.refine.stage
    outputs: edited.ply (G_n rows first, bit-identical, then G_e), before.png, after.png, report.json,
             checkpoints/ (periodic, at every stage boundary, at the end, and on Ctrl-C) gaussedit.edit.outputs

Determinism: every random number of the run comes from generators seeded from ``config.seed`` (per iteration,
see :mod:`gaussedit.edit.schedule`), so the same seed gives the same output bytes on one machine, and a run
resumed from any checkpoint gives the same bytes as one that ran straight through.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from gaussedit.edit.config import EditPipelineConfig, edit_config_from_dict, load_edit_config
from gaussedit.edit.context import EditContext
from gaussedit.edit.failures import stop_run
from gaussedit.edit.optimize import OptimizeStage
from gaussedit.edit.outputs import EditResult, finish_run
from gaussedit.edit.preview import log_up_axis
from gaussedit.edit.resume import ResumePoint, check_resumable, restore_run
from gaussedit.edit.stages import StageRunContext
from gaussedit.errors import GaussEditError
from gaussedit.refine.stage import RefineStage
from gaussedit.registry import Registry
from gaussedit.run import checkpoint as ckpt
from gaussedit.run import folder as run_folder
from gaussedit.run.folder import check_out_dir, clean_out_dir
from gaussedit.run.interrupts import EditInterrupted, SigintGuard
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.gaussians import Gaussians

__all__ = ["EditEngine", "EditInterrupted", "EditResult", "check_out_dir", "run_edit"]

logger = logging.getLogger(__name__)


class EditEngine:
    """One edit: its context on construction (:class:`EditContext`: every check, components, initialization;
    nothing written), then :meth:`run` runs the stages. Takes :class:`EditContext`'s arguments.

    Attributes:
        ctx: the run context the stages share.
        optimize: the SDS stage (:class:`~gaussedit.edit.optimize.OptimizeStage`; ``optimize.iteration(i)`` runs
            one iteration).
        stages: the plugin stages of ``[stages] order``, by name.
    """

    def __init__(self, scene: Gaussians, config: EditPipelineConfig, **options: Any) -> None:
        self.ctx = EditContext(scene, config, **options)  # registry, out_dir, scene_path, pipeline_label, progress
        self.config = config
        self.stages = self.ctx.components.stages
        self.optimize = OptimizeStage(self.ctx)
        self.resume_point = ResumePoint()

    def restore(self, data: ckpt.CheckpointData) -> None:
        """Continue from a checkpoint of this same edit (same scene and config except ``edit.iterations``).

        Raises:
            CheckpointError: the checkpoint belongs to another scene or config.
        """
        self.resume_point = restore_run(self.ctx, data, self.stages)

    def run(self) -> EditResult:
        """Run the remaining stages, then write the outputs (when there is an output folder).

        Raises:
            EditInterrupted: on Ctrl-C (or a KeyboardInterrupt from a hook), after writing a checkpoint.
            PluginFailure: a hook or a plugin component raised (one line naming it; see
                :mod:`gaussedit.edit.failures` for the checkpoint and the failed report).
        """
        out = self.ctx.out_dir
        created = out is not None and not out.exists()
        try:
            return self._run()
        except Exception as exc:
            failure = stop_run(self.ctx, exc, created_out_dir=created)
            if failure is exc:
                raise
            raise failure from exc

    def _run(self) -> EditResult:
        ctx, point = self.ctx, self.resume_point
        for warning in ctx.setup_warnings:  # e.g. a model that runs at another resolution than its renders
            logger.warning("%s", warning)
        log_up_axis(ctx)  # the up axis and where it came from (a warning when an estimate is unsure)
        if ctx.out_dir is not None:
            ctx.out_dir.mkdir(parents=True, exist_ok=True)
            run_folder.remove_stale_temporaries(ctx.out_dir)  # left by a killed write (--force, --resume)
        ctx.hooks.gaussedit_edit_start(config=ctx.config, scene=ctx.scene(), edited_count=ctx.n_edit,
                                       out_dir=ctx.out_dir)  # fmt: skip
        order = ctx.config.stages.order
        if "optimize" in order:
            self.optimize.run()
        later = [n for n in order if n in self.stages and n not in ctx.stage_steps and point.refine is None]
        refine = "refine" in order and bool(ctx.config.refine.iterations)
        fresh = point.refine is None and point.stage is None and not ctx.stage_steps
        if ctx.out_dir is not None and (later or refine) and fresh:
            ctx.save_checkpoint()  # the end of stage 2: a crash in a later stage resumes from here
        for index, name in enumerate(order):
            if name in later:
                self._run_plugin_stage(index, name)
            elif name == "refine" and refine:
                self._refine()
        try:
            if ctx.out_dir is not None and ctx.refine_stage is None and not ctx.stage_steps:
                ctx.save_checkpoint()  # (a plugin stage's last checkpoint is the final state already)
            return finish_run(ctx)
        except KeyboardInterrupt:  # while writing outputs: the final checkpoint (if written) resumes to them
            raise EditInterrupted(ctx.step, self._newest_checkpoint(), ctx.out_dir) from None

    def _newest_checkpoint(self) -> Path | None:
        found = run_folder.list_checkpoints(self.ctx.out_dir) if self.ctx.out_dir is not None else []
        return found[-1] if found else None

    def _refine(self) -> None:
        """Stage 3: texture refinement (:class:`gaussedit.refine.stage.RefineStage`)."""
        ctx = self.ctx
        with SigintGuard(enabled=ctx.out_dir is not None) as guard:
            try:
                ctx.refine_stage = RefineStage(ctx, resume=self.resume_point.refine)
                ctx.refine_stage.run(guard)
            except KeyboardInterrupt:
                path = ctx.refine_stage.save_checkpoint() if ctx.refine_stage is not None else None
                done = ctx.step + ctx.stage_offset + getattr(ctx.refine_stage, "step", 0)
                raise EditInterrupted(done, path, ctx.out_dir) from None

    def _run_plugin_stage(self, index: int, name: str) -> None:
        """Plugin stage ``name`` (``index`` in ``[stages] order``): restore it when resuming inside it, run it on a
        :class:`~gaussedit.edit.stages.StageRunContext`, checkpoint at its end (or where Ctrl-C stopped it)."""
        ctx, stage, pending = self.ctx, self.stages[name], self.resume_point.stage
        if pending is not None and pending[0] == name:
            stage.restore(pending[1])
            logger.info("resuming stage %s at step %d", name, pending[1].step)
            self.resume_point.stage = None
        ctx.active_stage = name
        t0 = time.perf_counter()
        with SigintGuard(enabled=ctx.out_dir is not None) as guard:
            try:
                stage.run(StageRunContext(ctx, name, index, guard))
            except KeyboardInterrupt:  # a second Ctrl-C: the stage's state may be half-way; keep its last checkpoint
                raise EditInterrupted(ctx.step + ctx.stage_offset, self._newest_checkpoint(), ctx.out_dir) from None
            state = stage.state()
            if guard.requested:
                path = ctx.save_stage_checkpoint(name, state)
                raise EditInterrupted(ctx.step + ctx.stage_offset + int(state.step), path, ctx.out_dir)
        ctx.timer.seconds[f"stage_{name}"] += time.perf_counter() - t0
        ctx.save_stage_checkpoint(name, state, done=True)
        ctx.stage_steps[name] = int(state.step)
        ctx.stage_reports[name] = stage.report()
        ctx.active_stage = None


# ---------------------------------------------------------------------------------------------- entry point
def run_edit(
    scene: Gaussians | str | Path | None,
    config: EditPipelineConfig | str | Path | None,
    *,
    registry: Registry | None = None,
    out_dir: str | Path | None = None,
    resume: str | Path | None = None,
    progress: bool = False,
    force: bool = False,
    scene_path: str | Path | None = None,
    pipeline_label: str | None = None,
    layer_only: bool = False,
    recipe_models: dict[str, dict[str, str]] | None = None,
) -> EditResult:
    """Edit a scene: ROI -> initialization -> the adaptive global-local loop -> later stages -> outputs.

    Args:
        scene: the scene, or its file; with ``resume`` None means the file the run started from.
        config: a validated :class:`EditPipelineConfig`, a pipeline file / built-in name, or (with ``resume``)
            None for the checkpoint's own config.
        registry: component registry (default: installed entry points).
        out_dir: run folder (edited.ply, previews, report.json, checkpoints/); None: in memory only. With
            ``resume`` it defaults to the resumed run's folder.
        resume: a run folder (its newest checkpoint) or a checkpoint file to continue from.
        progress: show a progress bar on a terminal.
        force: overwrite a non-empty ``out_dir`` (see :func:`check_out_dir`).
        scene_path: the scene's file when ``scene`` is already loaded (recorded for ``--resume``).
        pipeline_label: where the config came from (for the report).
        layer_only: write ``layer.safetensors`` and not ``edited.ply`` (``--layer-only``).
        recipe_models: a recipe's models (:func:`~gaussedit.edit.outputs.model_fingerprints`): the run's must
            have the same fingerprints (``--recipe``), checked once they are loaded, before any work.

    Raises:
        GaussEditError: any user error, before anything is written.
        EditInterrupted: on Ctrl-C, after writing a checkpoint.
    """
    from gaussedit.io import load_scene
    from gaussedit.io.training_output import resolve_scene_file

    data = None
    run_dir = None
    if resume is not None:
        path, data = ckpt.resume_checkpoint(Path(resume))  # the newest good one (damaged newer ones set aside)
        run_dir = path.parent.parent
        if out_dir is None:
            out_dir = run_dir
    if out_dir is not None:  # the output folder before any reading
        in_place = run_dir is not None and Path(out_dir).resolve() == run_dir.resolve()
        check_out_dir(Path(out_dir), force=force, resuming=in_place)
    if data is not None:
        pipeline_label = pipeline_label or data.state.get("pipeline")  # also when --iterations/--set hooks.* gave one
        if config is None:
            config = edit_config_from_dict(data.state["config"], f"checkpoint {path.name}")
        if scene is None:
            stored = data.state.get("scene_path")
            if not stored or not Path(stored).is_file():
                raise ckpt.CheckpointError(
                    f"the run's scene file {stored!r} is missing; pass the scene to resume with"
                )
            scene = stored
    if scene is None or config is None:
        raise GaussEditError("run_edit needs a scene and a config (or resume=RUN_DIR)")
    if isinstance(config, (str, Path)):
        pipeline_label = pipeline_label or str(config)
        config = load_edit_config(config)
    if isinstance(scene, (str, Path)):
        scene_path = resolve_scene_file(scene)  # a training-output folder: its point_cloud.ply (--resume)
        scene = load_scene(scene, device=config.device)
    if data is not None:  # another or a changed scene, or too few --iterations: before the ROI and initialization
        check_resumable(data.state | {"step": data.step}, scene_fingerprint(scene.validate()), config.edit.iterations)
    engine = EditEngine(
        scene,
        config,
        registry=registry,
        out_dir=Path(out_dir) if out_dir is not None else None,
        scene_path=Path(scene_path) if scene_path is not None else None,
        pipeline_label=pipeline_label or "config",
        progress=progress,
        layer_only=layer_only,
        recipe_models=recipe_models,
    )
    if data is not None:
        engine.restore(data)
    elif out_dir is not None and force:
        clean_out_dir(Path(out_dir))
    return engine.run()
