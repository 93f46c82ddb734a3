"""NeRF ``transforms*.json`` cameras (NeRF-synthetic, instant-ngp and nerfstudio variants).

The file holds per-frame ``transform_matrix`` **camera-to-world** matrices in OpenGL/Blender camera axes (x right,
y up, z backward). They are converted to OpenCV world-to-camera ``viewmats`` (x right, y down, z forward) by
negating the camera's y and z axes and inverting::

    c2w_cv = c2w_gl @ diag(1, -1, -1, 1);   viewmat = inverse(c2w_cv)

Intrinsics, each optional at the top level and overridable per frame (nerfstudio): ``fl_x``/``fl_y`` (pixels),
``cx``/``cy`` (pixels, default the image centre), ``w``/``h`` (pixels), ``camera_angle_x``/``camera_angle_y``
(radians, full field of view). The focal length comes from ``fl_x``, else ``camera_angle_x``; ``fy`` from ``fl_y``,
else ``camera_angle_y``, else ``fx`` (square pixels). Distortion coefficients (``k1``, ``k2``, ``k3``, ``k4``,
``p1``, ``p2``) are ignored with a logged warning.

Image size: ``w``/``h`` when present, else the size of the first frame's image file (``file_path`` as written,
then with ``.png`` appended: NeRF-synthetic omits the extension), else the ``width``/``height`` arguments; an
error if none is known. When ``width``/``height`` are given and differ from the file's size, the cameras are
returned resized to them (intrinsics scaled, :meth:`Cameras.resized`).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.cameras.views import CameraSet, View, batch_views
from gaussedit.errors import CameraFormatError
from gaussedit.text_files import read_text_file

logger = logging.getLogger(__name__)

_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y")
_DISTORTION_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")
_IMAGE_SUFFIXES = ("", ".png", ".jpg", ".jpeg")

OPENGL_TO_OPENCV = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))
"""(4, 4) right-multiplying a camera-to-world matrix by this swaps OpenGL and OpenCV camera axes (its own
inverse)."""


def opengl_c2w_to_opencv_viewmat(c2w: Tensor) -> Tensor:
    """OpenCV world-to-camera matrices from OpenGL/Blender camera-to-world matrices.

    Args:
        c2w: (..., 4, 4) camera-to-world, camera axes x right, y up, z backward.

    Returns:
        (..., 4, 4) world-to-camera, camera axes x right, y down, z forward; same dtype as ``c2w``.
    """
    flip = OPENGL_TO_OPENCV.to(device=c2w.device)
    return torch.linalg.inv(c2w.to(torch.float64) @ flip).to(c2w.dtype)


def load_nerf_dataset(path: str | Path, *, width: int | None = None, height: int | None = None) -> CameraSet:
    """Cameras, frame names and image files of a NeRF ``transforms*.json``.

    Args:
        path: the JSON file.
        width, height: image size to return the cameras at (see the module docstring); needed only when the
            file has no ``w``/``h`` and its images are missing.

    Returns:
        A :class:`CameraSet` in frame order: float32 OpenCV cameras, ``names`` the frames' ``file_path`` values,
        ``image_paths`` the image files found next to the JSON (None where absent).

    Raises:
        CameraFormatError: unreadable or malformed JSON, missing intrinsics or image size, bad matrices, frames
            of different image sizes.
    """
    path = Path(path)
    data = _read_json(path)
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise CameraFormatError(f"{path}: expected a non-empty 'frames' list of camera frames")
    top = {k: data[k] for k in _INTRINSIC_KEYS + _DISTORTION_KEYS if k in data}
    fallback_size = _fallback_size(path, top, frames, width, height)
    views = []
    warned = False
    for i, frame in enumerate(frames):
        if not isinstance(frame, dict):
            raise CameraFormatError(f"{path}: frame {i} is a {type(frame).__name__}; expected an object")
        intr = {**top, **{k: frame[k] for k in _INTRINSIC_KEYS + _DISTORTION_KEYS if k in frame}}
        if not warned and any(_number(path, i, k, intr[k]) != 0 for k in _DISTORTION_KEYS if k in intr):
            logger.warning("%s: lens distortion coefficients are ignored (pinhole cameras only)", path)
            warned = True
        name = str(frame.get("file_path", f"frame_{i:04d}"))
        image = _find_image(path.parent, frame.get("file_path"))
        w, h = _frame_size(path, i, intr, fallback_size)
        K = _intrinsics(path, i, intr, w, h)
        viewmat = opengl_c2w_to_opencv_viewmat(_transform_matrix(path, i, frame))
        views.append(View(name, viewmat.to(torch.float32), K, w, h, image))
    cset = batch_views(views) if len({v.size for v in views}) == 1 else _mixed_sizes(path, views)
    if width is not None and height is not None and (width, height) != (cset.cameras.width, cset.cameras.height):
        cset = CameraSet(cset.cameras.resized(int(width), int(height)), cset.names, cset.image_paths)
    logger.info("%s: %d cameras at %dx%d", path, len(cset), cset.cameras.width, cset.cameras.height)
    return cset


def load_nerf_transforms(path: str | Path, *, width: int | None = None, height: int | None = None) -> Cameras:
    """The float32 OpenCV :class:`Cameras` of a NeRF ``transforms*.json`` (see :func:`load_nerf_dataset`)."""
    return load_nerf_dataset(path, width=width, height=height).cameras


# ---------------------------------------------------------------------------------------------- helpers
def _read_json(path: Path) -> dict[str, Any]:
    text = read_text_file(path, what="cameras file", error=CameraFormatError)
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise CameraFormatError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise CameraFormatError(f"{path}: expected a JSON object with 'frames', got a {type(data).__name__}")
    return data


def _number(path: Path, frame: int, key: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CameraFormatError(f"{path}: frame {frame}: '{key}' is {value!r}; expected a finite number")
    return float(value)


def _find_image(root: Path, file_path: Any) -> Path | None:
    """The image file of a frame: ``file_path`` as written, then with an image suffix appended."""
    if not isinstance(file_path, str) or not file_path:
        return None
    base = root / file_path
    for suffix in _IMAGE_SUFFIXES:
        candidate = base.with_name(base.name + suffix)
        if candidate.is_file():
            return candidate
    return None


def _fallback_size(
    path: Path, top: dict[str, Any], frames: list, width: int | None, height: int | None
) -> tuple[int, int] | None:
    """Image size for frames without ``w``/``h``: the first frame's image file, else the arguments."""
    if "w" in top and "h" in top:
        return None
    first = frames[0] if isinstance(frames[0], dict) else {}
    image = _find_image(path.parent, first.get("file_path"))
    if image is not None:
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(image) as im:
                return int(im.size[0]), int(im.size[1])
        except (OSError, UnidentifiedImageError):
            logger.warning("%s: cannot read the image size of %s", path, image)
    if width is not None and height is not None:
        return int(width), int(height)
    return None


