"""Where a SCENE argument's file and cameras come from, and its up axis.

A SCENE argument is a scene file or a 3DGS training-output folder (:mod:`gaussedit.io.training_output`).
Cameras **come with a scene** when they are:

* the training output's ``cameras.json`` (for the folder, or for any ``ROOT/point_cloud/iteration_N/
  point_cloud.ply`` file inside it); without one, the COLMAP model or ``transforms.json`` at ``cfg_args``'s
  ``source_path`` when that folder exists here;
* beside the scene file: ``cameras.json`` (INRIA), ``transforms.json`` / ``transforms_train.json`` (NeRF), or a
  COLMAP model (``sparse/0``, ``sparse``, or the folder itself).

:func:`detect_scene_up` is what ``gaussedit info``, ``render``, ``edit`` and ``ui`` call for the up axis: the
user's ``--up`` when not ``auto``, else these cameras (mean up vector), else the scene estimate
(:mod:`gaussedit.scene.up_axis`).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from gaussedit.errors import CameraFormatError
from gaussedit.io._common import PathLike
from gaussedit.io.training_output import TrainingOutput, find_training_output, training_output_of_file

logger = logging.getLogger(__name__)

SIBLING_CAMERA_FILES = ("cameras.json", "transforms.json", "transforms_train.json")
"""Camera files looked for beside a scene file, in this order (then a COLMAP model)."""


@dataclass(frozen=True)
class SceneSource:
    """A SCENE argument, resolved.

    Attributes:
        path: the argument as given.
        file: the scene file to read (a training output's newest ``point_cloud.ply``, or ``path``; a SOG folder
            stays a folder).
        cameras: the cameras file or folder that came with the scene, or None.
        training: the training output the scene belongs to, or None.
    """

    path: Path
    file: Path
    cameras: Path | None
    training: TrainingOutput | None

    def describe(self) -> dict[str, Any]:
        """JSON-ready facts for ``gaussedit info``: the file read, the cameras, the training iteration."""
        out: dict[str, Any] = {"scene_file": str(self.file), "cameras": str(self.cameras) if self.cameras else None}
        if self.training is not None:
            out["training_output"] = {
                "root": str(self.training.root),
                "iteration": self.training.iteration,
                "iterations": list(self.training.iterations),
            }
        return out


def resolve_scene_source(path: PathLike) -> SceneSource:
    """Resolve a SCENE argument (see the module docstring). Nothing is read but folder listings and ``cfg_args``.

    Raises:
        SceneFormatError: a folder that is neither a training output nor an unbundled SOG scene.
    """
    from gaussedit.io import sog

    p = Path(path)
    if p.is_dir() and not sog.is_sog_path(p):
        training: TrainingOutput | None = find_training_output(p)
        file = training.scene_file
    else:
        training, file = (training_output_of_file(p) if p.is_file() else None), p
    return SceneSource(p, file, _cameras_with(file, training), training)


def _cameras_with(file: Path, training: TrainingOutput | None) -> Path | None:
    from gaussedit.cameras import is_colmap_model

    if training is not None:
        if training.cameras_file is not None:
            return training.cameras_file
        source = training.source_path
        if source is not None and source.is_dir() and _has_cameras(source, is_colmap_model):
            return source
        return None
    if not file.is_file():
        return None
    folder = file.parent
    for name in SIBLING_CAMERA_FILES:
        if (folder / name).is_file():
            return folder / name
    for candidate in (folder / "sparse" / "0", folder / "sparse", folder):
        if is_colmap_model(candidate):
            return candidate
    return None


def _has_cameras(folder: Path, is_colmap_model: Any) -> bool:
    return (folder / "transforms.json").is_file() or any(
        is_colmap_model(c) for c in (folder, folder / "sparse" / "0", folder / "sparse")
    )


def load_source_viewmats(source: SceneSource) -> torch.Tensor | None:
    """(C, 4, 4) float32 world-to-camera matrices of every camera that came with the scene (any image sizes), or
    None when there are none.

    Raises:
        CameraFormatError: the cameras file is malformed (one line naming it).
    """
    from gaussedit.cameras import load_camera_views

    if source.cameras is None:
        return None
    views = load_camera_views(source.cameras)
    return torch.stack([v.viewmat for v in views]) if views else None


def detect_scene_up(
    scene: PathLike | SceneSource | None,
    gaussians: Any = None,
    *,
    override: str | None = "auto",
    cameras: Any = None,
    cameras_label: str | None = None,
):
    """The up axis of a scene: ``override`` unless "auto"/None, else the cameras, else the Gaussians.

    Args:
        scene: the SCENE argument (a path or a resolved :class:`SceneSource`); None for an in-memory scene.
        gaussians: the loaded scene, for the scene estimate (None: cameras or the default only).
        override: ``--up``: "auto" (or None) to estimate, or an axis of :data:`~gaussedit.scene.up_axis.UP_AXES`.
        cameras: cameras to use instead of the scene's own (``render --cameras``): a ``Cameras`` or (C, 4, 4)
            world-to-camera tensor.
        cameras_label: where ``cameras`` came from, for the estimate's detail.

    Returns:
        A :class:`~gaussedit.scene.up_axis.UpAxisEstimate`.

    Raises:
        ConfigError: ``override`` is not "auto" or an axis.
        SceneFormatError: ``scene`` is a folder that is not a training output.

    A malformed cameras file that came with the scene is skipped with a warning (the scene estimate is used).
    """
    from gaussedit.scene.up_axis import estimate_up_axis

    if override not in (None, "auto"):
        return estimate_up_axis(override=override)
    label = cameras_label or ""
    if cameras is None and scene is not None:
        source = scene if isinstance(scene, SceneSource) else resolve_scene_source(scene)
        try:
            cameras = load_source_viewmats(source)
        except CameraFormatError as exc:  # found, not asked for: the scene estimate instead
            logger.warning("ignoring the cameras that came with the scene for its up axis: %s", exc)
            cameras = None
        label = f"{len(cameras)} cameras in {_short(source.cameras)}" if cameras is not None else ""
    elif cameras is not None and not label:
        label = f"{len(cameras)} cameras"
    return estimate_up_axis(gaussians, cameras, cameras_detail=label)


def _short(path: Path | None) -> str:
    return os.fspath(path) if path is not None else ""




def source_summary(source: SceneSource, gaussians: Any, *, override: str | None = "auto") -> dict[str, Any]:
    """``gaussedit info``'s extra fields: ``scene_file``, ``cameras``, ``training_output`` (when a training output)
    and ``up_axis`` (:meth:`~gaussedit.scene.up_axis.UpAxisEstimate.as_dict`)."""
    up = detect_scene_up(source, gaussians, override=override)
    return {**source.describe(), "up_axis": up.as_dict()}


def source_rows(summary: dict[str, Any]) -> list[tuple[str, str]]:
    """(label, text) table rows of :func:`source_summary`'s fields, for ``gaussedit info``."""
    rows = []
    up = summary.get("up_axis")
    if up:
        where = f"from the {up['source']}" if up["source"] in ("cameras", "scene") else up["source"]
        why = f": {up['detail']}" if up["source"] == "default" and up.get("detail") else ""
        rows.append(("up axis", f"{up['axis']} ({where}, confidence {up['confidence']:.2f}{why})"))
    training = summary.get("training_output")
    if training:
        text = f"iteration {training['iteration']} of {training['iterations']}: {summary['scene_file']}"
        rows.append(("training output", text))
    if summary.get("cameras"):
        rows.append(("cameras", str(summary["cameras"])))
    return rows


__all__ = ["SceneSource", "detect_scene_up", "load_source_viewmats", "resolve_scene_source", "source_rows",
           "source_summary"]
