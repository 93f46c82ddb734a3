"""Pinhole cameras (OpenCV convention), camera-file loaders and orbit view samplers.

* :class:`Cameras`: a batch of world-to-camera ``viewmats`` (C, 4, 4) and intrinsics ``Ks`` (C, 3, 3) sharing
  one image size (see :mod:`gaussedit.cameras.camera` for the conventions).
* Loaders: NeRF ``transforms*.json`` (:func:`load_nerf_dataset`, :func:`load_nerf_transforms`), COLMAP sparse
  models in text or binary (:func:`read_colmap_model`, :func:`load_colmap`), INRIA 3DGS ``cameras.json``
  (:func:`load_inria_views`), and :func:`load_cameras` / :func:`load_camera_views`, which dispatch on the path.
* Orbits: :class:`OrbitViewSampler` (random training views, entry point ``orbit``) and :func:`orbit_views`
  (evenly spaced previews); :class:`RingViewSampler` (rings of evenly spaced views for multi-view models,
  entry point ``ring``).

See ``docs/cameras.md``.
"""

from __future__ import annotations

import logging
from pathlib import Path

# camera.py first: gaussedit.protocols imports it while this package may still be initialising.
from gaussedit.cameras.camera import Cameras, fov_from_focal, intrinsics_from_fov, look_at
from gaussedit.cameras.colmap import (
    ColmapCamera,
    ColmapImage,
    ColmapModel,
    ColmapPoints,
    find_colmap_model,
    is_colmap_model,
    load_colmap,
    read_colmap_model,
)
from gaussedit.cameras.inria import INRIA_CAMERAS_NAME, load_inria_views, looks_like_inria_cameras
from gaussedit.cameras.nerf import load_nerf_dataset, load_nerf_transforms, opengl_c2w_to_opencv_viewmat
from gaussedit.cameras.orbit import OrbitConfig, OrbitViewSampler, orbit_views
from gaussedit.cameras.ring import RingConfig, RingViewSampler
from gaussedit.cameras.rotations import quaternion_to_rotation_matrix, rotation_matrix_to_quaternion
from gaussedit.cameras.views import CameraSet, View, batch_views, group_views_by_size
from gaussedit.errors import CameraFormatError

logger = logging.getLogger(__name__)


def load_camera_set(path: str | Path, *, size: tuple[int, int] | None = None) -> CameraSet:
    """Cameras with names and image files from a NeRF ``.json`` file, an INRIA ``cameras.json`` or a COLMAP
    model folder.

    Args:
        path: a ``transforms*.json`` file; an INRIA 3DGS ``cameras.json`` (a JSON list; any name); a folder holding
            ``transforms.json`` or ``cameras.json`` (a 3DGS training output); or a COLMAP model folder (the model
            itself, or a project folder with ``sparse/0`` or ``sparse``).
        size: (width, height): for COLMAP, and INRIA files that mix sizes, keep the views of this size (required
            when sizes are mixed); for NeRF, and INRIA files of one size, resize the cameras to it.

    Raises:
        CameraFormatError: the path does not exist or is none of these kinds, or the file is malformed.
    """
    p = Path(path)
    if p.is_file():
        if p.suffix.lower() != ".json":
            raise CameraFormatError(
                f"{p}: not a cameras file; expected a NeRF transforms .json file, an INRIA cameras.json or a COLMAP "
                "model folder"
            )
        if looks_like_inria_cameras(p):
            return _inria_set(p, size)
        width, height = size if size is not None else (None, None)
        return load_nerf_dataset(p, width=width, height=height)
    if p.is_dir():
        if (p / "transforms.json").is_file() and not is_colmap_model(p):
            return load_camera_set(p / "transforms.json", size=size)
        if (p / INRIA_CAMERAS_NAME).is_file() and not is_colmap_model(p):
            return load_camera_set(p / INRIA_CAMERAS_NAME, size=size)
        return batch_views(load_colmap(find_colmap_model(p)), size=size)
    raise CameraFormatError(f"{p}: no such cameras file or folder")


def _inria_set(path: Path, size: tuple[int, int] | None) -> CameraSet:
    """An INRIA file's views as one batch: views of ``size`` when sizes are mixed, else all, resized to ``size``."""
    views = load_inria_views(path)
    if len({v.size for v in views}) > 1:
        try:
            return batch_views(views, size=size)
        except CameraFormatError as exc:
            raise CameraFormatError(f"{path}: {exc}") from None
    cset = batch_views(views)
    if size is not None and tuple(size) != (cset.cameras.width, cset.cameras.height):
        cset = CameraSet(cset.cameras.resized(int(size[0]), int(size[1])), cset.names, cset.image_paths)
    return cset


def load_camera_views(path: str | Path) -> list[View]:
    """Every view of a cameras file or folder (the kinds :func:`load_camera_set` reads), whatever its image size:
    what the up-axis estimate (:mod:`gaussedit.scene.up_axis`) needs.

    Raises:
        CameraFormatError: as :func:`load_camera_set`.
    """
    p = Path(path)
    if p.is_dir():
        if (p / "transforms.json").is_file() and not is_colmap_model(p):
            p = p / "transforms.json"
        elif (p / INRIA_CAMERAS_NAME).is_file() and not is_colmap_model(p):
            p = p / INRIA_CAMERAS_NAME
        else:
            return load_colmap(find_colmap_model(p))
    if p.is_file() and p.suffix.lower() == ".json" and looks_like_inria_cameras(p):
        return load_inria_views(p)
    return load_camera_set(p).views()


def load_cameras(path: str | Path, *, size: tuple[int, int] | None = None) -> Cameras:
    """The :class:`Cameras` of a NeRF ``.json`` file, an INRIA ``cameras.json`` or a COLMAP model folder (see
    :func:`load_camera_set`); what ``gaussedit render --cameras PATH`` uses."""
    return load_camera_set(path, size=size).cameras


__all__ = [
    "CameraFormatError",
    "CameraSet",
    "Cameras",
    "ColmapCamera",
    "ColmapImage",
    "ColmapModel",
    "ColmapPoints",
    "OrbitConfig",
    "OrbitViewSampler",
    "RingConfig",
    "RingViewSampler",
    "View",
    "batch_views",
    "find_colmap_model",
    "fov_from_focal",
    "group_views_by_size",
    "intrinsics_from_fov",
    "is_colmap_model",
    "load_camera_set",
    "load_camera_views",
    "load_cameras",
    "load_colmap",
    "load_inria_views",
    "load_nerf_dataset",
    "load_nerf_transforms",
    "look_at",
    "opengl_c2w_to_opencv_viewmat",
    "orbit_views",
    "quaternion_to_rotation_matrix",
    "read_colmap_model",
    "rotation_matrix_to_quaternion",
]
