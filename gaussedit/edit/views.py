"""Which view sampler and render resolution each iteration uses, and the build-time checks of the view batches.

* Primary-guidance iterations draw their cameras from ``[view_sampler]`` and render at ``edit.resolution``.
* Regulariser iterations draw them from ``[regularizer_views]`` when the pipeline has one (e.g. ``ring``, the
  4-view rings an MVDream-like model is trained on), else from ``[view_sampler]``, and render at
  ``edit.regularizer.resolution`` when set, else at ``edit.resolution``. The sampler's cameras are rescaled to
  that resolution (intrinsics scaled, so the field of view is kept).

Components may carry a ``frames`` attribute (read with ``getattr(component, "frames", 1)``): a guidance whose
model takes F consecutive views per sample (``DiffusionModel.frames``) or a sampler that draws groups of F
cameras (``ring``). :func:`check_view_setup` refuses, before any heavy work, a batch size that is not a multiple
of every F in play, and a regulariser whose guidance is single-view (:func:`check_regularizer_multiview`).
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import torch

from gaussedit.cameras.camera import Cameras
from gaussedit.contracts import check_sampled_cameras, component_boundary
from gaussedit.edit.config import EditConfig, EditPipelineConfig
from gaussedit.errors import ConfigError

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext

logger = logging.getLogger(__name__)


def frames_of(component: Any) -> int:
    """The ``frames`` attribute of a guidance or view sampler (1 when it has none)."""
    return int(getattr(component, "frames", 1) or 1)


def sampler_up_axis(sampler: Any) -> str:
    """The world up axis of a view sampler (its ``config.up_axis``; "+z" when it declares none)."""
    return str(getattr(getattr(sampler, "config", None), "up_axis", "+z"))


def guidance_model_name(guidance: Any, fallback: str) -> str:
    """The name of the diffusion model behind a guidance (``guidance.model.name``), else ``fallback``."""
    name = getattr(getattr(guidance, "model", None), "name", None)
    return str(name) if name else fallback


def step_views(
    config: EditConfig, guidance: str, view_sampler: Any, regularizer_views: Any | None
) -> tuple[Any, tuple[int, int]]:
    """The view sampler and the (width, height) render resolution of an iteration.

    Args:
        config: the ``[edit]`` section.
        guidance: the step's guidance, "primary" or "regularizer" (:class:`~gaussedit.edit.schedule.StepPlan`).
        view_sampler: the ``[view_sampler]`` component.
        regularizer_views: the ``[regularizer_views]`` component, or None.
    """
    if guidance == "regularizer":
        sampler = regularizer_views if regularizer_views is not None else view_sampler
        resolution = config.regularizer.resolution or config.resolution
        return sampler, (int(resolution[0]), int(resolution[1]))
    return view_sampler, (int(config.resolution[0]), int(config.resolution[1]))


def step_cameras(ctx: "EditContext", mode: str, generator: torch.Generator, guidance: str = "primary") -> Cameras:
    """B training cameras for a local or global step of the primary guidance or the regulariser, from that step's
    view sampler at its render resolution (:func:`step_views`)."""
    views = ctx.config.edit.views
    center = ctx.roi.center.to(ctx.dtype)
    if mode == "local":
        scale = ctx.roi.radius_scale * views.local_radius_factor
    elif views.global_center == "roi":
        scale = ctx.roi.radius_scale * views.global_radius_factor
    else:
        center, scale = ctx.scene_frame()
    sampler, (width, height) = step_views(ctx.config.edit, guidance, ctx.view_sampler, ctx.regularizer_views)
    own = guidance == "regularizer" and ctx.regularizer_views is not None
    name = (ctx.config.regularizer_views if own else ctx.config.view_sampler).name
    batch = ctx.config.edit.batch_size
    with component_boundary("view_sampler", name):
        cams = check_sampled_cameras(sampler.sample(batch, center=center, radius_scale=scale, generator=generator),
                                     batch)  # fmt: skip
    if (cams.width, cams.height) != (width, height):
        cams = cams.resized(width, height)
    return cams


def check_regularizer_multiview(ref: Any, regularizer: Any) -> None:
    """Refuse a single-view regulariser: category-guided regularisation needs a multi-view (camera-conditioned)
    guidance, one whose ``multiview`` attribute is True.

    Args:
        ref: the ``[regularizer]`` section (a :class:`~gaussedit.config.ComponentRef`).
        regularizer: the built regulariser guidance.
    """
    if bool(getattr(regularizer, "multiview", False)):
        return
    model = ref.params.get("model")
    what = f"{ref.name!r} with model {model!r}" if isinstance(model, str) else repr(ref.name)
    raise ConfigError(
        f"regularizer: guidance {what} is single-view (multiview = False); category-guided regularization needs a "
        "multi-view model such as mock-multiview or mvdream-onnx; set regularizer = false to disable it"
    )


def check_view_setup(
    config: EditPipelineConfig,
    *,
    guidance: Any,
    regularizer: Any | None,
    view_sampler: Any,
    regularizer_views: Any | None,
) -> None:
    """Build-time checks of the view batches (the engine calls it right after building the components).

    Raises:
        ConfigError: the regulariser's guidance is single-view (``multiview`` False: category-guided
            regularisation is only meaningful with a camera-conditioned model), ``edit.batch_size`` is not a
            multiple of the ``frames`` of a guidance's model or of a view sampler, or ``[regularizer_views]`` has
            another up axis than ``[view_sampler]``.
    """
    if regularizer is not None and config.regularizer is not None:
        check_regularizer_multiview(config.regularizer, regularizer)
    batch = config.edit.batch_size
    guidances = [("guidance", config.guidance, guidance)]
    if regularizer is not None and config.regularizer is not None:
        guidances.append(("regularizer", config.regularizer, regularizer))
    for where, ref, component in guidances:
        frames = frames_of(component)
        if batch % frames:
            model = guidance_model_name(component, str(ref.params.get("model", ref.name)))
            raise ConfigError(
                f"{where}: model {model!r} takes {frames} views per sample (frames = {frames}) but edit.batch_size "
                f"is {batch}; set edit.batch_size to a multiple of {frames}"
            )
    samplers = [("view_sampler", config.view_sampler.name, view_sampler)]
    if regularizer_views is not None and config.regularizer_views is not None:
        samplers.append(("regularizer_views", config.regularizer_views.name, regularizer_views))
    for where, name, sampler in samplers:
        frames = frames_of(sampler)
        if batch % frames:
            raise ConfigError(
                f"{where}: view sampler {name!r} draws groups of {frames} cameras (frames = {frames}) but "
                f"edit.batch_size is {batch}; set edit.batch_size to a multiple of {frames}"
            )
    if regularizer_views is not None:
        up, reg_up = sampler_up_axis(view_sampler), sampler_up_axis(regularizer_views)
        if up != reg_up:
            raise ConfigError(
                f"regularizer_views.up_axis is {reg_up!r} but view_sampler.up_axis is {up!r}; the scene has one "
                "up axis: set both to the same"
            )
    if regularizer is not None:
        model_frames = frames_of(regularizer)
        sampler = regularizer_views if regularizer_views is not None else view_sampler
        if model_frames > 1 and frames_of(sampler) != model_frames:
            logger.warning(
                "the regularizer's model takes rings of %d views but its cameras come from a sampler that draws "
                "groups of %d; set [regularizer_views] name = \"ring\", frames = %d",
                model_frames, frames_of(sampler), model_frames,
            )  # fmt: skip
