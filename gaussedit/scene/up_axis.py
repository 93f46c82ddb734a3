"""A scene's world up axis: from the cameras that came with it, else estimated from the Gaussians themselves.

Orbits (previews, turntables, the edit's training views; :mod:`gaussedit.cameras.orbit`) turn about one of the
six signed world axes :data:`~gaussedit.cameras.orbit.UP_AXES`. Scenes do not say which one is up: NeRF-synthetic
and Blender scenes are ``+z`` up, COLMAP/OpenCV captures (most 3DGS scenes, and the ``.splat`` and SuperSplat files
made from them) ``-y`` up, OpenGL-style exports ``+y`` up. :func:`estimate_up_axis` picks one, in this order:

1. **user**: an explicit axis (``--up -y``) wins.
2. **cameras**: the mean of the cameras' world-space up vectors. A camera's up is minus its y axis (OpenCV: y
   points down the image), i.e. ``-R[1, :]`` of its world-to-camera rotation ``R``. People hold cameras upright,
   so the mean points up; it is snapped to the nearest signed axis. Confidence: ``min(1, 2 |m|)`` (``m`` the mean
   of the unit up vectors: near 0 when the cameras disagree, 1 when they agree within 60°) times the closeness of
   the mean to the axis it snaps to (1 on the axis, 0 at 45° from it).
3. **scene**: the "support" of the scene (:func:`up_from_scene`): scenes rest on something. For each of the six
   candidate directions ``d`` the bottom slab (the lowest ``SLAB_FRACTION`` of the scene's extent along ``d``) is
   taken, and the area of *horizontal* surface in it is summed: each Gaussian counts with its opacity times its
   footprint area (the product of its two largest scales) times ``|n · d|^4``, ``n`` its normal (the axis of its
   smallest scale). A ground plane, a floor, a table top or an object's flat base (a pot's, a teapot's, a
   donut's) make a large horizontal patch at the bottom; the top of a scene (leaves, a lid, flower heads) and its
   sides (walls of a cut-out tile, a curved flank) do not. The direction with the largest share wins; the sign
   comes with it, because the bottom slab of ``d`` is the top slab of ``-d``. Confidence:
   ``(p1 - p2) / p1`` (the winner's share ``p1`` against the runner-up's ``p2``) times ``n / (n + 25)``, ``n`` the
   effective number of Gaussians supporting it (so a 64-Gaussian test file cannot be confident).
4. **default**: :data:`DEFAULT_UP_AXIS` (``-y``, the COLMAP convention of captured scenes) when there is nothing
   to go on: no cameras, too few Gaussians, or a scene estimate below :data:`MIN_SCENE_CONFIDENCE`.

Measured on the shared real scenes (see docs/editing.md, "Up axis"): ``plant.splat`` (a phone capture) gives
``-y`` (confidence about 0.4), the mesh conversions ``bob``/``teapot`` ``-y`` (about 0.8), ``guitar.compressed.ply``
``-y``, ``donut_sh0.ply`` and the ``tile_lod*`` files ``+z`` (0.8-1.0); ``spot_10k.splat`` (a cow on four thin legs,
no flat base) is ambiguous and falls back to the default.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError

UP_AXES = ("+z", "-z", "+y", "-y", "+x", "-x")
"""The signed world axes an orbit can turn about (the same tuple as :data:`gaussedit.cameras.orbit.UP_AXES`)."""

UP_CHOICES = ("auto", *UP_AXES)
"""What an ``--up`` flag accepts: ``auto`` (estimate) or an axis."""

DEFAULT_UP_AXIS = "-y"
"""The axis used when nothing can be estimated: the COLMAP/OpenCV convention most captured 3DGS scenes keep."""

UpSource = Literal["cameras", "scene", "default", "user"]

SLAB_FRACTION = 0.03
"""Thickness of the bottom slab, as a fraction of the scene's robust extent along the candidate axis."""

NORMAL_POWER = 4
"""Exponent of ``|n · d|`` in the support score (only surfaces within about 30° of horizontal count much)."""

MIN_OPACITY = 0.1
"""Gaussians less opaque than this are ignored by the scene estimate."""

MIN_GAUSSIANS = 16
"""Fewer opaque inlier Gaussians than this: no scene estimate."""

MIN_SCENE_CONFIDENCE = 0.1
"""A scene estimate less confident than this is treated as no evidence (the default axis is used)."""

MIN_CAMERA_CONFIDENCE = 0.3
"""Cameras less confident than this (up vectors pointing every way) give way to the scene estimate."""

