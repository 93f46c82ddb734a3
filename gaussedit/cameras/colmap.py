"""COLMAP sparse models: ``cameras``, ``images`` and ``points3D`` in the text (``.txt``) or binary (``.bin``)
format.

COLMAP already uses the OpenCV camera convention: an image's ``qvec`` (wxyz) and ``tvec`` map world points into
the camera as ``x_cam = R(qvec) @ x_world + tvec`` (world-to-camera), and its principal point uses the same
pixel convention as :class:`Cameras` (the centre of the top-left pixel is (0.5, 0.5)). So a view's ``viewmat`` is
``[[R, t], [0, 1]]`` with no axis change.

Supported camera models (parameters in COLMAP order); distortion is ignored with a logged warning (undistort the
images with ``colmap image_undistorter`` for exact results):

==================  =====================================
SIMPLE_PINHOLE      f, cx, cy
PINHOLE             fx, fy, cx, cy
SIMPLE_RADIAL       f, cx, cy, k
RADIAL              f, cx, cy, k1, k2
OPENCV              fx, fy, cx, cy, k1, k2, p1, p2
==================  =====================================

Entry points: :func:`read_colmap_model` (everything, including the optional point cloud) and :func:`load_colmap`
(named views sorted by image name; batch them with :func:`~gaussedit.cameras.views.batch_views`).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np
import torch
from torch import Tensor

from gaussedit.cameras.rotations import quaternion_to_rotation_matrix
from gaussedit.cameras.views import View
from gaussedit.errors import CameraFormatError
from gaussedit.text_files import read_text_file

logger = logging.getLogger(__name__)

CAMERA_MODELS: dict[int, tuple[str, int]] = {
    0: ("SIMPLE_PINHOLE", 3),
    1: ("PINHOLE", 4),
    2: ("SIMPLE_RADIAL", 4),
    3: ("RADIAL", 5),
    4: ("OPENCV", 8),
    5: ("OPENCV_FISHEYE", 8),
    6: ("FULL_OPENCV", 12),
    7: ("FOV", 5),
    8: ("SIMPLE_RADIAL_FISHEYE", 4),
    9: ("RADIAL_FISHEYE", 5),
    10: ("THIN_PRISM_FISHEYE", 12),
}
"""COLMAP model id -> (name, number of parameters), for every model COLMAP writes."""

SUPPORTED_MODELS = ("SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV")
_PARAM_COUNT = {name: n for name, n in CAMERA_MODELS.values()}
_MODEL_ID = {name: i for i, (name, _) in CAMERA_MODELS.items()}


@dataclass(frozen=True)
class ColmapCamera:
    """One COLMAP camera (intrinsics shared by images).

    Attributes:
        camera_id: COLMAP id.
        model: model name, one of :data:`SUPPORTED_MODELS`.
        width, height: image size in pixels.
        params: the model's parameters in COLMAP order (float64).
    """

    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]

    def intrinsics(self) -> Tensor:
        """(3, 3) float32 pinhole intrinsics; distortion parameters are dropped."""
        p = self.params
        if self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL"):
            fx = fy = p[0]
            cx, cy = p[1], p[2]
        else:  # PINHOLE, OPENCV
            fx, fy, cx, cy = p[:4]
        return torch.tensor([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=torch.float32)

    @property
    def distortion(self) -> tuple[float, ...]:
        """The distortion parameters (empty for the pinhole models)."""
        return self.params[3:] if self.model in ("SIMPLE_RADIAL", "RADIAL") else self.params[4:]


@dataclass(frozen=True)
class ColmapImage:
    """One registered COLMAP image.

    Attributes:
        image_id: COLMAP id.
        qvec: (w, x, y, z) world-to-camera rotation (float64, as stored).
        tvec: (x, y, z) world-to-camera translation (float64).
        camera_id: id of its :class:`ColmapCamera`.
        name: image file name relative to the images folder.
    """

    image_id: int
    qvec: tuple[float, float, float, float]
    tvec: tuple[float, float, float]
    camera_id: int
    name: str

    def viewmat(self) -> Tensor:
        """(4, 4) float32 OpenCV world-to-camera transform."""
        q = torch.tensor(self.qvec, dtype=torch.float64)
        m = torch.eye(4, dtype=torch.float64)
        m[:3, :3] = quaternion_to_rotation_matrix(q)
        m[:3, 3] = torch.tensor(self.tvec, dtype=torch.float64)
        return m.to(torch.float32)


@dataclass(frozen=True)
class ColmapPoints:
    """The sparse point cloud: ``xyz`` (P, 3) float64 world positions, ``rgb`` (P, 3) uint8 colours,
    ``ids`` (P,) int64 COLMAP point ids."""

    xyz: np.ndarray
    rgb: np.ndarray
    ids: np.ndarray

    def __len__(self) -> int:
        return int(self.xyz.shape[0])


@dataclass(frozen=True)
class ColmapModel:
    """A COLMAP sparse model.

    Attributes:
        path: the model folder.
        cameras: camera id -> camera.
        images: registered images sorted by name.
        points: the point cloud, or None when ``points3D`` is absent.
    """

    path: Path
    cameras: dict[int, ColmapCamera]
    images: list[ColmapImage]
    points: ColmapPoints | None = None

    def views(self, images_dir: str | Path | None = None) -> list[View]:
        """One :class:`View` per image, sorted by name; ``image_path`` set where ``images_dir / name`` exists
        (``images_dir`` defaults to :func:`find_images_dir`)."""
        folder = Path(images_dir) if images_dir is not None else find_images_dir(self.path)
        out = []
        for im in self.images:
            cam = self.cameras[im.camera_id]
            file = folder / im.name if folder is not None else None
            out.append(
                View(im.name, im.viewmat(), cam.intrinsics(), cam.width, cam.height,
                     file if file is not None and file.is_file() else None)
            )  # fmt: skip
        return out


# ---------------------------------------------------------------------------------------------- public API
def is_colmap_model(path: str | Path) -> bool:
    """True when the folder holds ``cameras`` and ``images`` files of one format (.bin or .txt)."""
    p = Path(path)
    return any((p / f"cameras{ext}").is_file() and (p / f"images{ext}").is_file() for ext in (".bin", ".txt"))


def find_colmap_model(path: str | Path) -> Path:
    """The model folder of a COLMAP project: ``path`` itself, ``path/sparse/0`` or ``path/sparse``.

    Raises:
        CameraFormatError: when none of them holds a model.
    """
    p = Path(path)
    for candidate in (p, p / "sparse" / "0", p / "sparse"):
        if is_colmap_model(candidate):
            return candidate
    raise CameraFormatError(
        f"{p}: no COLMAP model found (looked for cameras and images .bin/.txt in it, in sparse/0 and in sparse)"
    )


def find_images_dir(model_dir: str | Path) -> Path | None:
    """The images folder of a model: ``images`` next to the ``sparse`` folder (``<root>/sparse/0`` ->
    ``<root>/images``), next to the model, or inside it; None when absent."""
    m = Path(model_dir)
    for candidate in (m.parent.parent / "images", m.parent / "images", m / "images"):
        if candidate.is_dir():
            return candidate
    return None


def read_colmap_model(path: str | Path, *, read_points: bool = True) -> ColmapModel:
    """Read a COLMAP sparse model (binary files preferred when both formats are present).

    Args:
        path: the model folder, or a project folder holding ``sparse/0`` or ``sparse``.
        read_points: also read ``points3D`` when present.

    Raises:
        CameraFormatError: missing or malformed files, unsupported camera models, images whose camera is not
            listed.
    """
    folder = find_colmap_model(path)
    ext = ".bin" if (folder / "cameras.bin").is_file() and (folder / "images.bin").is_file() else ".txt"
    if ext == ".bin":
        cameras = read_cameras_binary(folder / "cameras.bin")
        images = read_images_binary(folder / "images.bin")
    else:
        cameras = read_cameras_text(folder / "cameras.txt")
        images = read_images_text(folder / "images.txt")
    for im in images:
        if im.camera_id not in cameras:
            raise CameraFormatError(
                f"{folder}: image {im.name!r} uses camera {im.camera_id}, which the cameras file does not list"
            )
    for cam in {im.camera_id: cameras[im.camera_id] for im in images}.values():
        if any(d != 0 for d in cam.distortion):
            logger.warning(
                "%s: camera %d (%s) has lens distortion, which is ignored (pinhole only); undistort the images "
                "for exact results",
                folder, cam.camera_id, cam.model,
            )  # fmt: skip
    points = None
    points_file = folder / f"points3D{ext}"
    if read_points and points_file.is_file():
        points = read_points3d_binary(points_file) if ext == ".bin" else read_points3d_text(points_file)
    images = sorted(images, key=lambda im: im.name)
    logger.info("%s: %d cameras, %d images, %s points", folder, len(cameras), len(images),
                len(points) if points is not None else "no")  # fmt: skip
    return ColmapModel(folder, cameras, images, points)


def load_colmap(path: str | Path, *, images_dir: str | Path | None = None) -> list[View]:
    """Named views of a COLMAP model, sorted by image name (see :meth:`ColmapModel.views`).

    Views may have different image sizes; batch the ones of one size with
    :func:`~gaussedit.cameras.views.batch_views` or all with :func:`~gaussedit.cameras.views.group_views_by_size`.
    """
    return read_colmap_model(path, read_points=False).views(images_dir)


# ---------------------------------------------------------------------------------------------- text format
def _data_lines(path: Path) -> list[tuple[int, str]]:
    """(1-based line number, line) of the non-comment lines, blank lines kept (images.txt needs them)."""
    text = read_text_file(path, what="COLMAP text file", error=CameraFormatError,
                          fix="a binary COLMAP model must be named .bin")  # fmt: skip
    return [(i + 1, line.strip()) for i, line in enumerate(text.splitlines()) if not line.lstrip().startswith("#")]


def _parse(path: Path, lineno: int, what: str, value: str, cast: Callable) -> float | int:
    try:
        return cast(value)
    except ValueError:
        raise CameraFormatError(f"{path}:{lineno}: {what} is {value!r}; expected a number") from None


def read_cameras_text(path: str | Path) -> dict[int, ColmapCamera]:
    """``cameras.txt``: one ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` per line."""
    path = Path(path)
    cameras = {}
    for lineno, line in _data_lines(path):
        if not line:
            continue
        elems = line.split()
        if len(elems) < 4:
            raise CameraFormatError(
                f"{path}:{lineno}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...', got {len(elems)} fields"
            )
        cam_id = int(_parse(path, lineno, "CAMERA_ID", elems[0], int))
        model = elems[1]
        width = int(_parse(path, lineno, "WIDTH", elems[2], int))
        height = int(_parse(path, lineno, "HEIGHT", elems[3], int))
        params = tuple(float(_parse(path, lineno, "a camera parameter", e, float)) for e in elems[4:])
        cameras[cam_id] = _make_camera(f"{path}:{lineno}", cam_id, model, width, height, params)
    return cameras


def read_images_text(path: str | Path) -> list[ColmapImage]:
    """``images.txt``: per image a line ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and a (possibly empty)
    line of 2D points, which is skipped. Returned in file order."""
    path = Path(path)
    lines = _data_lines(path)
    images = []
    i = 0
    while i < len(lines):
        lineno, line = lines[i]
        if not line:  # blank lines between records; never the header of one
            i += 1
            continue
        elems = line.split()
        if len(elems) < 10:
            raise CameraFormatError(
                f"{path}:{lineno}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {len(elems)} fields"
            )
        image_id = int(_parse(path, lineno, "IMAGE_ID", elems[0], int))
        qt = [float(_parse(path, lineno, "a pose value", e, float)) for e in elems[1:8]]
        camera_id = int(_parse(path, lineno, "CAMERA_ID", elems[8], int))
        name = " ".join(elems[9:])
        images.append(_make_image(f"{path}:{lineno}", image_id, qt[:4], qt[4:], camera_id, name))
        i += 2  # the next line lists the 2D points
    return images


def read_points3d_text(path: str | Path) -> ColmapPoints:
    """``points3D.txt``: ``POINT3D_ID X Y Z R G B ERROR TRACK...`` per line."""
    path = Path(path)
    ids, xyz, rgb = [], [], []
    for lineno, line in _data_lines(path):
        if not line:
            continue
        elems = line.split()
        if len(elems) < 8:
            raise CameraFormatError(
                f"{path}:{lineno}: expected 'POINT3D_ID X Y Z R G B ERROR TRACK...', got {len(elems)} fields"
            )
        ids.append(int(_parse(path, lineno, "POINT3D_ID", elems[0], int)))
        xyz.append([float(_parse(path, lineno, "a coordinate", e, float)) for e in elems[1:4]])
        colour = [int(_parse(path, lineno, "a colour", e, int)) for e in elems[4:7]]
        if not all(0 <= c <= 255 for c in colour):
            raise CameraFormatError(f"{path}:{lineno}: colour {colour} is outside 0-255")
        rgb.append(colour)
    return _make_points(ids, xyz, rgb)


# ---------------------------------------------------------------------------------------------- binary format
class _Reader:
    """Little-endian struct reads that turn a short file into a one-line :class:`CameraFormatError`."""

    def __init__(self, path: Path, fh: BinaryIO, size: int) -> None:
        self.path, self.fh, self.size = path, fh, size

    def read(self, fmt: str) -> tuple:
        n = struct.calcsize("<" + fmt)
        data = self.fh.read(n)
        if len(data) != n:
            raise CameraFormatError(
                f"{self.path}: truncated at byte {self.fh.tell()} of {self.size}; the file is incomplete"
            )
        return struct.unpack("<" + fmt, data)

    def read_name(self) -> str:
        chunks = bytearray()
        while True:
            c = self.fh.read(1)
            if not c:
                raise CameraFormatError(f"{self.path}: truncated inside an image name; the file is incomplete")
            if c == b"\x00":
                break
            chunks += c
        try:
            return chunks.decode("utf-8")
        except UnicodeDecodeError:
            raise CameraFormatError(f"{self.path}: an image name is not valid UTF-8") from None

    def count(self, what: str, min_record: int) -> int:
        """A uint64 record count, checked against what the rest of the file can hold."""
        (n,) = self.read("Q")
        left = self.size - self.fh.tell()
        if n * min_record > left:
            raise CameraFormatError(
                f"{self.path}: header says {n} {what} but only {left} bytes follow; the file is corrupt or truncated"
            )
        return n

    def expect_end(self) -> None:
        left = self.size - self.fh.tell()
        if left:
            raise CameraFormatError(f"{self.path}: {left} unexpected bytes after the last record; the file is corrupt")


def _open_binary(path: Path, parse: Callable[[_Reader], object]):
    try:
        size = path.stat().st_size
        with path.open("rb") as fh:
            reader = _Reader(path, fh, size)
            result = parse(reader)
            reader.expect_end()
            return result
    except OSError as exc:
        raise CameraFormatError(f"{path}: cannot read the COLMAP file ({exc.strerror or exc})") from None


def read_cameras_binary(path: str | Path) -> dict[int, ColmapCamera]:
    """``cameras.bin``: uint64 count, then per camera int32 id, int32 model id, uint64 width, uint64 height,
    float64 params (count set by the model)."""
    path = Path(path)

    def parse(r: _Reader) -> dict[int, ColmapCamera]:
        cameras = {}
        for k in range(r.count("cameras", 24)):
            cam_id, model_id, width, height = r.read("iiQQ")
            if model_id not in CAMERA_MODELS:
                raise CameraFormatError(f"{path}: camera {k} has unknown model id {model_id}; expected 0-10")
            name, n_params = CAMERA_MODELS[model_id]
            params = r.read("d" * n_params)
            cameras[cam_id] = _make_camera(f"{path}: camera {k}", cam_id, name, width, height, params)
        return cameras

    return _open_binary(path, parse)


def read_images_binary(path: str | Path) -> list[ColmapImage]:
    """``images.bin``: uint64 count, then per image int32 id, float64 qvec[4], float64 tvec[3], int32 camera id,
    a NUL-terminated name, uint64 number of 2D points and that many (float64 x, float64 y, int64 point id)."""
    path = Path(path)

    def parse(r: _Reader) -> list[ColmapImage]:
        images = []
        for k in range(r.count("images", 73)):
            values = r.read("i7di")
            name = r.read_name()
            (n_points,) = r.read("Q")
            skip = 24 * n_points
            if r.fh.tell() + skip > r.size:
                raise CameraFormatError(f"{path}: image {name!r} lists {n_points} 2D points past the end of the file")
            r.fh.seek(skip, 1)
            images.append(_make_image(f"{path}: image {k}", values[0], values[1:5], values[5:8], values[8], name))
        return images

    return _open_binary(path, parse)


def read_points3d_binary(path: str | Path) -> ColmapPoints:
    """``points3D.bin``: uint64 count, then per point uint64 id, float64 xyz[3], uint8 rgb[3], float64 error,
    uint64 track length and that many (int32 image id, int32 point2D index)."""
    path = Path(path)

    def parse(r: _Reader) -> ColmapPoints:
        ids, xyz, rgb = [], [], []
        for _ in range(r.count("points", 51)):
            values = r.read("Q3d3BdQ")
            ids.append(values[0])
            xyz.append(values[1:4])
            rgb.append(values[4:7])
            skip = 8 * values[8]
            if r.fh.tell() + skip > r.size:
                raise CameraFormatError(f"{path}: point {values[0]} has a track past the end of the file")
            r.fh.seek(skip, 1)
        return _make_points(ids, xyz, rgb)

    return _open_binary(path, parse)


# ---------------------------------------------------------------------------------------------- validation
def _make_camera(
    where: str, cam_id: int, model: str, width: int, height: int, params: tuple[float, ...]
) -> ColmapCamera:
    if model not in _PARAM_COUNT:
        raise CameraFormatError(f"{where}: unknown camera model {model!r}; expected one of {SUPPORTED_MODELS}")
    if model not in SUPPORTED_MODELS:
        raise CameraFormatError(
            f"{where}: camera model {model} is not supported (only {', '.join(SUPPORTED_MODELS)}); "
            "undistort the images with 'colmap image_undistorter' first"
        )
    if len(params) != _PARAM_COUNT[model]:
        raise CameraFormatError(
            f"{where}: camera model {model} takes {_PARAM_COUNT[model]} parameters, got {len(params)}"
        )
    if width <= 0 or height <= 0:
        raise CameraFormatError(f"{where}: image size {width}x{height} must be positive")
    if not all(np.isfinite(params)):
        raise CameraFormatError(f"{where}: camera parameters {params} are not all finite")
    cam = ColmapCamera(int(cam_id), model, int(width), int(height), tuple(float(p) for p in params))
    K = cam.intrinsics()
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CameraFormatError(f"{where}: focal lengths must be positive, got {float(K[0, 0])} and {float(K[1, 1])}")
    return cam


def _make_image(where: str, image_id: int, qvec, tvec, camera_id: int, name: str) -> ColmapImage:
    q = np.asarray(qvec, dtype=np.float64)
    t = np.asarray(tvec, dtype=np.float64)
    if not (np.isfinite(q).all() and np.isfinite(t).all()):
        raise CameraFormatError(f"{where}: image {name!r} has a non-finite pose")
    if np.linalg.norm(q) < 1e-12:
        raise CameraFormatError(f"{where}: image {name!r} has a zero quaternion; expected a unit QW QX QY QZ")
    if not name:
        raise CameraFormatError(f"{where}: image {image_id} has an empty name")
    return ColmapImage(int(image_id), tuple(q.tolist()), tuple(t.tolist()), int(camera_id), name)


def _make_points(ids: list, xyz: list, rgb: list) -> ColmapPoints:
    return ColmapPoints(
        xyz=np.asarray(xyz, dtype=np.float64).reshape(-1, 3),
        rgb=np.asarray(rgb, dtype=np.uint8).reshape(-1, 3),
        ids=np.asarray(ids, dtype=np.int64).reshape(-1),
    )
