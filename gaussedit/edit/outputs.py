"""What a finished edit writes and returns: edited.ply, the previews, the mesh, the turntable, the evaluation and
``report.json`` (keys: :mod:`gaussedit.edit.report`), from the run's :class:`~gaussedit.edit.context.EditContext`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from gaussedit.config import config_to_dict
from gaussedit.edit.concept_setup import concept_summary
from gaussedit.edit.context import EditContext
from gaussedit.edit.export import prepare_mesh, write_mesh
from gaussedit.edit.optimize import LOOP_PHASES
from gaussedit.edit.preview import output_names, up_axis_report, write_turntable
from gaussedit.edit.recipe import model_fingerprints
from gaussedit.edit.report import REPORT_VERSION, software_versions, write_json
from gaussedit.memory import available_memory, gib, process_peak_rss
from gaussedit.run.folder import AFTER_FILE, BEFORE_FILE, LAYER_FILE, REPORT_FILE, SCENE_FILE
from gaussedit.scene.gaussians import Gaussians
from gaussedit.scene.roi import ROI

logger = logging.getLogger(__name__)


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


def _components(cfg: Any) -> dict[str, tuple[str, str]]:
    """role -> (kind, name) of every component the report's ``versions`` names."""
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
    return components


def run_report(ctx: EditContext, evaluation: dict[str, Any]) -> dict[str, Any]:
    """The run's report (``status`` "finished"; :mod:`gaussedit.edit.failures` marks a failed one)."""
    cfg = ctx.config
    seconds = dict(ctx.timer.seconds)
    loop = seconds.get("loop", 0.0)
    split = {f"loop_{k}": seconds.get(f"loop_{k}", 0.0) for k in LOOP_PHASES}
    split["loop_other"] = max(0.0, loop - sum(split.values()))
    done = ctx.step - (ctx.resumed_from or 0)
    modes = ctx.loss_curve["mode"]
    return {
        "gaussedit_run": REPORT_VERSION,
        "status": "finished",
        "pipeline": ctx.pipeline_label,
        "seed": cfg.seed,
        "roi": ctx.roi.to_spec(),
        "prompts": ctx.prompts.as_dict(),
        "concept": concept_summary(ctx.concept),
        "refine": ctx.refine_stage.report() if ctx.refine_stage is not None else None,
        "stages": {"order": list(cfg.stages.order)} | ctx.stage_reports,
        "export": {"mesh": str(ctx.mesh_file) if ctx.mesh_file else None},
        "scene": {
            "path": str(ctx.scene_path) if ctx.scene_path else None,
            "fingerprint": ctx.fingerprint,
            "count": len(ctx.input_scene),
            "sh_degree": ctx.sh_degree,
        },
        "versions": software_versions(_components(cfg)),
        "threads": {"torch": torch.get_num_threads()},
        "memory": {"peak_rss_gib": gib(process_peak_rss()), "available_gib_at_end": gib(available_memory())},
        "adaptation": ctx.adaptation,
        "counts": {
            "scene": len(ctx.input_scene),
            "inside_roi": ctx.split.n_inside,
            "outside_roi": ctx.split.n_outside,
            "edited_initial": ctx.n_edit_initial,
            "edited_final": ctx.n_edit,
            "output": len(ctx.untouched) + ctx.n_edit,
        },
        "iterations": {
            "total": cfg.edit.iterations,
            "resumed_from": ctx.resumed_from,
            "local_steps": modes.count("local"),
            "global_steps": modes.count("global"),
            "regularizer_steps": ctx.loss_curve["guidance"].count("regularizer"),
        },
        "timings_s": {k: round(v, 6) for k, v in {**seconds, **split}.items()},
        "iterations_per_second": round(done / loop, 4) if loop > 0 else None,
        "loss_curve": ctx.loss_curve,
        "evaluation": evaluation,
        "outputs": output_names(ctx, SCENE_FILE, BEFORE_FILE, AFTER_FILE),
        "up_axis": up_axis_report(ctx),
        "config": config_to_dict(cfg),
    }


