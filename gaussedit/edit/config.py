"""The edit pipeline's config: what a pipeline TOML file (``gaussedit/pipelines/*.toml``) holds.

Top-level keys of a pipeline file and the dataclass that validates each (all strict, see
:func:`gaussedit.config.validate_dataclass`)::

    description = "..."          # free text
    seed = 0                     # every random draw of the run derives from it
    device = "cpu"
    roi = "box:-1,-1,0,1,1,2"    # or a table, e.g. { type = "sphere", center = [0, 0, 1], radius = 1 }

    [renderer]      name = "cpu" ...            # ComponentRef, kind "renderer"
    [guidance]      name = "sds" ...            # ComponentRef, kind "guidance" (the primary guidance)
    [regularizer]   name = "sds" ...            # optional ComponentRef, kind "guidance" (category-guided)
    [view_sampler]  name = "orbit" ...          # ComponentRef, kind "view_sampler"
    [regularizer_views] name = "ring" ...       # optional ComponentRef, kind "view_sampler" (regulariser steps)
    [concept]       path = "concept.safetensors" # optional ComponentRef, kind "concept" (a path alone: "file")
    [refiner]       name = "sdedit" ...         # optional ComponentRef, kind "refiner" (stage 3's targets)
    [refine]        ...                         # RefineConfig (stage 3: texture refinement; iterations 0 = off)
    [export]        ...                         # ExportConfig (mesh export of the edited object)
    [init]          ...                         # InitConfig (gaussedit.edit.initialize)
    [prompt]        ...                         # PromptConfig
    [edit]          ...                         # EditConfig (+ [edit.lr], [edit.timesteps], [edit.regularizer],
                                                #   [edit.views], [edit.preview], [edit.densify])
    [evaluation]    ...                         # EvaluationConfig
    [scene]         ...                         # SceneConfig (set by `gaussedit edit`: the scene's cameras, and
                                                #   where view_sampler.up_axis came from)
    [stages]        order = [...] ...           # StagesConfig (gaussedit.edit.stages: the run's sequence, plugin
                                                #   stages and their [stages.params.NAME] tables)

:func:`load_edit_config` reads a file or built-in pipeline, applies ``--set`` overrides and the CLI's
``--roi/--prompt/--seed/--iterations`` flags, validates, and checks the value ranges (:func:`check_edit_config`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Literal, Mapping

from gaussedit.config import ComponentRef, load_pipeline_mapping, normalize_components, validate_dataclass
from gaussedit.config.validate import check_finite
from gaussedit.devices import check_device
from gaussedit.edit.densify import DensifyConfig
from gaussedit.edit.export import ExportConfig
from gaussedit.edit.heldout_figures import EvaluationConfig
from gaussedit.edit.initialize import InitConfig, validate_init_config
from gaussedit.edit.preview import PreviewConfig
from gaussedit.edit.prompting import PromptConfig
from gaussedit.edit.scene_setup import SceneConfig
from gaussedit.edit.stages import StagesConfig, check_stages
from gaussedit.errors import ConfigError
from gaussedit.refine.stage import RefineConfig
from gaussedit.registry.hooks_config import check_hooks_section
from gaussedit.render.budget import check_image_size
from gaussedit.render.errors import RenderInputError
from gaussedit.run.optim import LearningRates

MAX_LEARNING_RATE = 1e3
"""Largest learning rate accepted (Adam steps are about lr in size; far beyond it float32 parameters overflow)."""

COMPONENT_KEYS = ("renderer", "guidance", "regularizer", "view_sampler", "regularizer_views", "concept", "refiner")
"""Top-level sections that name a component (``name`` + parameters)."""

# Nested tables reject unknown keys even where the strict key check cannot see them (inside ``X | None``).
_FORBID_EXTRA = {"extra": "forbid"}


@dataclass
class TimestepSchedule:
    """Piecewise-constant SDS timestep range: ``ranges[k]`` applies from ``milestones[k-1]`` (0-based iteration)
    up to ``milestones[k]``; ranges are fractions of the model's training timesteps.

    The default is the paper's: t ~ U[0.02, 0.98] for iterations 0-599, then U[0.02, 0.55].
    """

    __pydantic_config__ = _FORBID_EXTRA

    milestones: list[int] = field(default_factory=lambda: [600])
    ranges: list[tuple[float, float]] = field(default_factory=lambda: [(0.02, 0.98), (0.02, 0.55)])


@dataclass
class PiecewiseValue:
    """A piecewise-constant number over iterations: ``values[k]`` from ``milestones[k-1]`` to ``milestones[k]``."""

    __pydantic_config__ = _FORBID_EXTRA

    milestones: list[int] = field(default_factory=list)
    values: list[float] = field(default_factory=lambda: [0.5])


@dataclass
class RegularizerSchedule:
    """When the category-guided regulariser replaces the primary guidance for an iteration.

    Attributes:
        mode: ``"alternate"``: iteration i (0-based) uses the regulariser when ``(i - start) % every == every - 1``
            (``every = 2`` alternates 1:1, ``every = 3`` gives primary, primary, regulariser, ...);
            ``"probability"``: with probability ``probability`` (a seeded draw per iteration);
            ``"windows"``: inside any ``[begin, end)`` iteration window of ``windows``.
        every, probability, windows: the parameters of the modes.
        start, stop: the regulariser is only used for ``start <= i < stop`` (``stop = None``: to the end).
        view: which renders the regulariser sees: ``"local"`` (G_e alone, around the ROI, as an object-centric
            multi-view model expects), ``"global"`` (the whole scene) or ``"adaptive"`` (the same
            local/global draw as the primary guidance).
        resolution: (width, height) of the regulariser's renders (e.g. [256, 256] for MVDream); None: the same
            as ``edit.resolution``.
    """

    __pydantic_config__ = _FORBID_EXTRA

    mode: Literal["alternate", "probability", "windows"] = "alternate"
    every: int = 2
    probability: float = 0.5
    windows: list[tuple[int, int]] = field(default_factory=list)
    start: int = 0
    stop: int | None = None
    view: Literal["local", "global", "adaptive"] = "local"
    resolution: tuple[int, int] | None = None


@dataclass
class ViewConfig:
    """Where the training cameras look (the view sampler draws distances as multiples of a radius scale).

    Attributes:
        local_radius_factor: local steps: cameras around the ROI centre, radius scale = factor x ROI radius scale.
        global_center: global steps: ``"roi"`` (cameras around the ROI centre at a larger distance, so the edited
            object stays in frame with its surroundings visible) or ``"scene"`` (around the scene's robust
            centre, radius scale = half the scene's robust extent).
        global_radius_factor: ``global_center = "roi"``: radius scale = factor x ROI radius scale.
    """

    __pydantic_config__ = _FORBID_EXTRA

    local_radius_factor: float = 1.0
    global_center: Literal["roi", "scene"] = "roi"
    global_radius_factor: float = 1.6


@dataclass
class EditConfig:
    """The optimisation loop.

    Attributes:
        iterations: optimisation steps (the paper: 1200).
        batch_size: views per step (B).
        p_local: probability that a step renders G_e alone with the local prompt (else G_all with the global
            prompt); ``1.0`` is local-only.
        p_local_schedule: optional piecewise-constant p over iterations, replacing ``p_local``.
        resolution: (width, height) of the training renders.
        background: RGB in [0, 1] behind the renders.
        lr: Adam learning rates per attribute.
        timesteps: the piecewise SDS timestep range.
        regularizer: when the category-guided regulariser is used (if the pipeline has one).
        views: camera placement for local and global steps.
        scene_context: on global steps of a guidance that asks for them (its ``context_keys``; the mock
            denoisers do, real models do not), render the untouched Gaussians G_n alone from the same cameras (no
            grad) and pass them with their depth as ``background_images``/``background_depths``; false never
            renders them.
        checkpoint_every: write a checkpoint every K iterations (0: only at the end and on Ctrl-C).
        keep_checkpoints: how many of the newest checkpoints to keep.
        log_every: log a line every N iterations when no progress bar is shown.
        preview: the before/after preview grids and the turntable.
        densify: optional densify/prune of G_e.
    """

    __pydantic_config__ = _FORBID_EXTRA

    iterations: int = 1200
    batch_size: int = 4
    p_local: float = 0.5
    p_local_schedule: PiecewiseValue | None = None
    resolution: tuple[int, int] = (64, 64)
    background: tuple[float, float, float] = (1.0, 1.0, 1.0)
    lr: LearningRates = field(default_factory=LearningRates)
    timesteps: TimestepSchedule = field(default_factory=TimestepSchedule)
    regularizer: RegularizerSchedule = field(default_factory=RegularizerSchedule)
    views: ViewConfig = field(default_factory=ViewConfig)
    scene_context: bool = True
    checkpoint_every: int = 100
    keep_checkpoints: int = 2
    log_every: int = 50
    preview: PreviewConfig = field(default_factory=PreviewConfig)
    densify: DensifyConfig = field(default_factory=DensifyConfig)


@dataclass
class EditPipelineConfig:
    """A whole edit pipeline (see the module docstring for the file layout).

    ``regularizer_views`` is the view sampler of the iterations where the regulariser runs (e.g. ``ring`` for an
    MVDream-like model); None: those iterations use ``view_sampler`` too.
    """

    __pydantic_config__ = _FORBID_EXTRA

    renderer: ComponentRef
    guidance: ComponentRef
    description: str = ""
    seed: int = 0
    device: str = "cpu"
    roi: str | dict[str, Any] | None = None
    regularizer: ComponentRef | None = None
    view_sampler: ComponentRef = field(default_factory=lambda: ComponentRef("orbit"))
    regularizer_views: ComponentRef | None = None
    concept: ComponentRef | None = None
    refiner: ComponentRef | None = None
    init: InitConfig = field(default_factory=InitConfig)
    prompt: PromptConfig = field(default_factory=PromptConfig)
    edit: EditConfig = field(default_factory=EditConfig)
    evaluation: EvaluationConfig = field(default_factory=EvaluationConfig)
    refine: RefineConfig = field(default_factory=RefineConfig)
    export: ExportConfig = field(default_factory=ExportConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    stages: StagesConfig = field(default_factory=StagesConfig)
    hooks: dict[str, dict[str, Any]] = field(default_factory=dict)
    """``[hooks.NAME]`` per hook plugin: ``enabled = false`` turns it off for the run; other keys are its
    parameters (checked against the plugin's CONFIG when the engine starts; see docs/hooks.md)."""


# ---------------------------------------------------------------------------------------------------- loading
_ARTICLE_RE = re.compile(r"^\s*(?:a|an)\s+", re.IGNORECASE)


def object_from_prompt(text: str) -> str:
    """The ``OBJECT`` text of a ``--prompt``: surrounding spaces and one leading "a"/"an" removed.

    "a red sphere" -> "red sphere", "an V* owl" -> "V* owl", "red sphere" -> "red sphere". The templates add
    the article back ("a OBJECT" -> "a red sphere"), so a prompt works with or without one.
    """
    stripped = _ARTICLE_RE.sub("", text.strip(), count=1).strip()
    return " ".join(stripped.split())


def load_edit_config(
    source: str | Path,
    overrides: Iterable[str] = (),
    *,
    roi: str | None = None,
    prompt: str | None = None,
    seed: int | None = None,
    iterations: int | None = None,
) -> EditPipelineConfig:
    """Read, override and validate a pipeline.

    Args:
        source: a ``.toml`` file or a built-in pipeline name (``mock``, ...).
        overrides: ``--set KEY.PATH=VALUE`` items, applied in order.
        roi, prompt, seed, iterations: the CLI's flags; applied after ``overrides`` (the flags win). ``prompt``
            sets ``prompt.object`` through :func:`object_from_prompt`.

    Raises:
        ConfigError: one line, prefixed by the pipeline's label, naming the bad key.
    """
    data, label = load_pipeline_mapping(source, overrides)
    if roi is not None:
        data["roi"] = roi
    if prompt is not None:
        section = data.setdefault("prompt", {})
        if not isinstance(section, dict):
            raise ConfigError(f"{label}: prompt must be a table to set prompt.object from --prompt")
        section["object"] = object_from_prompt(prompt)
    if seed is not None:
        data["seed"] = seed
    if iterations is not None:
        section = data.setdefault("edit", {})
        if not isinstance(section, dict):
            raise ConfigError(f"{label}: edit must be a table to set edit.iterations from --iterations")
        section["iterations"] = iterations
    return edit_config_from_mapping(data, label)


def edit_config_from_mapping(data: Mapping[str, Any], label: str = "pipeline") -> EditPipelineConfig:
    """Validate a pipeline mapping in the TOML layout (flat component tables)."""
    data = dict(data)
    concept = data.get("concept")
    if isinstance(concept, Mapping) and "name" not in concept and "path" in concept:
        data["concept"] = {"name": "file", **concept}  # [concept] path = "..." is the built-in "file" plugin
    try:
        check_finite(data)  # on the tables as written, so the message quotes the user's path
        normalized = normalize_components(data, COMPONENT_KEYS)
        config = validate_dataclass(EditPipelineConfig, normalized)
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}") from None
    check_edit_config(config, label)
    return config


def edit_config_from_dict(data: Mapping[str, Any], label: str = "stored config") -> EditPipelineConfig:
    """Rebuild a config from :func:`gaussedit.config.config_to_dict` output (checkpoints, run reports)."""
    try:
        config = validate_dataclass(EditPipelineConfig, dict(data))
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}") from None
    check_edit_config(config, label)
    return config


