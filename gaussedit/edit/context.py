"""The run context of an edit: everything a stage reads and changes, and the checkpoint of it.

:class:`EditContext` is built once per run by :class:`~gaussedit.edit.engine.EditEngine` and handed to every stage
(:mod:`gaussedit.edit.optimize`, :mod:`gaussedit.refine.stage`, plugin stages through
:class:`~gaussedit.edit.stages.StageRunContext`) and to the output writers (:mod:`gaussedit.edit.outputs`). It
holds:

* the inputs: the scene (on the run's device), its fingerprint, the ROI and its split, the prompts, the config;
* the built components (:class:`~gaussedit.edit.components.EditComponents`), the step renderer, the hook caller
  and the numerical guard;
* the state that changes: G_e's parameters (the optimised leaves, one per attribute), its extras, the Adam
  optimizer, the densification statistics, the step count, the loss curve, each stage's bookkeeping;
* timers, and what the report needs.

Tensors: ``params`` are G_e's raw fields (means (N, 3), log-scales (N, 3), wxyz quats (N, 4), opacity logits
(N,), sh0 (N, 1, 3), sh_rest (N, K-1, 3)), float on ``device``; ``untouched_act`` is G_n activated
(:meth:`~gaussedit.scene.gaussians.Gaussians.render_inputs`), detached.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.config import config_to_dict
from gaussedit.devices import check_device
from gaussedit.edit.components import build_components
from gaussedit.edit.concept_setup import concept_summary
from gaussedit.edit.config import EditPipelineConfig
from gaussedit.edit.densify import DensifyStats
from gaussedit.edit.initialize import initialize_edit
from gaussedit.edit.prompting import build_prompts
from gaussedit.edit.rendering import StepRenderer, scene_context, wants_scene_renders
from gaussedit.edit.stages import state_to_checkpoint
from gaussedit.edit.views import sampler_up_axis
from gaussedit.protocols import GuidanceContext
from gaussedit.registry import Registry
from gaussedit.registry.hooks_config import hook_settings, run_hook_manager
from gaussedit.run import checkpoint as ckpt
from gaussedit.run.interrupts import PhaseTimer
from gaussedit.run.numerics import NumericalGuard
from gaussedit.run.optim import LR_KEYS, adam_state, named_adam
from gaussedit.run.streams import STREAM_INIT, make_generator
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.gaussians import TENSOR_FIELDS, Gaussians
from gaussedit.scene.roi import resolve_roi, split_scene

logger = logging.getLogger(__name__)


class EditContext:
    """One edit's inputs, components and changing state (see the module docstring).

    Construction validates everything and writes nothing: the ROI, the prompts and every component (so a bad
    ROI, prompt or plugin fails before any heavy work or output folder), then the split and stage 1
    (initialization, :func:`~gaussedit.edit.initialize.initialize_edit`).

    Args:
        scene: the input scene (not modified).
        config: the validated pipeline.
        registry: where components come from (default: the installed entry points).
        out_dir: the run folder, or None for an in-memory run (no checkpoints, no files).
        scene_path: the scene's file, recorded in checkpoints and the report (lets ``--resume`` find it).
        pipeline_label: where the config came from, for the report.
        progress: show rich progress bars when stderr is a terminal.
        layer_only: write the edit's layer (``layer.safetensors``) and not the whole ``edited.ply``.
        recipe_models: a recipe's models (``--recipe``): the loaded ones must have their names and fingerprints
            (:func:`gaussedit.edit.recipe.check_recipe_models`, before the split logs anything).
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
        layer_only: bool = False,
        recipe_models: dict[str, dict[str, str]] | None = None,
    ) -> None:
        t0 = time.perf_counter()
        self.layer_only = layer_only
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
        # before the ROI split: a config mistake fails before any heavy work
        if recipe_models is None:
            self.components = c = build_components(config, self.registry, self.device, self.dtype)
        else:  # a recipe's models must be its own: checked once built, their loading logs held until then
            from gaussedit.edit.recipe import check_recipe_models, held_logs, model_fingerprints

            with held_logs():
                self.components = c = build_components(config, self.registry, self.device, self.dtype)
                check_recipe_models(recipe_models, model_fingerprints(c.guidance, c.regularizer))
        self.guidance, self.regularizer, self.refiner, self.concept = c.guidance, c.regularizer, c.refiner, c.concept
        self.view_sampler, self.regularizer_views = c.view_sampler, c.regularizer_views
        self.setup_warnings = c.warnings
        self.numerics = NumericalGuard.for_pipeline(config, "stage 2 (optimisation)", "edit.lr", LR_KEYS)
        self.hook_settings = hook_settings(self.registry, config.hooks)  # [hooks.*]: unknown names fail here
        self._hooks: Any = None
        if self.concept is not None:
            self.prompts = build_prompts(config.prompt, self.concept)
        self.background = torch.tensor(config.edit.background, device=self.device, dtype=self.dtype)
        self.renders = StepRenderer(c.renderer, self.background, self.sh_degree, self.timer, name=config.renderer.name)
        self.split = split_scene(self.input_scene, self.roi)
        init = initialize_edit(self.split, config.init, make_generator(config.seed, STREAM_INIT))
        self.untouched = init.untouched
        self.n_edit_initial = init.n_edit
        self.untouched_act = {k: v.detach() for k, v in self.untouched.render_inputs().items()}
        self.roi_tensors = {
            "object_center": self.roi.center.to(self.device, self.dtype),
            "object_half_extents": self.roi.half_extents.to(self.device, self.dtype),
            "object_rotation": self.roi.rotation.to(self.device, self.dtype),
            "up_axis": self.up_axis,
        }
        self.set_params(init.edited)
        self.optimizer = self.make_optimizer()
        self.step = 0  # SDS iterations done
        self.resumed_from: int | None = None
        self.loss_curve: dict[str, list[Any]] = {"step": [], "loss": [], "mode": [], "guidance": []}
        self.densify_stats = DensifyStats.zeros(self.n_edit, device=self.device)
        self.mutating = False  # inside an Adam step or densification: no consistent state to checkpoint
        self.mesh_file: Path | None = None
        self.refine_stage: Any = None  # stage 3 once it started (gaussedit.refine.stage.RefineStage)
        self.active_stage: str | None = None  # the plugin stage running now
        self.stage_steps: dict[str, int] = {}  # steps of each finished plugin stage
        self.stage_reports: dict[str, Any] = {}
        self.adaptation: dict[str, Any] = {}
        self.timer.seconds["setup"] += time.perf_counter() - t0

    # ------------------------------------------------------------------ components and facts
    @property
    def renderer(self) -> Any:
        """The run's renderer (the step renderer's; assigning swaps it there)."""
        return self.renders.renderer

    @renderer.setter
    def renderer(self, value: Any) -> None:
        self.renders.renderer = value

    @property
    def hooks(self) -> Any:
        """This run's hook caller: only the enabled hook plugins (built on first use; the registry's shared
        manager is left as it is)."""
        if self._hooks is None:
            self._hooks = run_hook_manager(self.registry, self.hook_settings)
        return self._hooks.hook

    @property
    def up_axis(self) -> str:
        """The scene's up axis, as the view sampler declares it (context key ``up_axis``)."""
        return sampler_up_axis(self.view_sampler)

    @property
    def stage_offset(self) -> int:
        """Steps of the finished plugin stages (checkpoint numbers count them after the SDS iterations)."""
        return sum(self.stage_steps.values())

    def scene_frame(self) -> tuple[Tensor, float]:
        """(centre (3,), radius) of the input scene's robust bounds (global steps with ``global_center = "scene"``)."""
        from gaussedit.scene.stats import robust_bounds

        center, extent = robust_bounds(self.input_scene)
        return center.to(self.dtype), max(float(extent.norm()) / 2, 1e-6)

    def context_for(
        self, mode: str, cameras: Cameras, guidance: Any = None, scene_renders: tuple[Tensor, Tensor] | None = None
    ) -> GuidanceContext:
        """Scene facts for ``guidance``: the ROI, plus the background colour (local, or a guidance that does not
        ask for more) or renders of G_n alone from the same cameras with their expected depth (global steps of a
        guidance whose ``context_keys`` name them, or of any when ``guidance`` is None; depth 0 where G_n covers
        under half a pixel). ``scene_renders``: G_n's RGB+ED renders and alphas when the step made them already."""
        context: Any = dict(self.roi_tensors)
        if not wants_scene_renders(self.config.edit, mode, guidance):
            context["background_color"] = self.background
            return context
        return context | scene_context(*(scene_renders or self.renders.scene_renders(cameras, self.untouched_act)))

    # ------------------------------------------------------------------ G_e
    @property
    def n_edit(self) -> int:
        return int(self.params["means"].shape[0])

    def set_params(self, edited: Gaussians) -> None:
        """Make G_e's tensors the optimised leaves."""
        self.params = {
            name: t.detach().to(self.device, self.dtype).clone().requires_grad_(True) for name, t in edited.tensors()
        }
        self.extras = {k: v.copy() for k, v in edited.extras.items()}

    def make_optimizer(self) -> torch.optim.Adam:
        """Adam with one parameter group per attribute of G_e (an empty SH block gets no group)."""
        lr = self.config.edit.lr
        names = [name for name in TENSOR_FIELDS if self.params[name].numel() > 0 or name != "sh_rest"]
        return named_adam(self.params, {name: getattr(lr, LR_KEYS[name]) for name in names})

    def edited(self) -> Gaussians:
        """G_e as it is now (detached copy)."""
        return Gaussians(**{k: v.detach().clone() for k, v in self.params.items()}, extras=dict(self.extras))

    def edit_render_inputs(self) -> dict[str, Tensor]:
        """G_e activated, differentiable in ``params``."""
        return Gaussians(**self.params).render_inputs()

    def replace_edited(self, edited: Gaussians) -> None:
        """Make ``edited`` the new G_e (a plugin stage's :meth:`~gaussedit.protocols.RunContext.set_edited`): fresh
        leaves, a fresh optimizer and densification statistics."""
        self.set_params(edited.to(self.device, self.dtype))
        self.optimizer = self.make_optimizer()
        self.densify_stats = DensifyStats.zeros(self.n_edit, device=self.device)

    def scene(self) -> Gaussians:
        """G_all = G_n ⊕ G_e as it is now (detached)."""
        return Gaussians.concat([self.untouched, self.edited()])

    # ------------------------------------------------------------------ rendering
    def rasterize(
        self, parts: list[dict[str, Tensor]], cameras: Cameras, *, render_mode: str = "RGB",
        background: Tensor | None = None, frozen_rows: int = 0,
    ) -> tuple[Tensor, Tensor]:
        """Render the concatenation of activated parts over a solid background (:meth:`StepRenderer.rasterize`).

        Returns:
            renders (C, H, W, 3 or 4), alphas (C, H, W, 1).
        """  # fmt: skip
        return self.renders.rasterize(parts, cameras, render_mode=render_mode, background=background,
                                      frozen_rows=frozen_rows)  # fmt: skip

    @torch.no_grad()
    def render_views(self, scene: Gaussians, cameras: Cameras, *, chunk: int = 4) -> tuple[Tensor, Tensor]:
        """Renders (C, H, W, 3) and alphas (C, H, W, 1) of a scene over the edit background, no grad, on the CPU."""
        act = scene.to(self.device, self.dtype).render_inputs()
        outs = [self.rasterize([act], cameras[i : i + chunk]) for i in range(0, len(cameras), chunk)]
        return torch.cat([o[0][..., :3] for o in outs]).cpu(), torch.cat([o[1] for o in outs]).cpu()

    def preview_cameras(self) -> Cameras:
        """The before/after views: the scene's cameras that see the ROI, else an orbit (gaussedit.edit.preview)."""
        from gaussedit.edit.preview import preview_cameras

        return preview_cameras(self)

    # ------------------------------------------------------------------ checkpoints
    def checkpoint_state(self) -> dict[str, Any]:
        """The JSON part of every checkpoint of this run (what resume checks and restores)."""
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
        return ckpt.CheckpointData(self.step, self.edited(), optimizer, buffers, self.checkpoint_state())

    def write_checkpoint(self, data: ckpt.CheckpointData) -> Path | None:
        """Write ``data`` into the run folder (keeping ``edit.keep_checkpoints``) and tell the hooks; no-op
        without an output folder."""
        if self.out_dir is None:
            return None
        path = ckpt.save_checkpoint(self.out_dir, data, keep=self.config.edit.keep_checkpoints)
        logger.debug("checkpoint %s", path)
        self.hooks.gaussedit_checkpoint(step=data.step, path=path)
        return path

    def save_checkpoint(self) -> Path | None:
        """Write a checkpoint of the current state (no-op without an output folder)."""
        return self.write_checkpoint(self.checkpoint_data()) if self.out_dir is not None else None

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
        return self.write_checkpoint(data)
