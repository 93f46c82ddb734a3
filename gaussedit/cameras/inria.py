"""INRIA 3DGS ``cameras.json``: the cameras the reference trainer writes beside its ``point_cloud/`` folder.

The file is a JSON **list**, one object per camera (test cameras first, then training cameras, as
``scene/__init__.py`` of graphdeco-inria/gaussian-splatting writes them with ``camera_to_JSON``)::

    {"id": 0, "img_name": "DSC07956", "width": 1237, "height": 822,
     "position": [x, y, z], "rotation": [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]],
     "fy": 1160.3, "fx": 1159.6}

``camera_to_JSON`` builds ``Rt = [[R_w2c, T], [0, 1]]`` from the COLMAP extrinsics and stores its inverse, so
``rotation`` is the **camera-to-world** rotation (its columns are the camera's x right, y down, z forward axes in
world coordinates: OpenCV axes, also for NeRF-synthetic inputs, which the trainer converts on load) and
``position`` the camera centre. The world-to-camera ``viewmat`` is therefore ``[[rotation^T, -rotation^T
position], [0, 1]]``. ``fx``/``fy`` are focal lengths in pixels; the principal point is the image centre unless the
entry has ``cx``/``cy`` (some forks write them). Unknown keys are ignored.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import torch

from gaussedit.cameras.views import View
from gaussedit.errors import CameraFormatError
from gaussedit.text_files import read_text_file

logger = logging.getLogger(__name__)

INRIA_CAMERAS_NAME = "cameras.json"
"""The file name the reference trainer writes (``<model_path>/cameras.json``)."""


def looks_like_inria_cameras(path: str | Path) -> bool:
    """Whether a JSON file holds a top-level list (INRIA ``cameras.json``) rather than an object (NeRF).

    Reads the file through :func:`~gaussedit.text_files.read_text_file`; an unreadable file is not INRIA (the
    caller's own loader then reports it).
    """
    try:
        text = read_text_file(path, what="cameras file", error=CameraFormatError)
    except CameraFormatError:
        return False
    return text.lstrip().startswith("[")


def load_inria_views(path: str | Path) -> list[View]:
    """One :class:`View` per entry of an INRIA ``cameras.json``, in file order.

    Returns:
        Views with float32 OpenCV world-to-camera ``viewmat`` and intrinsics, ``name`` the entry's ``img_name``
        (``id`` when absent) and no image file (the trainer's folder holds none). Views may differ in size; batch
        them with :func:`~gaussedit.cameras.views.batch_views`.

    Raises:
        CameraFormatError: unreadable or malformed JSON, not a non-empty list of objects, a missing or
            non-numeric field, a rotation that is not orthonormal with determinant +1, a non-positive size or
            focal length. One line, naming the file and the entry.
    """
    path = Path(path)
    text = read_text_file(path, what="cameras file", error=CameraFormatError)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CameraFormatError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, list) or not data:
        kind = type(data).__name__
        raise CameraFormatError(
            f"{path}: expected an INRIA cameras.json (a non-empty list of cameras), got a {kind}"
            + (" (a NeRF transforms file is an object with 'frames')" if isinstance(data, dict) else "")
        )
    views = [_view(path, i, entry) for i, entry in enumerate(data)]
    logger.debug("%s: %d INRIA cameras", path, len(views))
    return views


def _view(path: Path, i: int, entry: Any) -> View:
    if not isinstance(entry, dict):
        raise CameraFormatError(f"{path}: camera {i} is a {type(entry).__name__}; expected an object")
    width, height = _size(path, i, entry, "width"), _size(path, i, entry, "height")
    fx, fy = _positive(path, i, entry, "fx"), _positive(path, i, entry, "fy")
    cx = _number(path, i, "cx", entry["cx"]) if "cx" in entry else width / 2
    cy = _number(path, i, "cy", entry["cy"]) if "cy" in entry else height / 2
    position = _matrix(path, i, entry, "position", (3,))
    rotation = _matrix(path, i, entry, "rotation", (3, 3))
    if not torch.allclose(rotation.T @ rotation, torch.eye(3, dtype=torch.float64), atol=1e-3) or bool(
        torch.linalg.det(rotation) < 0
    ):
        raise CameraFormatError(f"{path}: camera {i}: 'rotation' is not orthonormal with determinant +1")
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = rotation.T
    viewmat[:3, 3] = -(rotation.T @ position)
    K = torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float32)
    name = entry.get("img_name", entry.get("id", i))
    return View(str(name), viewmat.to(torch.float32), K, width, height, None)


def _number(path: Path, i: int, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CameraFormatError(f"{path}: camera {i}: '{key}' is {value!r}; expected a finite number")
    return float(value)


def _require(path: Path, i: int, entry: dict, key: str) -> Any:
    if key not in entry:
        raise CameraFormatError(f"{path}: camera {i} has no '{key}'")
    return entry[key]


def _positive(path: Path, i: int, entry: dict, key: str) -> float:
    value = _number(path, i, key, _require(path, i, entry, key))
    if value <= 0:
        raise CameraFormatError(f"{path}: camera {i}: '{key}' is {value:g}; expected a positive focal length")
    return value


def _size(path: Path, i: int, entry: dict, key: str) -> int:
    value = _number(path, i, key, _require(path, i, entry, key))
    if value <= 0 or value != int(value):
        raise CameraFormatError(f"{path}: camera {i}: '{key}' is {value:g}; expected a positive whole pixel count")
    return int(value)


def _matrix(path: Path, i: int, entry: dict, key: str, shape: tuple[int, ...]) -> torch.Tensor:
    value = _require(path, i, entry, key)
    try:
        t = torch.tensor(value, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        t = None
    want = "x".join(str(s) for s in shape)
    if t is None or tuple(t.shape) != shape:
        raise CameraFormatError(f"{path}: camera {i}: '{key}' must be a {want} list of numbers")
    if not torch.isfinite(t).all():
        raise CameraFormatError(f"{path}: camera {i}: '{key}' has non-finite values")
    return t