SUPPORT_PRIOR_COUNT = 10.0
"""``n`` in the sample-size factor ``n_eff / (n_eff + n)`` of the scene estimate's confidence."""


@dataclass(frozen=True)
class UpAxisEstimate:
    """A scene's up axis and how sure we are of it.

    Attributes:
        axis: one of :data:`UP_AXES`, e.g. ``"-y"``: what orbits use.
        vector: (3,) float64 unit vector, the estimated direction before snapping to ``axis`` (the mean camera
            up, or the supporting surface's mean normal); equal to the axis for "user" and "default".
        confidence: in [0, 1]; 1 for "user".
        source: "cameras", "scene", "default" or "user".
        detail: one human-readable clause on where it came from ("12 cameras in cameras.json", "--up").
    """

    axis: str
    vector: np.ndarray
    confidence: float
    source: UpSource
    detail: str = ""

    def describe(self) -> str:
        """One line: ``-y (from the scene: ..., confidence 0.41)``."""
        where = f"from the {self.source}" if self.source in ("cameras", "scene") else self.source
        detail = f": {self.detail}" if self.detail else ""
        return f"{self.axis} ({where}{detail}, confidence {self.confidence:.2f})"

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: ``axis``, ``source``, ``confidence`` (4 decimals), ``vector`` (list), ``detail``."""
        return {
            "axis": self.axis,
            "source": self.source,
            "confidence": round(float(self.confidence), 4),
            "vector": [round(float(v), 6) for v in self.vector],
            "detail": self.detail,
        }


def axis_vector(axis: str) -> np.ndarray:
    """(3,) float64 unit vector of a signed axis name (``"-y"`` -> ``[0, -1, 0]``).

    Raises:
        ConfigError: not one of :data:`UP_AXES`.
    """
    check_up_axis(axis)
    v = np.zeros(3)
    v["xyz".index(axis[1])] = 1.0 if axis[0] == "+" else -1.0
    return v


def check_up_axis(axis: str, what: str = "up axis") -> str:
    """``axis`` when it is one of :data:`UP_AXES`; else a one-line :class:`ConfigError` naming ``what``."""
    if axis not in UP_AXES:
        raise ConfigError(f"{what} {axis!r} is not valid; expected one of {', '.join(UP_AXES)}")
    return axis


def snap_to_axis(vector: np.ndarray) -> tuple[str, float]:
    """The signed axis nearest a non-zero (3,) vector and the cosine of the angle between them (in [1/sqrt(3), 1])."""
    v = np.asarray(vector, dtype=np.float64)
    v = v / np.linalg.norm(v)
    a = int(np.argmax(np.abs(v)))
    return ("+" if v[a] >= 0 else "-") + "xyz"[a], float(abs(v[a]))


def _closeness(cosine: float) -> float:
    """1 on the axis, falling linearly in the cosine to 0 at 45° (where two axes are equally near)."""
    c45 = math.cos(math.radians(45.0))
    return float(np.clip((cosine - c45) / (1.0 - c45), 0.0, 1.0))


def user_up_axis(axis: str, detail: str = "--up") -> UpAxisEstimate:
    """An axis the user chose (confidence 1)."""
    return UpAxisEstimate(check_up_axis(axis), axis_vector(axis), 1.0, "user", detail)


def default_up_axis(detail: str = "nothing to estimate it from") -> UpAxisEstimate:
    """:data:`DEFAULT_UP_AXIS` with confidence 0."""
    return UpAxisEstimate(DEFAULT_UP_AXIS, axis_vector(DEFAULT_UP_AXIS), 0.0, "default", detail)


# ---------------------------------------------------------------------------------------------- cameras
def up_from_viewmats(viewmats: Tensor | np.ndarray, detail: str = "") -> UpAxisEstimate | None:
    """The up axis of cameras: the mean of their world-space up vectors, snapped (see the module docstring).

    Args:
        viewmats: (C, 4, 4) (or (C, 3, 3)+) OpenCV world-to-camera transforms; only the rotations are used.
        detail: the estimate's ``detail`` (e.g. which file the cameras came from).

    Returns:
        The estimate (source "cameras"), or None for no cameras or when the up vectors cancel out exactly.
    """
    R = torch.as_tensor(viewmats).detach().cpu().to(torch.float64).numpy()[:, :3, :3] if len(viewmats) else None
    if R is None or len(R) == 0:
        return None
    ups = -R[:, 1, :]  # camera y points down the image: up is minus the camera's y axis, in world coordinates
    ups = ups / np.clip(np.linalg.norm(ups, axis=1, keepdims=True), 1e-12, None)
    mean = ups.mean(axis=0)
    norm = float(np.linalg.norm(mean))
    if not math.isfinite(norm) or norm < 1e-9:
        return None
    axis, cosine = snap_to_axis(mean)
    confidence = min(1.0, 2.0 * norm) * _closeness(cosine)
    label = detail or f"{len(R)} camera{'s' if len(R) != 1 else ''}"
    return UpAxisEstimate(axis, mean / norm, float(confidence), "cameras", label)


def up_from_cameras(cameras: Any, detail: str = "") -> UpAxisEstimate | None:
    """:func:`up_from_viewmats` of a :class:`~gaussedit.cameras.Cameras` batch (None when it is empty)."""
    return up_from_viewmats(cameras.viewmats, detail) if cameras is not None and len(cameras) else None


# ---------------------------------------------------------------------------------------------- scene
@dataclass(frozen=True)
class SupportScores:
    """What :func:`support_scores` measures, per candidate direction (in :data:`UP_AXES` order).

    Attributes:
        shares: (6,) the share of horizontal bottom-slab surface of each direction (sums to 1; zeros when none).
        vectors: (6, 3) mean oriented normal of each direction's supporting Gaussians (the direction where none).
        counts: (6,) effective number of Gaussians behind each share (``(sum w)^2 / sum w^2``).
        inliers: opaque Gaussians inside the robust box that took part.
    """

    shares: np.ndarray
    vectors: np.ndarray
    counts: np.ndarray
    inliers: int


def _normals_and_areas(gaussians: Any) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) unit normals (the axis of each Gaussian's smallest scale, world space) and (N,) footprint areas."""
    from gaussedit.cameras.rotations import quaternion_to_rotation_matrix

    quats = gaussians.quats.detach().cpu().to(torch.float64)
    norms = quats.norm(dim=-1, keepdim=True)
    quats = torch.where(norms > 0, quats, torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64))
    R = quaternion_to_rotation_matrix(quats).numpy()
    scales = np.exp(gaussians.log_scales.detach().cpu().to(torch.float64).numpy())
    order = np.argsort(scales, axis=1)
    smallest = order[:, 0]
    normals = np.take_along_axis(R, smallest[:, None, None].repeat(3, axis=1), axis=2)[..., 0]
    sorted_scales = np.take_along_axis(scales, order, axis=1)
    return normals, sorted_scales[:, 1] * sorted_scales[:, 2]