def _frame_size(path: Path, i: int, intr: dict[str, Any], fallback: tuple[int, int] | None) -> tuple[int, int]:
    if "w" in intr and "h" in intr:
        w, h = _number(path, i, "w", intr["w"]), _number(path, i, "h", intr["h"])
        if w <= 0 or h <= 0 or w != int(w) or h != int(h):
            raise CameraFormatError(f"{path}: frame {i}: image size {w}x{h} must be positive whole pixels")
        return int(w), int(h)
    if fallback is None:
        raise CameraFormatError(
            f"{path}: the image size is unknown (no 'w'/'h' and no readable image for the first frame); "
            "pass width= and height="
        )
    return fallback


def _intrinsics(path: Path, i: int, intr: dict[str, Any], w: int, h: int) -> Tensor:
    """(3, 3) float32 pinhole intrinsics of one frame."""
    fx = _focal(path, i, intr, "fl_x", "camera_angle_x", w)
    fy = _focal(path, i, intr, "fl_y", "camera_angle_y", h)
    if fx is None and fy is None:
        raise CameraFormatError(
            f"{path}: frame {i} has no focal length; add 'camera_angle_x' (radians) or 'fl_x' (pixels)"
        )
    fx = fy if fx is None else fx
    fy = fx if fy is None else fy
    cx = _number(path, i, "cx", intr["cx"]) if "cx" in intr else w / 2
    cy = _number(path, i, "cy", intr["cy"]) if "cy" in intr else h / 2
    return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float32)


def _focal(path: Path, i: int, intr: dict[str, Any], fl_key: str, angle_key: str, size: int) -> float | None:
    if fl_key in intr:
        f = _number(path, i, fl_key, intr[fl_key])
    elif angle_key in intr:
        angle = _number(path, i, angle_key, intr[angle_key])
        if not 0 < angle < math.pi:
            raise CameraFormatError(
                f"{path}: frame {i}: '{angle_key}' is {angle}; expected a field of view in radians in (0, pi)"
            )
        f = 0.5 * size / math.tan(angle / 2)
    else:
        return None
    if f <= 0:
        raise CameraFormatError(f"{path}: frame {i}: '{fl_key}' is {f}; a focal length must be positive")
    return f


def _transform_matrix(path: Path, i: int, frame: dict[str, Any]) -> Tensor:
    """(4, 4) float64 camera-to-world matrix of a frame, validated."""
    m = frame.get("transform_matrix")
    try:
        t = torch.tensor(m, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        t = None
    if t is None or t.ndim != 2 or t.shape[1] != 4 or t.shape[0] not in (3, 4):
        raise CameraFormatError(f"{path}: frame {i}: 'transform_matrix' must be a 4x4 (or 3x4) list of numbers")
    if t.shape[0] == 3:
        t = torch.cat([t, torch.tensor([[0.0, 0.0, 0.0, 1.0]], dtype=torch.float64)])
    if not torch.isfinite(t).all():
        raise CameraFormatError(f"{path}: frame {i}: 'transform_matrix' has non-finite values")
    R = t[:3, :3]
    if not torch.allclose(R.T @ R, torch.eye(3, dtype=torch.float64), atol=1e-2) or torch.linalg.det(R) < 0:
        raise CameraFormatError(
            f"{path}: frame {i}: the rotation of 'transform_matrix' is not orthonormal with determinant +1"
        )
    return t


def _mixed_sizes(path: Path, views: list[View]) -> CameraSet:
    sizes = sorted({v.size for v in views})
    listing = ", ".join(f"{w}x{h}" for w, h in sizes)
    raise CameraFormatError(f"{path}: frames have different image sizes ({listing}); one file must share one size")
