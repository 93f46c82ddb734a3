"""The components of an edit, built from its pipeline through the registry, in the order that fails fastest.

Every component is built before the scene is split or initialised, so a config mistake (an unknown name, a bad
parameter, a concept file that is not one) is one line before any heavy work. One resolution truth: a model "from
the export" runs at its steps' render size (:mod:`gaussedit.edit.resolution`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch

from gaussedit.concepts.concept import Concept
from gaussedit.edit.concept_setup import apply_concept, build_concept
from gaussedit.edit.config import EditPipelineConfig
from gaussedit.edit.resolution import mismatch_warning, resolution_from_pipeline, with_render_resolution
from gaussedit.edit.views import check_view_setup
from gaussedit.registry import BuildContext, Registry


@dataclass
class EditComponents:
    """What an edit's pipeline names, built.

    Attributes:
        renderer, guidance, view_sampler: the run's renderer, primary guidance (with the concept applied) and view
            sampler.
        regularizer, regularizer_views: the category-guided regulariser's guidance and view sampler, or None.
        refiner: stage 3's target maker (the concept applied), or None.
        concept: the image prompt's learned concept, or None.
        stages: the plugin stages of ``[stages] order``, by name.
        warnings: set-up warnings to log when the run starts (after every input check), e.g. a model that runs at
            another resolution than its renders.
    """

    renderer: Any
    guidance: Any
    view_sampler: Any
    regularizer: Any = None
    regularizer_views: Any = None
    refiner: Any = None
    concept: Concept | None = None
    stages: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def build_components(
    config: EditPipelineConfig, registry: Registry, device: torch.device, dtype: torch.dtype
) -> EditComponents:
    """Build every component of ``config`` (one-line errors naming the pipeline key)."""
    cfg, reg = config, registry
    ctx = BuildContext(registry=reg, device=device, dtype=dtype)
    concept = build_concept(cfg, reg, ctx)  # first: a bad concept file is refused before any model is loaded
    renderer = reg.create("renderer", cfg.renderer.name, cfg.renderer.params, ctx, where="renderer")
    sizes = {"guidance": tuple(cfg.edit.resolution),
             "regularizer": tuple(cfg.edit.regularizer.resolution or cfg.edit.resolution)}  # fmt: skip
    warnings: list[str] = []

    def guidance(role: str, ref: Any, key: str) -> Any:
        params = with_render_resolution(reg, ref.params, sizes[role])
        built = reg.create("guidance", ref.name, params, ctx, where=role)
        if resolution_from_pipeline(reg, ref.params):
            warnings.append(mismatch_warning(role, built, sizes[role], key) or "")
        return built

    primary = guidance("guidance", cfg.guidance, "edit.resolution")
    regularizer = None
    if cfg.regularizer is not None:
        key = "edit.regularizer.resolution" if cfg.edit.regularizer.resolution else "edit.resolution"
        regularizer = guidance("regularizer", cfg.regularizer, key)
    view_sampler = reg.create("view_sampler", cfg.view_sampler.name, cfg.view_sampler.params, ctx,
                              where="view_sampler")  # fmt: skip
    refiner = None
    if cfg.refiner is not None:  # stage 3's target maker, sharing the loaded model through ctx's cache
        size = tuple(cfg.refine.resolution or cfg.edit.resolution)
        params = with_render_resolution(reg, cfg.refiner.params, size)  # the guidance's model, shared if equal
        refiner = reg.create("refiner", cfg.refiner.name, params, ctx, where="refiner")
    if concept is not None:
        primary = apply_concept(primary, concept)
        if refiner is not None:
            refiner = apply_concept(refiner, concept)
    regularizer_views = None
    if (views := cfg.regularizer_views) is not None:
        regularizer_views = reg.create("view_sampler", views.name, views.params, ctx, where="regularizer_views")
    check_view_setup(cfg, guidance=primary, regularizer=regularizer, view_sampler=view_sampler,
                     regularizer_views=regularizer_views)  # fmt: skip
    stages = {
        name: reg.create("stage", name, dict(cfg.stages.params.get(name, {})), ctx, where=f"stages.params.{name}")
        for name in cfg.stages.plugin_stages()
    }
    return EditComponents(renderer, primary, view_sampler, regularizer, regularizer_views, refiner, concept, stages,
                          [w for w in warnings if w])  # fmt: skip
