"""``gaussedit edit``'s scene set-up: read the SCENE argument (a file or a 3DGS training-output folder), decide the
up axis, and turn both into pipeline overrides.

The up axis (:func:`gaussedit.io.scene_source.detect_scene_up`) becomes ``view_sampler.up_axis`` (and
``regularizer_views.up_axis`` when the pipeline has that section), so the training views, the before/after
previews and the turntable all turn about it, unless the pipeline file or a ``--set`` names ``up_axis`` for
either sampler: that value is then the user's choice (source "user") and is applied to both. ``--up AXIS`` is the
user's choice too; it conflicts with a different explicit ``up_axis``. Where it came from goes to ``[scene]``
(``up_source``, ``up_confidence``, ``up_detail``), recorded in checkpoints and ``report.json``; the cameras that
came with the scene go to ``scene.cameras`` (the default preview views).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from gaussedit.errors import ConfigError
from gaussedit.scene.up_axis import UpAxisEstimate, check_up_axis, user_up_axis

logger = logging.getLogger(__name__)

SAMPLER_SECTIONS = ("view_sampler", "regularizer_views")
"""The pipeline sections whose ``up_axis`` the scene's up axis sets."""

DEFAULT_SAMPLER = "orbit"
"""``[view_sampler]``'s component when the pipeline has none (:class:`~gaussedit.edit.config.EditPipelineConfig`)."""


@dataclass
class SceneConfig:
    """What the command line found out about the input scene (``gaussedit edit``; :mod:`gaussedit.edit.scene_setup`).

    Attributes:
        cameras: the cameras file or folder that came with the scene (a 3DGS training output's ``cameras.json``,
            a ``transforms.json`` or COLMAP model beside it); ``""``: none. ``edit.preview.cameras = "auto"``
            previews from them.
        up_source: where ``view_sampler.up_axis`` came from: ``"cameras"``, ``"scene"`` (estimated), ``"default"``,
            ``"user"`` (``--up``, ``--set`` or the pipeline file); ``""``: not recorded (the Python API).
        up_confidence: the estimate's confidence in [0, 1], or None.
        up_detail: one clause on how it was found.
    """

    __pydantic_config__ = {"extra": "forbid"}

    cameras: str = ""
    up_source: Literal["", "cameras", "scene", "default", "user"] = ""
    up_confidence: float | None = None
    up_detail: str = ""


@dataclass(frozen=True)
class EditScene:
    """The scene of an edit, read and oriented.

    Attributes:
        gaussians: the loaded scene (CPU).
        file: the scene file that was read (a training output's newest ``point_cloud.ply``), recorded for
            ``--resume``.
        up: the up axis and where it came from.
        overrides: ``--set`` items that apply it (append them after the user's).
    """

    gaussians: Any
    file: Path
    up: UpAxisEstimate
    overrides: list[str]


def _sampler_name(section: Any) -> str | None:
    if isinstance(section, str):
        return section
    if isinstance(section, dict):
        name = section.get("name")
        return name if isinstance(name, str) else None
    return None


def _has_up_axis(kind_name: str | None) -> bool:
    """Whether a view sampler's config declares ``up_axis`` (orbit and ring do); unknown names: False (the engine
    reports them)."""
    if kind_name is None:
        return False
    from gaussedit.errors import PluginError
    from gaussedit.registry import Registry

    try:
        spec = Registry().spec("view_sampler", kind_name)
    except PluginError:
        return False
    return any(f.name == "up_axis" for f in dataclasses.fields(spec.config))


def explicit_up_axes(data: dict[str, Any]) -> dict[str, str]:
    """``{section: up_axis}`` for the sampler sections of a pipeline mapping (file plus ``--set``) that name one."""
    found = {}
    for key in SAMPLER_SECTIONS:
        section = data.get(key)
        if isinstance(section, dict) and "up_axis" in section:
            found[key] = str(section["up_axis"])
    return found


def prepare_edit_scene(
    scene: str | Path, pipeline: str | Path, overrides: list[str], up: str | None = None
) -> EditScene:
    """Load the scene and work out the up-axis overrides (see the module docstring). Logs nothing (the engine
    logs the up axis when the run starts), so a user error later still prints one line.

    Args:
        scene: the SCENE argument.
        pipeline: the ``--config`` pipeline (file or built-in name).
        overrides: the user's ``--set`` items (they are read, not changed).
        up: ``--up``: None or "auto" to use the pipeline's explicit value or the detected axis, else an axis.

    Raises:
        GaussEditError: a bad scene (file or folder), pipeline, ``--set`` item, axis, or cameras file, or ``--up``
            contradicting an explicit ``up_axis``.
    """
    from gaussedit.config import load_pipeline_mapping
    from gaussedit.io import load_scene
    from gaussedit.io.scene_source import detect_scene_up, resolve_scene_source

    data, label = load_pipeline_mapping(pipeline, overrides)
    explicit = explicit_up_axes(data)
    for key, value in explicit.items():
        check_up_axis(value, f"{label}: {key}.up_axis")
    if up not in (None, "auto"):
        check_up_axis(up, "--up")
        clash = {k: v for k, v in explicit.items() if v != up}
        if clash:
            key, value = next(iter(clash.items()))
            raise ConfigError(f"--up {up} contradicts {key}.up_axis = {value!r} (in {label} or --set); drop one")
    source = resolve_scene_source(scene)
    gaussians = load_scene(source.file)
    if up not in (None, "auto"):
        estimate = user_up_axis(up, "--up")
    elif explicit:
        key, value = next(iter(explicit.items()))
        estimate = user_up_axis(value, f"{key}.up_axis in the pipeline or --set")
    else:
        estimate = detect_scene_up(source, gaussians)
    return EditScene(gaussians, Path(source.file), estimate, _overrides(data, explicit, estimate, source.cameras))


def _overrides(data: dict[str, Any], explicit: dict[str, str], up: UpAxisEstimate, cameras: Path | None) -> list[str]:
    out = []
    for key in SAMPLER_SECTIONS:
        section = data.get(key)
        if key in explicit or section is False:
            continue
        if section is None:
            if key != "view_sampler":
                continue  # no [regularizer_views]: its iterations use [view_sampler]
            out.append(f'{key}.name="{DEFAULT_SAMPLER}"')
            name: str | None = DEFAULT_SAMPLER
        else:
            name = _sampler_name(section)
        if _has_up_axis(name):
            out.append(f'{key}.up_axis="{up.axis}"')
    if cameras is not None:
        out.append(f"scene.cameras={_toml_string(str(Path(cameras).resolve()))}")
    out.append(f'scene.up_source="{up.source}"')
    out.append(f"scene.up_confidence={float(up.confidence):.4f}")
    out.append(f"scene.up_detail={_toml_string(up.detail)}")
    return out


def _toml_string(text: str) -> str:
    """A TOML basic string literal of ``text`` (backslashes and quotes escaped)."""
    escaped = text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", " ")
    return f'"{escaped}"'


__all__ = ["EditScene", "explicit_up_axes", "prepare_edit_scene"]