def _fail(label: str, key: str, message: str) -> None:
    raise ConfigError(f"{label}: {key}: {message}")


def _check_rates(label: str, prefix: str, rates: Mapping[str, float]) -> None:
    for name, value in rates.items():
        if not 0 <= value <= MAX_LEARNING_RATE:
            _fail(label, f"{prefix}.{name}", f"must be in [0, {MAX_LEARNING_RATE:g}], got {value}")


def _check_milestones(label: str, key: str, milestones: list[int], n_values: int, what: str) -> None:
    if n_values != len(milestones) + 1:
        _fail(label, key, f"{len(milestones)} milestones need {len(milestones) + 1} {what}, got {n_values}")
    if any(m < 1 for m in milestones) or any(b <= a for a, b in zip(milestones, milestones[1:])):
        _fail(label, f"{key}.milestones", f"must be positive and strictly increasing, got {milestones}")


def check_edit_config(config: EditPipelineConfig, label: str = "pipeline") -> None:
    """Value-range checks the type validation cannot express; raises :class:`ConfigError` on the first."""
    check_stages(config.stages, label)
    e = config.edit
    if e.iterations < 1:
        _fail(label, "edit.iterations", f"must be at least 1, got {e.iterations}")
    if e.batch_size < 1:
        _fail(label, "edit.batch_size", f"must be at least 1, got {e.batch_size}")
    if not 0.0 <= e.p_local <= 1.0:
        _fail(label, "edit.p_local", f"is a probability in [0, 1], got {e.p_local}")
    if e.p_local_schedule is not None:
        s = e.p_local_schedule
        _check_milestones(label, "edit.p_local_schedule", s.milestones, len(s.values), "values")
        if any(not 0.0 <= v <= 1.0 for v in s.values):
            _fail(label, "edit.p_local_schedule.values", f"are probabilities in [0, 1], got {s.values}")
    if min(e.resolution) < 8:
        _fail(label, "edit.resolution", f"(width, height) must be at least 8 pixels each, got {list(e.resolution)}")
    if any(not 0.0 <= c <= 1.0 for c in e.background):
        _fail(label, "edit.background", f"is an RGB colour in [0, 1], got {list(e.background)}")
    _check_rates(label, "edit.lr", vars(e.lr))
    t = e.timesteps
    _check_milestones(label, "edit.timesteps", t.milestones, len(t.ranges), "ranges")
    for lo, hi in t.ranges:
        if not 0.0 <= lo < hi <= 1.0:
            _fail(label, "edit.timesteps.ranges", f"each range must satisfy 0 <= lo < hi <= 1, got [{lo}, {hi}]")
    r = e.regularizer
    if r.every < 1:
        _fail(label, "edit.regularizer.every", f"must be at least 1, got {r.every}")
    if not 0.0 <= r.probability <= 1.0:
        _fail(label, "edit.regularizer.probability", f"is a probability in [0, 1], got {r.probability}")
    if any(not 0 <= a < b for a, b in r.windows):
        _fail(label, "edit.regularizer.windows", f"each window is [begin, end) with 0 <= begin < end, got {r.windows}")
    if r.resolution is not None and min(r.resolution) < 8:
        _fail(label, "edit.regularizer.resolution", f"(width, height) must be at least 8 pixels each, got "
              f"{list(r.resolution)}; or null for edit.resolution")  # fmt: skip
    if e.checkpoint_every < 0 or e.keep_checkpoints < 1:
        _fail(label, "edit.checkpoint_every", "must be >= 0 and edit.keep_checkpoints >= 1")
    if e.views.local_radius_factor <= 0 or e.views.global_radius_factor <= 0:
        _fail(label, "edit.views", "radius factors must be positive")
    p = e.preview
    if p.views < 1 or p.width < 8 or p.height < 8 or p.columns < 1:
        _fail(label, "edit.preview", "needs at least 1 view, 1 column and 8x8 pixels")
    if p.turntable and (p.turntable_frames < 1 or not p.turntable_fps > 0):
        _fail(label, "edit.preview", "turntable_frames must be at least 1 and turntable_fps positive")
    if p.turntable and not _has_ffmpeg():
        _fail(label, "edit.preview.turntable", "turntable.mp4 needs the imageio-ffmpeg package (pip install "
              "imageio-ffmpeg); or set edit.preview.turntable=false")  # fmt: skip
    sc = config.scene
    if sc.up_confidence is not None and not 0.0 <= sc.up_confidence <= 1.0:
        _fail(label, "scene.up_confidence", f"is a confidence in [0, 1], got {sc.up_confidence}")
    d = e.densify
    if d.enabled and (d.every < 1 or d.max_gaussians < 1):
        _fail(label, "edit.densify", "every and max_gaussians must be at least 1")
    if config.evaluation.rings < 1 or config.evaluation.resolution < 8:
        _fail(label, "evaluation", "rings must be at least 1 and resolution at least 8")
    if config.evaluation.metrics and not config.evaluation.prompt_original.strip():
        _fail(
            label, "evaluation.prompt_original", "is needed by evaluation.metrics: what the input shows, e.g. 'a blue cube'"
        )
    if config.evaluation.metric_views < 1:
        _fail(label, "evaluation.metric_views", f"must be at least 1, got {config.evaluation.metric_views}")
    _check_refine(config, label)
    _check_image_memory(config, label)
    try:
        check_hooks_section(config.hooks)
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}") from None
    try:
        validate_init_config(config.init)
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}") from None
    try:
        check_device(config.device)
    except ConfigError as exc:
        raise ConfigError(f"{label}: {exc}") from None


