"""The ROI the user drags in the web editor: a box (optionally rotated) or a sphere, and what it selects.

The editor's gizmo and number fields edit a :class:`RoiModel`; its :meth:`RoiModel.spec` is the short spec
string shown to copy into ``gaussedit edit --roi`` (``box:`` when the box is not rotated, ``obb:`` when it is,
``sphere:``), and :meth:`RoiModel.to_roi` is that very string parsed back with :func:`gaussedit.scene.roi.parse_roi`,
so the live count of Gaussians inside is the count the command line will see.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.scene.gaussians import Gaussians
from gaussedit.scene.roi import ROI, AxisAlignedBox, OrientedBox, Sphere, format_roi_spec, parse_roi

ROI_SHAPES = ("box", "sphere")
"""The shapes the editor offers (a rotated box is written as ``obb:``)."""

_DIGITS = 6


@dataclass(frozen=True)
class RoiModel:
    """An editable ROI.

    Attributes:
        shape: ``"box"`` or ``"sphere"``.
        center: (x, y, z) in scene coordinates.
        half_extents: the box's half sizes along its own axes.
        wxyz: the box's rotation (local to world), a unit quaternion; ignored by the sphere.
        radius: the sphere's radius; ignored by the box.
    """

    shape: str
    center: tuple[float, float, float]
    half_extents: tuple[float, float, float] = (0.5, 0.5, 0.5)
    wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    radius: float = 0.5

    def __post_init__(self) -> None:
        if self.shape not in ROI_SHAPES:
            raise ConfigError(f"ROI shape {self.shape!r} is not one of {', '.join(ROI_SHAPES)}")

    # ------------------------------------------------------------------ conversions
    def spec(self) -> str:
        """The short spec string (at most 6 significant digits per number) of this ROI."""
        if self.shape == "sphere":
            roi: ROI = Sphere(self.center, max(self.radius, 1e-9))
        else:
            half = tuple(max(h, 0.0) for h in self.half_extents)
            q = _unit(self.wxyz)
            if _is_identity(q):
                c, h = np.array(self.center), np.array(half)
                roi = AxisAlignedBox(c - h, c + h)
            else:
                roi = OrientedBox(self.center, half, q)
        return format_roi_spec(roi, _DIGITS)

    def to_roi(self) -> ROI:
        """The ROI of :meth:`spec` (parsed back from it)."""
        return parse_roi(self.spec())

    @classmethod
    def from_roi(cls, roi: ROI) -> RoiModel:
        """The model of a parsed ROI (a box, an oriented box or a sphere)."""
        center = tuple(float(v) for v in roi.center.tolist())
        if isinstance(roi, Sphere):
            return cls("sphere", center, (roi.radius,) * 3, radius=roi.radius)  # type: ignore[arg-type]
        half = tuple(float(v) for v in roi.half_extents.tolist())
        wxyz = tuple(float(v) for v in roi.quaternion.tolist()) if isinstance(roi, OrientedBox) else (1.0, 0, 0, 0)
        return cls("box", center, half, wxyz, radius=float(max(half)))  # type: ignore[arg-type]

    @classmethod
    def around(cls, gaussians: Gaussians) -> RoiModel:
        """A starting box: centred on the scene's median centre, a quarter of its central (5-95%) extent."""
        means = gaussians.means.detach().to(torch.float64).cpu()
        if len(means) == 0:
            return cls("box", (0.0, 0.0, 0.0))
        lo, hi = torch.quantile(means[: 200_000], torch.tensor([0.05, 0.95], dtype=torch.float64), dim=0)
        center = means[: 200_000].median(dim=0).values
        half = ((hi - lo) / 8).clamp_min(1e-3)
        return cls("box", _round3(center.tolist()), _round3(half.tolist()), radius=round(float(half.max()), 4))

    def with_shape(self, shape: str) -> RoiModel:
        """The same place as another shape (a sphere takes the box's largest half size, and back)."""
        if shape == self.shape:
            return self
        if shape == "sphere":
            return replace(self, shape="sphere", radius=float(max(self.half_extents)))
        return replace(self, shape="box", half_extents=(self.radius,) * 3)

    # ------------------------------------------------------------------ selection
    def count_inside(self, means: Tensor) -> int:
        """How many of ``means`` (N, 3) lie inside (boundary included), by :meth:`ROI.contains`."""
        if means.shape[0] == 0:
            return 0
        return int(self.to_roi().contains(means).sum())


def _unit(q: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    norm = math.sqrt(sum(v * v for v in q))
    if not math.isfinite(norm) or norm < 1e-12:
        return (1.0, 0.0, 0.0, 0.0)
    w, x, y, z = (v / norm for v in q)
    return (w, x, y, z) if w >= 0 else (-w, -x, -y, -z)


def _is_identity(q: tuple[float, float, float, float]) -> bool:
    """Whether the rotation is the identity to the precision of the short spec string."""
    return all(abs(v) < 0.5 * 10 ** -_DIGITS for v in q[1:])


def _round3(values: list[float]) -> tuple[float, float, float]:
    return tuple(round(float(v), 4) for v in values)  # type: ignore[return-value]


def euler_deg_to_wxyz(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """The unit wxyz quaternion of extrinsic x-y-z rotations by these angles in degrees (x first)."""
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_euler("xyz", [roll, pitch, yaw], degrees=True).as_quat()
    return _unit((float(w), float(x), float(y), float(z)))


def wxyz_to_euler_deg(wxyz: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """The extrinsic x-y-z angles in degrees of a wxyz quaternion (the inverse of :func:`euler_deg_to_wxyz`)."""
    from scipy.spatial.transform import Rotation

    w, x, y, z = _unit(wxyz)
    angles = Rotation.from_quat([x, y, z, w]).as_euler("xyz", degrees=True)
    return tuple(round(float(a), 4) + 0.0 for a in angles)  # type: ignore[return-value]


def wireframe_segments(roi: RoiModel, circle_segments: int = 48) -> np.ndarray:
    """Line segments (K, 2, 3) outlining ``roi`` in its own frame (centred at 0, unrotated): a box's 12 edges,
    or a sphere's three great circles."""
    if roi.shape == "box":
        h = np.asarray(roi.half_extents, dtype=np.float32)
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float32) * h
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if (a ^ b) in (1, 2, 4)]
        return np.stack([corners[[a, b]] for a, b in edges])
    t = np.linspace(0, 2 * np.pi, circle_segments + 1, dtype=np.float32)
    c, s, z = np.cos(t), np.sin(t), np.zeros_like(t)
    circles = [np.stack(v, 1) for v in ((c, s, z), (c, z, s), (z, c, s))]
    r = float(roi.radius)
    return np.concatenate([np.stack([p[:-1], p[1:]], 1) for p in circles]).astype(np.float32) * r