def support_scores(gaussians: Any, *, slab: float = SLAB_FRACTION, power: int = NORMAL_POWER) -> SupportScores | None:
    """The horizontal surface area in the bottom slab of each candidate up direction (see the module docstring).

    Args:
        gaussians: a :class:`~gaussedit.scene.Gaussians` (any device and dtype; read on the CPU in float64).
        slab: bottom-slab thickness as a fraction of the robust extent along the axis.
        power: exponent of ``|n · d|``.

    Returns:
        The scores, or None when fewer than :data:`MIN_GAUSSIANS` opaque Gaussians lie inside the robust box (the
        per-axis 1-99% quantiles of the opaque centres) or the box is a point.
    """
    if len(gaussians) < MIN_GAUSSIANS:
        return None
    means = gaussians.means.detach().cpu().to(torch.float64).numpy()
    opacity = torch.sigmoid(gaussians.opacity_logits.detach().cpu().to(torch.float64)).numpy()
    finite = np.isfinite(means).all(axis=1) & np.isfinite(opacity)
    opaque = finite & (opacity >= MIN_OPACITY)
    if opaque.sum() < MIN_GAUSSIANS:
        return None
    lo, hi = np.quantile(means[opaque], 0.01, axis=0), np.quantile(means[opaque], 0.99, axis=0)
    inlier = opaque & np.all((means >= lo) & (means <= hi), axis=1)
    extent = hi - lo
    if inlier.sum() < MIN_GAUSSIANS or not extent.max() > 0:
        return None
    extent = np.maximum(extent, 1e-6 * extent.max())  # a flat scene still has a (thin) slab along its normal
    normals, areas = _normals_and_areas(gaussians)
    x, n = means[inlier], normals[inlier]
    w = opacity[inlier] * np.nan_to_num(areas[inlier], nan=0.0, posinf=0.0)
    positive = w[w > 0]
    if positive.size == 0:
        return None
    w = np.minimum(w, np.quantile(positive, 0.99))  # a few huge Gaussians must not decide alone
    shares, vectors, counts = np.zeros(6), np.zeros((6, 3)), np.zeros(6)
    for k, axis in enumerate(UP_AXES):
        a, sign = "xyz".index(axis[1]), (1.0 if axis[0] == "+" else -1.0)
        height = sign * x[:, a]
        in_slab = height <= np.quantile(height, 0.005) + slab * extent[a]
        ws = w[in_slab] * np.abs(n[in_slab, a]) ** power
        total = ws.sum()
        shares[k] = total
        counts[k] = total**2 / np.square(ws).sum() if total > 0 else 0.0
        oriented = n[in_slab] * np.sign(sign * n[in_slab, a])[:, None]  # normals turned to face d
        mean = (ws[:, None] * oriented).sum(axis=0)
        vectors[k] = mean / np.linalg.norm(mean) if np.linalg.norm(mean) > 0 else axis_vector(axis)
    total = shares.sum()
    return SupportScores(shares / total if total > 0 else shares, vectors, counts, int(inlier.sum()))