def _has_ffmpeg() -> bool:
    from gaussedit.io.video import has_ffmpeg

    return has_ffmpeg()


def _check_image_memory(config: EditPipelineConfig, label: str) -> None:
    """Every render size of the pipeline against the memory its buffers need (:mod:`gaussedit.render.budget`)."""
    e, r = config.edit, config.refine
    sizes = [("edit.resolution", e.resolution, e.batch_size), ("edit.preview", (e.preview.width, e.preview.height), 1)]
    if e.regularizer.resolution is not None:
        sizes.append(("edit.regularizer.resolution", e.regularizer.resolution, e.batch_size))
    if r.iterations and r.resolution is not None:
        sizes.append(("refine.resolution", r.resolution, r.batch_size))
    for key, (width, height), views in sizes:
        try:
            check_image_size(int(width), int(height), cameras=int(views), what="the image size")
        except RenderInputError as exc:
            _fail(label, key, str(exc))


def _check_refine(config: EditPipelineConfig, label: str) -> None:
    r = config.refine
    if r.iterations < 0:
        _fail(label, "refine.iterations", f"must be >= 0 (0 turns refinement off), got {r.iterations}")
    if r.iterations and config.refiner is None:
        _fail(label, "refine.iterations", "needs a [refiner] section (e.g. name = \"sdedit\") to make the targets")
    if r.views < 1 or r.batch_size < 1 or r.heldout_views < 0:
        _fail(label, "refine", "views and batch_size must be at least 1, heldout_views at least 0")
    if r.strength is not None and not 0.0 < r.strength <= 1.0:
        _fail(label, "refine.strength", f"is an SDEdit strength in (0, 1], got {r.strength}")
    if r.resolution is not None and min(r.resolution) < 8:
        _fail(label, "refine.resolution", f"(width, height) must be at least 8 pixels each, got {list(r.resolution)}")
    if r.refresh_every < 0 or r.refresh_count < 0 or not 0.0 <= r.ssim_weight <= 1.0:
        _fail(label, "refine", "refresh_every and refresh_count must be >= 0 and ssim_weight in [0, 1]")
    bad = [a for a in r.attributes if a not in ("means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest")]
    if bad or not r.attributes:
        _fail(label, "refine.attributes", f"name Gaussian fields (sh_dc, sh_rest, opacity_logits, ...), got {r.attributes}")
    if r.mesh_resolution < 8 or config.export.resolution < 8 or r.texture_size < 4:
        _fail(label, "refine.mesh_resolution", "mesh grids need at least 8 cells a side and textures 4 pixels")
    _check_rates(label, "refine.lr", vars(r.lr))
    _check_rates(label, "refine", {"mesh_lr": r.mesh_lr})
    if r.checkpoint_every < 0:
        _fail(label, "refine.checkpoint_every", f"must be >= 0, got {r.checkpoint_every}")
