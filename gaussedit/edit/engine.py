"""The edit engine: GaussEdit's adaptive global-local SDS loop with category-guided regularization.

Data flow of :func:`run_edit`::

    scene --ROI--> G_in, G_n --initialize--> G_e (the only parameters), G_n (constant)
    loop i = 0 .. iterations-1, with the generator of iteration i (gaussedit.edit.schedule):
        r ~ U[0,1]; local if r < p else global; regulariser or primary guidance by the schedule
        cameras from the view sampler (regulariser steps: [regularizer_views] when set, at
            edit.regularizer.resolution when set; gaussedit.edit.views): around the ROI (local) or around the
            ROI at a larger distance / the scene (global)
        render G_e alone over a solid background (local) or G_all = G_n ⊕ G_e (global)
        loss terms from the guidance (SDS) with the step's prompt, timestep range and context
        Adam step on G_e (one parameter group per attribute); optional densify/prune of G_e
    outputs: edited.ply (G_n rows first, bit-identical, then G_e), before.png, after.png, report.json,
             checkpoints/ (every K iterations, at the end, and on Ctrl-C)

Global steps hand the mock denoisers renders of G_n alone from the same cameras (``background_images``,
``background_depths``; without gradients, composited from the main render's projection of G_n, see
``edit.scene_context``). G_n's activated tensors are computed once; each global step concatenates them with
G_e's and marks them ``frozen_rows``, so G_n costs one copy per step and no gradient (gaussedit.edit.rendering).

Determinism: every random number of the run comes from generators seeded from ``config.seed`` (per iteration,
see :mod:`gaussedit.edit.schedule`), so the same seed gives the same output bytes on one machine, and a run
resumed from a checkpoint gives the same bytes as one that ran straight through.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.config import config_to_dict
from gaussedit.devices import check_device
from gaussedit.edit.adapt import adapt_codecs
from gaussedit.edit.concept_setup import apply_concept, build_concept, check_resume_concept, concept_summary
from gaussedit.edit.config import EditPipelineConfig, edit_config_from_dict, load_edit_config
from gaussedit.edit.densify import DensifyStats, densify_and_prune, is_densify_step, remap_adam_state
from gaussedit.edit.export import prepare_mesh, write_mesh
from gaussedit.edit.failures import stop_run
from gaussedit.edit.initialize import initialize_edit
from gaussedit.edit.preview import log_up_axis, output_names, preview_cameras, up_axis_report, write_turntable
from gaussedit.edit.prompting import build_prompts
from gaussedit.edit.rendering import StepRenderer, scene_context, wants_scene_renders
from gaussedit.edit.report import REPORT_VERSION, software_versions, write_json
from gaussedit.edit.resolution import mismatch_warning, resolution_from_pipeline, with_render_resolution
from gaussedit.edit.schedule import plan_step
from gaussedit.edit.stages import EngineRunContext, build_plugin_stages, state_from_checkpoint, state_to_checkpoint
from gaussedit.edit.views import check_view_setup, sampler_up_axis, step_views
from gaussedit.errors import ConfigError, GaussEditError, PluginError
from gaussedit.memory import available_memory, gib, process_peak_rss
from gaussedit.refine.stage import RefineStage
from gaussedit.registry import BuildContext, Registry
from gaussedit.registry.hooks_config import hook_settings, run_hook_manager
from gaussedit.run import checkpoint as ckpt
from gaussedit.run import folder as run_folder
from gaussedit.run.folder import AFTER_FILE, BEFORE_FILE, REPORT_FILE, SCENE_FILE, check_out_dir, clean_out_dir
from gaussedit.run.interrupts import PhaseTimer, SigintGuard
from gaussedit.run.numerics import NumericalGuard
from gaussedit.run.optim import LR_KEYS, adam_state, load_adam_state, named_adam
from gaussedit.run.progress import LoopProgress
from gaussedit.run.streams import STREAM_INIT, iteration_generator, make_generator
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.gaussians import TENSOR_FIELDS, Gaussians
from gaussedit.scene.roi import ROI, parse_roi, roi_from_mapping, split_scene

logger = logging.getLogger(__name__)


LOOP_PHASES = ("views", "context", "render", "guidance", "backward", "optimizer", "densify")


class EditInterrupted(KeyboardInterrupt):
    """The loop was interrupted (Ctrl-C); a checkpoint was written when possible.

    Attributes:
        step: iterations completed.
        checkpoint: the checkpoint to resume from (None when none could be written).
        out_dir: the run folder, for ``gaussedit edit --resume``.
    """

    def __init__(self, step: int, checkpoint: Path | None, out_dir: Path | None) -> None:
        super().__init__(step)
        self.step, self.checkpoint, self.out_dir = step, checkpoint, out_dir

    @property
    def message(self) -> str:
        if self.checkpoint is None:
            return f"interrupted after {self.step} iterations; no checkpoint was written"
        return (
            f"interrupted after {self.step} iterations; checkpoint {self.checkpoint}; continue with: "
            f"gaussedit edit --resume {self.out_dir}"
        )


@dataclass
class EditResult:
    """What an edit returns.

    Attributes:
        scene: G_all after the edit (G_n rows first, then G_e), detached.
        edited: G_e after the edit.
        untouched: G_n (bit-identical to the input rows outside the ROI).
        report: the run report (also ``report.json`` when there is an output folder).
        out_dir: the run folder, or None for an in-memory run.
        roi: the region that was edited.
    """

    scene: Gaussians
    edited: Gaussians
    untouched: Gaussians
    report: dict[str, Any]
    out_dir: Path | None
    roi: ROI


def resolve_roi(spec: str | Mapping[str, Any] | ROI | None) -> ROI:
    """The config's ``roi`` (spec string or table) as an :class:`ROI`.

    Raises:
        ConfigError: no ROI given, or a bad one.
    """
    if spec is None or (isinstance(spec, str) and not spec.strip()):
        raise ConfigError("no ROI given: pass --roi box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX (or sphere:/obb:) or set roi")
    if isinstance(spec, ROI):
        return spec
    return parse_roi(spec) if isinstance(spec, str) else roi_from_mapping(spec)


class EditEngine:
    """One edit: set up (ROI, initialization, components) on construction, then :meth:`run`.

    Construction validates everything and writes nothing, so a bad ROI, prompt or plugin fails before any output
    folder is created.

    Args:
        scene: the input scene (not modified).
        config: the validated pipeline.
        registry: where components come from (default: the installed entry points).
        out_dir: the run folder, or None for an in-memory run (no checkpoints, no files).
        scene_path: the scene's file, recorded in checkpoints and the report (lets ``--resume`` find it).
        pipeline_label: where the config came from, for the report.
        progress: show a rich progress bar when stderr is a terminal.
    """

    def __init__(
        self,
        scene: Gaussians,
        config: EditPipelineConfig,
        *,
        registry: Registry | None = None,
        out_dir: Path | None = None,
        scene_path: Path | None = None,
        pipeline_label: str = "config",
        progress: bool = False,
    ) -> None:
        t0 = time.perf_counter()
        self.config = config
        self.registry = registry or Registry()
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.scene_path = Path(scene_path).resolve() if scene_path is not None else None
        self.pipeline_label = pipeline_label
        self.show_progress = progress
        self.device = check_device(config.device)
        self.timer = PhaseTimer()
        self.input_scene = scene.to(self.device).validate()
        self.fingerprint = scene_fingerprint(self.input_scene)
        self.roi = resolve_roi(config.roi)
        self.prompts = build_prompts(config.prompt)
        self.sh_degree = self.input_scene.sh_degree
        self.dtype = self.input_scene.dtype
        self._build_components()  # before the ROI split: a config mistake fails before any heavy work
        self.hook_settings = hook_settings(self.registry, config.hooks)  # [hooks.*]: unknown names fail here
        self._hooks: Any = None
        if self.concept is not None:
            self.prompts = build_prompts(config.prompt, self.concept)
        self.split = split_scene(self.input_scene, self.roi)
        init = initialize_edit(self.split, config.init, make_generator(config.seed, STREAM_INIT))
        self.untouched = init.untouched
        self.n_edit_initial = init.n_edit
        self._untouched_act = {k: v.detach() for k, v in self.untouched.render_inputs().items()}
        self._roi_tensors = {
            "object_center": self.roi.center.to(self.device, self.dtype),
            "object_half_extents": self.roi.half_extents.to(self.device, self.dtype),
            "object_rotation": self.roi.rotation.to(self.device, self.dtype),
            "up_axis": self.up_axis,
        }
        self.background = torch.tensor(config.edit.background, device=self.device, dtype=self.dtype)
        self._set_params(init.edited)
        self.optimizer = self._make_optimizer()
        self.step = 0
        self.resumed_from: int | None = None
        self.loss_curve: dict[str, list[Any]] = {"step": [], "loss": [], "mode": [], "guidance": []}
        self.densify_stats = DensifyStats.zeros(self.n_edit, device=self.device)
        self._mutating = False
        self.pending_refine: ckpt.CheckpointData | None = None
        self.mesh_file: Path | None = None
        self.refine_stage: RefineStage | None = None
        self.active_stage: str | None = None  # the plugin stage running now
        self.stage_steps: dict[str, int] = {}  # steps of each finished plugin stage
        self.stage_reports: dict[str, Any] = {}
        self.pending_stage: tuple[str, Any] | None = None  # (name, StageState) to resume inside
        self.adaptation: dict[str, Any] = {}
        self.timer.seconds["setup"] += time.perf_counter() - t0

    # ------------------------------------------------------------------ set-up
    def _build_components(self) -> None:
        cfg, reg = self.config, self.registry
        ctx = BuildContext(registry=reg, device=self.device, dtype=self.dtype)
        self.renderer = reg.create("renderer", cfg.renderer.name, cfg.renderer.params, ctx, where="renderer")
        self.renders = StepRenderer(self)  # .path = "separate": the pre-issue-14 path (gaussedit.edit.rendering)
        # one resolution truth: a model "from the export" runs at its steps' render size (gaussedit.edit.resolution)
        sizes = {"guidance": tuple(cfg.edit.resolution), "regularizer": tuple(cfg.edit.regularizer.resolution or
                                                                             cfg.edit.resolution)}  # fmt: skip
        self.setup_warnings: list[str] = []  # logged when the run starts, after every input check
        params = with_render_resolution(reg, cfg.guidance.params, sizes["guidance"])
        self.guidance = reg.create("guidance", cfg.guidance.name, params, ctx, where="guidance")
        if resolution_from_pipeline(reg, cfg.guidance.params):
            self.setup_warnings.append(
                mismatch_warning("guidance", self.guidance, sizes["guidance"], "edit.resolution") or ""
            )
        self.regularizer = None
        if cfg.regularizer is not None:
            params = with_render_resolution(reg, cfg.regularizer.params, sizes["regularizer"])
            self.regularizer = reg.create("guidance", cfg.regularizer.name, params, ctx, where="regularizer")
            key = "edit.regularizer.resolution" if cfg.edit.regularizer.resolution else "edit.resolution"
            if resolution_from_pipeline(reg, cfg.regularizer.params):
                self.setup_warnings.append(
                    mismatch_warning("regularizer", self.regularizer, sizes["regularizer"], key) or ""
                )
        self.setup_warnings = [w for w in self.setup_warnings if w]
        self.view_sampler = reg.create(
            "view_sampler", cfg.view_sampler.name, cfg.view_sampler.params, ctx, where="view_sampler"
        )
        self.refiner = None
        if cfg.refiner is not None:  # stage 3's target maker, sharing the loaded model through ctx's cache
            size = tuple(cfg.refine.resolution or cfg.edit.resolution)
            params = with_render_resolution(reg, cfg.refiner.params, size)  # the guidance's model, shared if equal
            self.refiner = reg.create("refiner", cfg.refiner.name, params, ctx, where="refiner")
        self.concept = build_concept(cfg, reg, ctx)
        if self.concept is not None:
            self.guidance = apply_concept(self.guidance, self.concept)
            if self.refiner is not None:
                self.refiner = apply_concept(self.refiner, self.concept)
        self.numerics = NumericalGuard.for_pipeline(cfg, "stage 2 (optimisation)", "edit.lr", LR_KEYS)
        self.regularizer_views = None
        if (views := cfg.regularizer_views) is not None:
            self.regularizer_views = reg.create(
                "view_sampler", views.name, views.params, ctx, where="regularizer_views"
            )
        check_view_setup(cfg, guidance=self.guidance, regularizer=self.regularizer, view_sampler=self.view_sampler,
                         regularizer_views=self.regularizer_views)  # fmt: skip
        self.stages = build_plugin_stages(self)  # [stages] order's plugin stages (gaussedit.edit.stages)

    @property
    def hooks(self) -> Any:
        """This run's hook caller: only the enabled hook plugins (built on first use; the registry's shared
        manager is left as it is)."""
        if self._hooks is None:
            self._hooks = run_hook_manager(self.registry, self.hook_settings)
        return self._hooks.hook

    @property
    def n_edit(self) -> int:
        return int(self.params["means"].shape[0])

    def _set_params(self, edited: Gaussians) -> None:
        """Make G_e's tensors the optimised leaves."""
        self.params = {
            name: t.detach().to(self.device, self.dtype).clone().requires_grad_(True) for name, t in edited.tensors()
        }
        self.extras = {k: v.copy() for k, v in edited.extras.items()}

    def _make_optimizer(self) -> torch.optim.Adam:
        """Adam with one parameter group per attribute of G_e (an empty SH block gets no group)."""
        lr = self.config.edit.lr
        names = [name for name in TENSOR_FIELDS if self.params[name].numel() > 0 or name != "sh_rest"]
        return named_adam(self.params, {name: getattr(lr, LR_KEYS[name]) for name in names})

    def edited(self) -> Gaussians:
        """G_e as it is now (detached copy)."""
        return Gaussians(**{k: v.detach().clone() for k, v in self.params.items()}, extras=dict(self.extras))

    def replace_edited(self, edited: Gaussians) -> None:
        """Make ``edited`` the new G_e (a plugin stage's :meth:`~gaussedit.protocols.RunContext.set_edited`): fresh
        leaves, a fresh optimizer and densification statistics."""
        self._set_params(edited.to(self.device, self.dtype))
        self.optimizer = self._make_optimizer()
        self.densify_stats = DensifyStats.zeros(self.n_edit, device=self.device)

    @property
    def stage_offset(self) -> int:
        """Steps of the finished plugin stages (checkpoint numbers count them after the SDS iterations)."""
        return sum(self.stage_steps.values())

    def scene(self) -> Gaussians:
        """G_all = G_n ⊕ G_e as it is now (detached)."""
        return Gaussians.concat([self.untouched, self.edited()])

    @property
    def up_axis(self) -> str:
        """The scene's up axis, as the view sampler declares it (context key ``up_axis``)."""
        return sampler_up_axis(self.view_sampler)

    # ------------------------------------------------------------------ rendering
    def _edit_act(self) -> dict[str, Tensor]:
        return Gaussians(**self.params).render_inputs()

    def rasterize(
        self, parts: list[dict[str, Tensor]], cameras: Cameras, *, render_mode: str = "RGB",
        background: Tensor | None = None, frozen_rows: int = 0,
    ) -> tuple[Tensor, Tensor]:
        """Render the concatenation of activated parts (see :meth:`Gaussians.render_inputs`) over a solid background; the first
        ``frozen_rows`` need no gradients (:class:`gaussedit.edit.rendering.StepRenderer`).

        Returns:
            renders (C, H, W, 3 or 4), alphas (C, H, W, 1).
        """  # fmt: skip
        return self.renders.rasterize(parts, cameras, render_mode=render_mode, background=background,
                                      frozen_rows=frozen_rows)  # fmt: skip

    def _scene_frame(self) -> tuple[Tensor, float]:
        from gaussedit.scene.stats import robust_bounds

        center, extent = robust_bounds(self.input_scene)
        return center.to(self.dtype), max(float(extent.norm()) / 2, 1e-6)

    def cameras_for(self, mode: str, generator: torch.Generator, guidance: str = "primary") -> Cameras:
        """B training cameras for a local or global step of the primary guidance or the regulariser, from that
        step's view sampler at its render resolution (:func:`gaussedit.edit.views.step_views`)."""
        views = self.config.edit.views
        center = self.roi.center.to(self.dtype)
        if mode == "local":
            scale = self.roi.radius_scale * views.local_radius_factor
        elif views.global_center == "roi":
            scale = self.roi.radius_scale * views.global_radius_factor
        else:
            center, scale = self._scene_frame()
        sampler, (width, height) = step_views(self.config.edit, guidance, self.view_sampler, self.regularizer_views)
        cams = sampler.sample(self.config.edit.batch_size, center=center, radius_scale=scale, generator=generator)
        if (cams.width, cams.height) != (width, height):
            cams = cams.resized(width, height)
        return cams

    def context_for(
        self, mode: str, cameras: Cameras, guidance: Any = None, scene_renders: tuple[Tensor, Tensor] | None = None
    ) -> dict[str, Any]:
        """Scene facts for ``guidance``: the ROI, plus the background colour (local, or a guidance that does not
        ask for more) or renders of G_n alone from the same cameras with their expected depth (global steps of a
        guidance whose ``context_keys`` name them, or of any when ``guidance`` is None; depth 0 where G_n covers
        under half a pixel). ``scene_renders``: G_n's RGB+ED renders and alphas when the step made them already."""
        context: dict[str, Any] = dict(self._roi_tensors)
        if not wants_scene_renders(self.config.edit, mode, guidance):
            context["background_color"] = self.background
            return context
        return context | scene_context(*(scene_renders or self.renders.scene_renders(cameras)))

    # ------------------------------------------------------------------ one iteration
    def iteration(self, i: int) -> dict[str, float]:
        """Run 0-based iteration ``i`` and commit it (``self.step`` becomes i + 1). Returns its float losses."""
        cfg = self.config.edit
        t = self.timer
        generator = iteration_generator(self.config.seed, i)
        with t("loop_views"):
            plan = plan_step(cfg, i, generator, has_regularizer=self.regularizer is not None)
            guidance = self.regularizer if plan.guidance == "regularizer" else self.guidance
            prompt = self.prompts.for_step(plan.mode, plan.guidance)
            cameras = self.cameras_for(plan.mode, generator, plan.guidance)
        with t("loop_render"):  # G_n first on global steps: its rows are frozen, its projection shared
            wants = wants_scene_renders(cfg, plan.mode, guidance)
            images, scene_renders = self.renders.step(plan.mode, cameras, wants)
        with t("loop_context"):
            context = self.context_for(plan.mode, cameras, guidance, scene_renders) | {"iteration": i}
        with t("loop_guidance"):
            terms = guidance(
                images, prompt, cameras, timestep_range=plan.timestep_range, generator=generator, context=context
            )
            loss_terms = [v for k, v in terms.items() if k.startswith("loss_")]
            if not loss_terms:
                raise PluginError(f"guidance {type(guidance).__name__} returned no 'loss_*' term; fix the plugin")
            loss = torch.stack([v.reshape(()) for v in loss_terms]).sum()
            self.numerics.check_losses(i + 1, terms, plan.guidance)
        with t("loop_backward"):
            self.optimizer.zero_grad(set_to_none=True)
            self.numerics.watch_images(images, plan.guidance)
            loss.backward()
            self.numerics.check_gradients(i + 1, self.params)
        self._mutating = True
        with t("loop_optimizer"):
            if cfg.densify.enabled:
                self.densify_stats.update(self.params["means"].grad)
            self.optimizer.step()
            self.numerics.check_parameters(i + 1, self.params)
        if is_densify_step(cfg.densify, i):
            with t("loop_densify"):
                self._densify(generator)
        losses = {"loss": float(loss.detach())} | {k: float(v.detach()) for k, v in terms.items()}
        self.loss_curve["step"].append(i + 1)
        self.loss_curve["loss"].append(losses["loss"])
        self.loss_curve["mode"].append(plan.mode)
        self.loss_curve["guidance"].append(plan.guidance)
        self.loss_curve.setdefault("terms", []).append({k: v for k, v in losses.items() if k != "loss"})
        self.step = i + 1
        self._mutating = False
        self._last = (losses, plan.mode, plan.guidance)
        return losses

    def _densify(self, generator: torch.Generator) -> None:
        new, extras, result = densify_and_prune(
            {k: v.detach() for k, v in self.params.items()},
            self.extras,
            self.densify_stats,
            self.config.edit.densify,
            self.roi.radius_scale,
            generator,
        )
        for group in self.optimizer.param_groups:
            old = group["params"][0]
            fresh = new[group["name"]].requires_grad_(True)
            state = self.optimizer.state.pop(old, None)
            if state is not None:
                self.optimizer.state[fresh] = remap_adam_state(state, result)
            group["params"] = [fresh]
            self.params[group["name"]] = fresh
        for name in TENSOR_FIELDS:  # fields without a group (an empty SH block)
            if self.params[name].shape[0] != len(result.source):
                self.params[name] = new[name].requires_grad_(True)
        self.extras = extras
        self.densify_stats = DensifyStats.zeros(self.n_edit, device=self.device)
        logger.info(
            "densify at iteration %d: %d cloned, %d split, %d pruned -> %d Gaussians",
            self.step + 1, result.n_cloned, result.n_split, result.n_pruned, self.n_edit,
        )  # fmt: skip

    # ------------------------------------------------------------------ checkpoints
    def _state(self) -> dict[str, Any]:
        return {
            "seed": self.config.seed,
            "config": config_to_dict(self.config),
            "pipeline": self.pipeline_label,
            "scene_path": str(self.scene_path) if self.scene_path else None,
            "scene_fingerprint": self.fingerprint,
            "concept": concept_summary(self.concept),
            "roi": self.roi.to_spec(),
            "n_edit_initial": self.n_edit_initial,
            "loss_curve": self.loss_curve,
            "rng": "per-iteration generators seeded from (seed, stream, iteration); no state to store",
            "torch_threads": torch.get_num_threads(),
        } | ({"stage_steps": dict(self.stage_steps)} if self.config.stages.plugin_stages() else {})

    def checkpoint_data(self) -> ckpt.CheckpointData:
        """The current state as a :class:`~gaussedit.run.checkpoint.CheckpointData`."""
        optimizer = adam_state(self.optimizer)
        buffers = {}
        if self.config.edit.densify.enabled:
            buffers = {"densify_grad_sum": self.densify_stats.grad_sum, "densify_count": self.densify_stats.count}
        return ckpt.CheckpointData(self.step, self.edited(), optimizer, buffers, self._state())

    def save_checkpoint(self) -> Path | None:
        """Write a checkpoint of the current state (no-op without an output folder)."""
        if self.out_dir is None:
            return None
        path = ckpt.save_checkpoint(self.out_dir, self.checkpoint_data(), keep=self.config.edit.keep_checkpoints)
        logger.debug("checkpoint %s", path)
        self.hooks.gaussedit_checkpoint(step=self.step, path=path)
        return path

    def save_stage_checkpoint(self, name: str, state: Any, *, done: bool = False) -> Path | None:
        """A checkpoint inside (or, ``done``, at the end of) plugin stage ``name`` at its ``state``; numbered after
        the SDS iterations and the plugin stages before it. No-op without an output folder."""
        if self.out_dir is None:
            return None
        data = self.checkpoint_data()
        buffers, stage_json = state_to_checkpoint(name, state)
        data.step = self.step + self.stage_offset + int(state.step)
        data.buffers |= buffers
        data.state |= stage_json | {"optimize_step": self.step, "stage_done": done}
        path = ckpt.save_checkpoint(self.out_dir, data, keep=self.config.edit.keep_checkpoints)
        self.hooks.gaussedit_checkpoint(step=data.step, path=path)
        return path

    def restore(self, data: ckpt.CheckpointData) -> None:
        """Continue from a checkpoint of this same edit (same scene and config except ``edit.iterations``).

        Raises:
            CheckpointError: the checkpoint belongs to another scene or config.
        """
        state = data.state
        if state.get("scene_fingerprint") != self.fingerprint:
            raise ckpt.CheckpointError(
                "the checkpoint was made from a different input scene; pass the scene the run started from"
            )
        refusal = check_resume_concept(state.get("concept"), self.concept)
        if refusal is not None:
            raise ckpt.CheckpointError(refusal)
        stored = dict(state.get("config", {}))
        with contextlib.suppress(ConfigError):  # fill keys added since the checkpoint was written with defaults
            stored = config_to_dict(edit_config_from_dict(stored, "checkpoint"))
        mine = config_to_dict(self.config)
        for d in (stored, mine):
            d.get("edit", {}).pop("iterations", None)
            d.pop("hooks", None)  # hooks observe the run; switching one off does not change the result
        if stored != mine:
            diff = sorted(k for k in set(stored) | set(mine) if stored.get(k) != mine.get(k))
            raise ckpt.CheckpointError(
                f"the checkpoint was made with another config (differs in: {', '.join(diff)}); resume without "
                "changing the pipeline (only --iterations may change)"
            )
        optimize_step = int(state.get("optimize_step", data.step))  # refinement checkpoints count on from there
        if optimize_step > self.config.edit.iterations:
            raise ckpt.CheckpointError(
                f"the checkpoint is at iteration {optimize_step}, past --iterations {self.config.edit.iterations}"
            )
        threads = state.get("torch_threads")
        if threads is not None and threads != torch.get_num_threads():
            logger.warning(
                "the run used %d torch threads, this process %d: CPU reductions may round differently, so the "
                "result can differ in the last bits from an uninterrupted run", threads, torch.get_num_threads(),
            )  # fmt: skip
        self._set_params(data.edited)
        self.optimizer = self._make_optimizer()
        load_adam_state(self.optimizer, data.optimizer)
        self.densify_stats = DensifyStats.zeros(self.n_edit, device=self.device)
        if "densify_grad_sum" in data.buffers:
            self.densify_stats = DensifyStats(data.buffers["densify_grad_sum"], data.buffers["densify_count"])
        self.loss_curve = {k: list(v) for k, v in state["loss_curve"].items()}
        self.step = self.resumed_from = optimize_step
        self.pending_refine = data if state.get("stage") == "refine" else None
        self.stage_steps = {k: int(v) for k, v in state.get("stage_steps", {}).items()}  # the finished ones
        stage = state.get("stage")
        if stage in self.stages:  # inside or at the end of a plugin stage
            if state.get("stage_done"):
                self.stage_steps[stage] = int(state.get("stage_step", 0))
            else:
                self.pending_stage = (stage, state_from_checkpoint(stage, data.buffers, state))
        logger.info("resuming at iteration %d of %d", self.step, self.config.edit.iterations)

    # ------------------------------------------------------------------ the loop
    def _interrupted(self) -> EditInterrupted:
        path = None
        if self.out_dir is not None:
            if self._mutating:  # cannot happen with the SIGINT guard; keep the last periodic checkpoint
                logger.warning("interrupted during a parameter update; keeping the last periodic checkpoint")
                found = run_folder.list_checkpoints(self.out_dir)
                path = found[-1] if found else None
            else:
                path = self.save_checkpoint()
        return EditInterrupted(self.step, path, self.out_dir)

    def _step_with_hooks(self, i: int) -> tuple[dict[str, float], str, str]:
        """Iteration ``i``, its hook call and its periodic checkpoint; returns (losses, mode, guidance)."""
        every, total = self.config.edit.checkpoint_every, self.config.edit.iterations
        losses = self.iteration(i)
        _, mode, which = self._last
        self.hooks.gaussedit_iteration_end(
            step=self.step, losses=losses, mode=mode, guidance=which
        )
        if every and self.step % every == 0 and self.step < total:
            self.save_checkpoint()
        return losses, mode, which

    def run(self) -> EditResult:
        """Run the remaining iterations, then write the outputs (when there is an output folder).

        Raises:
            EditInterrupted: on Ctrl-C (or a KeyboardInterrupt from a hook), after writing a checkpoint.
            PluginFailure: a hook or a plugin component raised (one line naming it; see
                :mod:`gaussedit.edit.failures` for the checkpoint and the failed report).
        """
        created = self.out_dir is not None and not self.out_dir.exists()
        try:
            return self._run()
        except Exception as exc:
            failure = stop_run(self, exc, created_out_dir=created)
            if failure is exc:
                raise
            raise failure from exc

    def _run(self) -> EditResult:
        hooks = self.hooks
        for warning in self.setup_warnings:  # e.g. a model that runs at another resolution than its renders
            logger.warning("%s", warning)
        log_up_axis(self)  # the up axis and where it came from (a warning when an estimate is unsure)
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            run_folder.remove_stale_temporaries(self.out_dir)  # left by a killed write (--force, --resume)
        hooks.gaussedit_edit_start(
            config=self.config, scene=self.scene(), edited_count=self.n_edit, out_dir=self.out_dir
        )
        order = self.config.stages.order
        if "optimize" in order:
            self._optimize()
        later = [n for n in order if n in self.stages and n not in self.stage_steps and self.pending_refine is None]
        refine = "refine" in order and bool(self.config.refine.iterations)
        fresh = self.pending_refine is None and self.pending_stage is None and not self.stage_steps
        if self.out_dir is not None and (later or refine) and fresh:
            self.save_checkpoint()  # the end of stage 2: a crash in a later stage resumes from here
        for index, name in enumerate(order):
            if name in later:
                self._run_plugin_stage(index, name)
            elif name == "refine" and refine:
                self._refine()
        try:
            if self.out_dir is not None and self.refine_stage is None and not self.stage_steps:
                self.save_checkpoint()  # (a plugin stage's last checkpoint is the final state already)
            return self._finish()
        except KeyboardInterrupt:  # while writing outputs: the final checkpoint (if written) resumes to them
            found = run_folder.list_checkpoints(self.out_dir) if self.out_dir is not None else []
            raise EditInterrupted(self.step, found[-1] if found else None, self.out_dir) from None

    def _optimize(self) -> None:
        """Stage 2: the adaptive global-local SDS loop, from ``self.step`` to ``edit.iterations``."""
        cfg = self.config.edit
        with self.timer("adaptation"):
            self.adaptation = adapt_codecs(self)  # scene-adaptive codecs (a distilled tiny encoder), cached
        t_loop = time.perf_counter()
        bar = LoopProgress(cfg.iterations, start=self.step, enabled=self.show_progress, log_every=cfg.log_every)
        with bar, SigintGuard(enabled=self.out_dir is not None) as guard:
            for i in range(self.step, cfg.iterations):
                try:
                    if guard.requested:
                        raise KeyboardInterrupt
                    losses, mode, which = self._step_with_hooks(i)
                except KeyboardInterrupt:
                    raise self._interrupted() from None
                bar.update(self.step, losses["loss"], mode, which)
        self.timer.seconds["loop"] += time.perf_counter() - t_loop

    def _refine(self) -> None:
        """Stage 3: texture refinement (:class:`gaussedit.refine.stage.RefineStage`)."""
        with SigintGuard(enabled=self.out_dir is not None) as guard:
            try:
                self.refine_stage = RefineStage(self, resume=self.pending_refine)
                self.refine_stage.run(guard)
            except KeyboardInterrupt:
                path = self.refine_stage.save_checkpoint() if self.refine_stage is not None else None
                done = self.step + self.stage_offset + getattr(self.refine_stage, "step", 0)
                raise EditInterrupted(done, path, self.out_dir) from None

    def _run_plugin_stage(self, index: int, name: str) -> None:
        """Plugin stage ``name`` (``index`` in ``[stages] order``): restore it when resuming inside it, run it on an
        :class:`~gaussedit.edit.stages.EngineRunContext`, checkpoint at its end (or where Ctrl-C stopped it)."""
        stage = self.stages[name]
        if self.pending_stage is not None and self.pending_stage[0] == name:
            stage.restore(self.pending_stage[1])
            logger.info("resuming stage %s at step %d", name, self.pending_stage[1].step)
            self.pending_stage = None
        self.active_stage = name
        t0 = time.perf_counter()
        with SigintGuard(enabled=self.out_dir is not None) as guard:
            try:
                stage.run(EngineRunContext(self, name, index, guard))
            except KeyboardInterrupt:  # a second Ctrl-C: the stage's state may be half-way; keep its last checkpoint
                found = run_folder.list_checkpoints(self.out_dir) if self.out_dir is not None else []
                raise EditInterrupted(self.step + self.stage_offset, found[-1] if found else None, self.out_dir) from None
            state = stage.state()
            if guard.requested:
                path = self.save_stage_checkpoint(name, state)
                raise EditInterrupted(self.step + self.stage_offset + int(state.step), path, self.out_dir)
        self.timer.seconds[f"stage_{name}"] += time.perf_counter() - t0
        self.save_stage_checkpoint(name, state, done=True)
        self.stage_steps[name] = int(state.step)
        self.stage_reports[name] = stage.report()
        self.active_stage = None

    # ------------------------------------------------------------------ outputs
    def preview_cameras(self) -> Cameras:
        """The before/after views: the scene's cameras that see the ROI, else an orbit (gaussedit.edit.preview)."""
        return preview_cameras(self)

    @torch.no_grad()
    def render_views(self, scene: Gaussians, cameras: Cameras, *, chunk: int = 4) -> tuple[Tensor, Tensor]:
        """Renders (C, H, W, 3) and alphas (C, H, W, 1) of a scene over the edit background, no grad."""
        act = scene.to(self.device, self.dtype).render_inputs()
        outs = [self.rasterize([act], cameras[i : i + chunk]) for i in range(0, len(cameras), chunk)]
        return torch.cat([o[0][..., :3] for o in outs]).cpu(), torch.cat([o[1] for o in outs]).cpu()

    def _evaluate(self) -> dict[str, Any]:
        from gaussedit.edit.heldout_figures import edit_metrics, janus_figures

        ev = self.config.evaluation
        return (janus_figures(self) if ev.janus_marker else {}) | (edit_metrics(self) if ev.metrics else {})

    def _report(self, evaluation: dict[str, Any]) -> dict[str, Any]:
        cfg = self.config
        seconds = dict(self.timer.seconds)
        loop = seconds.get("loop", 0.0)
        split = {f"loop_{k}": seconds.get(f"loop_{k}", 0.0) for k in LOOP_PHASES}
        split["loop_other"] = max(0.0, loop - sum(split.values()))
        done = self.step - (self.resumed_from or 0)
        modes = self.loss_curve["mode"]
        components = {
            "renderer": ("renderer", cfg.renderer.name),
            "guidance": ("guidance", cfg.guidance.name),
            "view_sampler": ("view_sampler", cfg.view_sampler.name),
        }
        for role, ref in (("guidance_model", cfg.guidance), ("regularizer_model", cfg.regularizer)):
            if ref is not None and isinstance(ref.params.get("model"), str):
                components[role] = ("model", ref.params["model"])
        if cfg.regularizer is not None:
            components["regularizer"] = ("guidance", cfg.regularizer.name)
        if cfg.regularizer_views is not None:
            components["regularizer_views"] = ("view_sampler", cfg.regularizer_views.name)
        return {
            "gaussedit_run": REPORT_VERSION,
            "status": "finished",
            "pipeline": self.pipeline_label,
            "seed": cfg.seed,
            "roi": self.roi.to_spec(),
            "prompts": self.prompts.as_dict(),
            "concept": concept_summary(self.concept),
            "refine": self.refine_stage.report() if self.refine_stage is not None else None,
            "stages": {"order": list(cfg.stages.order)} | self.stage_reports,
            "export": {"mesh": str(self.mesh_file) if self.mesh_file else None},
            "scene": {
                "path": str(self.scene_path) if self.scene_path else None,
                "fingerprint": self.fingerprint,
                "count": len(self.input_scene),
                "sh_degree": self.sh_degree,
            },
            "versions": software_versions(components),
            "threads": {"torch": torch.get_num_threads()},
            "memory": {"peak_rss_gib": gib(process_peak_rss()), "available_gib_at_end": gib(available_memory())},
            "adaptation": self.adaptation,
            "counts": {
                "scene": len(self.input_scene),
                "inside_roi": self.split.n_inside,
                "outside_roi": self.split.n_outside,
                "edited_initial": self.n_edit_initial,
                "edited_final": self.n_edit,
                "output": len(self.untouched) + self.n_edit,
            },
            "iterations": {
                "total": cfg.edit.iterations,
                "resumed_from": self.resumed_from,
                "local_steps": modes.count("local"),
                "global_steps": modes.count("global"),
                "regularizer_steps": self.loss_curve["guidance"].count("regularizer"),
            },
            "timings_s": {k: round(v, 6) for k, v in {**seconds, **split}.items()},
            "iterations_per_second": round(done / loop, 4) if loop > 0 else None,
            "loss_curve": self.loss_curve,
            "evaluation": evaluation,
            "outputs": output_names(self, SCENE_FILE, BEFORE_FILE, AFTER_FILE),
            "up_axis": up_axis_report(self),
            "config": config_to_dict(cfg),
        }

    def _finish(self) -> EditResult:
        from gaussedit.io import save_scene
        from gaussedit.io.images import image_grid, save_png

        t0 = time.perf_counter()
        final = self.scene()
        if self.out_dir is not None:
            mesh = prepare_mesh(self)  # before any output: a degenerate mesh fails with nothing written
            save_scene(final, self.out_dir / SCENE_FILE)
            self.mesh_file = write_mesh(mesh, self.out_dir)
            cams = self.preview_cameras()
            columns = min(self.config.edit.preview.columns, len(cams))
            for name, g in ((BEFORE_FILE, self.input_scene), (AFTER_FILE, final)):
                images, _ = self.render_views(g, cams)
                save_png(image_grid(images, columns=columns), self.out_dir / name)
            write_turntable(self, final)  # turntable.mp4: input | edited (edit.preview.turntable)
        self.timer.seconds["outputs"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        evaluation = self._evaluate()
        self.timer.seconds["evaluation"] += time.perf_counter() - t0
        report = self._report(evaluation)
        if self.out_dir is not None:
            write_json(self.out_dir / REPORT_FILE, report)
            logger.info("edit finished: %s (report %s)", self.out_dir / SCENE_FILE, self.out_dir / REPORT_FILE)
        self.hooks.gaussedit_edit_end(scene=final, report=report, out_dir=self.out_dir)
        return EditResult(final, self.edited(), self.untouched, report, self.out_dir, self.roi)


# ---------------------------------------------------------------------------------------------- entry points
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
) -> EditResult:
    """Edit a scene: ROI -> initialization -> the adaptive global-local loop -> outputs.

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
    if out_dir is not None:
        in_place = run_dir is not None and Path(out_dir).resolve() == run_dir.resolve()
        check_out_dir(Path(out_dir), force=force, resuming=in_place)
    engine = EditEngine(
        scene,
        config,
        registry=registry,
        out_dir=Path(out_dir) if out_dir is not None else None,
        scene_path=Path(scene_path) if scene_path is not None else None,
        pipeline_label=pipeline_label or "config",
        progress=progress,
    )
    if data is not None:
        engine.restore(data)
    elif out_dir is not None and force:
        clean_out_dir(Path(out_dir))
    return engine.run()