def up_from_scene(gaussians: Any) -> UpAxisEstimate | None:
    """The up axis from the scene's support (see the module docstring); None when the scene is too small.

    The confidence is low when two directions have similar support (an isotropic blob, a cow on thin legs, a flat
    card with two flat faces) or few Gaussians carry it.
    """
    scores = support_scores(gaussians)
    if scores is None or scores.shares.max() <= 0:
        return None
    order = np.argsort(-scores.shares, kind="stable")
    best, second = int(order[0]), int(order[1])
    p1, p2 = float(scores.shares[best]), float(scores.shares[second])
    n_eff = float(scores.counts[best])
    confidence = (p1 - p2) / p1 * (n_eff / (n_eff + SUPPORT_PRIOR_COUNT))
    detail = (
        f"support {p1:.2f} of the horizontal bottom surface, next {UP_AXES[second]} {p2:.2f}, "
        f"{scores.inliers} Gaussians"
    )
    return UpAxisEstimate(UP_AXES[best], scores.vectors[best], float(confidence), "scene", detail)


# ---------------------------------------------------------------------------------------------- choice
def estimate_up_axis(
    gaussians: Any = None,
    cameras: Any = None,
    *,
    override: str | None = None,
    cameras_detail: str = "",
) -> UpAxisEstimate:
    """The up axis to use: ``override``, else the cameras, else the scene, else the default (module docstring).

    Args:
        gaussians: the scene (a :class:`~gaussedit.scene.Gaussians`), or None.
        cameras: cameras that came with the scene: a :class:`~gaussedit.cameras.Cameras`, a (C, 4, 4)
            world-to-camera tensor, or None.
        override: ``None``/``"auto"`` to estimate, or an axis from :data:`UP_AXES` (source "user").
        cameras_detail: where the cameras came from, for the estimate's ``detail``.

    Raises:
        ConfigError: ``override`` is neither "auto" nor an axis.
    """
    if override not in (None, "auto"):
        return user_up_axis(str(override))
    camera_estimate = None
    if cameras is not None:
        viewmats = cameras.viewmats if hasattr(cameras, "viewmats") else cameras
        camera_estimate = up_from_viewmats(viewmats, cameras_detail) if len(viewmats) else None
    if camera_estimate is not None and camera_estimate.confidence >= MIN_CAMERA_CONFIDENCE:
        return camera_estimate
    scene_estimate = up_from_scene(gaussians) if gaussians is not None else None
    best = max((e for e in (camera_estimate, scene_estimate) if e is not None), key=lambda e: e.confidence,
               default=None)  # fmt: skip
    if best is None:
        return default_up_axis()
    if best.confidence < MIN_SCENE_CONFIDENCE:
        why = f"the {best.source} estimate {best.axis} is ambiguous (confidence {best.confidence:.2f})"
        return default_up_axis(why)
    return best


__all__ = [
    "DEFAULT_UP_AXIS",
    "UP_AXES",
    "UP_CHOICES",
    "SupportScores",
    "UpAxisEstimate",
    "axis_vector",
    "check_up_axis",
    "default_up_axis",
    "estimate_up_axis",
    "snap_to_axis",
    "support_scores",
    "up_from_cameras",
    "up_from_scene",
    "up_from_viewmats",
    "user_up_axis",
]