RECIPE_VERSION = 1
"""The ``recipe`` entry of a layer file (``gaussedit edit --recipe`` reads it)."""


def edit_recipe(ctx: EditContext) -> dict[str, Any]:
    """How the edit was made, for its layer: the resolved pipeline, prompts, concept, seed, region, iterations,
    the models' and the scene's fingerprints, versions (``gaussedit edit --recipe`` reruns it)."""
    cfg = ctx.config
    return {
        "recipe": RECIPE_VERSION,
        "pipeline": ctx.pipeline_label,
        "config": config_to_dict(cfg),
        "prompts": ctx.prompts.as_dict(),
        "concept": concept_summary(ctx.concept),
        "seed": cfg.seed,
        "roi": ctx.roi.to_spec(),
        "iterations": cfg.edit.iterations,
        "models": model_fingerprints(ctx.guidance, ctx.regularizer),
        "scene": {"path": str(ctx.scene_path) if ctx.scene_path else None, "fingerprint": ctx.fingerprint,
                  "count": len(ctx.input_scene), "sh_degree": ctx.sh_degree},  # fmt: skip
        "versions": software_versions(_components(cfg)),
    }


def evaluate(ctx: EditContext) -> dict[str, Any]:
    """The ``[evaluation]`` figures on held-out views (:mod:`gaussedit.edit.heldout_figures`)."""
    from gaussedit.edit.heldout_figures import edit_metrics, janus_figures

    ev = ctx.config.evaluation
    return (janus_figures(ctx) if ev.janus_marker else {}) | (edit_metrics(ctx) if ev.metrics else {})


def finish_run(ctx: EditContext) -> EditResult:
    """Write the outputs (with a run folder), evaluate, build the report, call the end hook."""
    from gaussedit.io import save_scene
    from gaussedit.io.images import image_grid, save_png

    from gaussedit.io.layer_file import save_layer
    from gaussedit.scene.layer import EditLayer

    t0 = time.perf_counter()
    final = ctx.scene()
    if ctx.out_dir is not None:
        mesh = prepare_mesh(ctx)  # before any output: a degenerate mesh fails with nothing written
        layer = EditLayer.from_edit(ctx.input_scene, ctx.split.inside_mask, ctx.edited(), edit_recipe(ctx),
                                    result=final, source_fingerprint=ctx.fingerprint)  # fmt: skip
        save_layer(layer, ctx.out_dir / LAYER_FILE)
        if not ctx.layer_only:
            save_scene(final, ctx.out_dir / SCENE_FILE)
        ctx.mesh_file = write_mesh(mesh, ctx.out_dir)
        cams = ctx.preview_cameras()
        columns = min(ctx.config.edit.preview.columns, len(cams))
        for name, g in ((BEFORE_FILE, ctx.input_scene), (AFTER_FILE, final)):
            images, _ = ctx.render_views(g, cams)
            save_png(image_grid(images, columns=columns), ctx.out_dir / name)
        write_turntable(ctx, final)  # turntable.mp4: input | edited (edit.preview.turntable)
    ctx.timer.seconds["outputs"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    evaluation = evaluate(ctx)
    ctx.timer.seconds["evaluation"] += time.perf_counter() - t0
    report = run_report(ctx, evaluation)
    if ctx.out_dir is not None:
        write_json(ctx.out_dir / REPORT_FILE, report)
        logger.info("edit finished: %s (report %s)", ctx.out_dir / SCENE_FILE, ctx.out_dir / REPORT_FILE)
    ctx.hooks.gaussedit_edit_end(scene=final, report=report, out_dir=ctx.out_dir)
    return EditResult(final, ctx.edited(), ctx.untouched, report, ctx.out_dir, ctx.roi)
