"""Regions of interest (ROI): the part of the scene an edit may change (GaussEdit, issue #4 part 1).

Three shapes, all closed (points on the boundary are inside), in world coordinates. Each has a spec string (CLI
``--roi``, TOML ``roi = "..."``) read by :func:`parse_roi` and a TOML table read by :func:`roi_from_mapping`:

* :class:`AxisAlignedBox`: ``box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX`` or ``{type="box", min=[x, y, z], max=[x, y, z]}``.
* :class:`Sphere`: ``sphere:CX,CY,CZ,R`` or ``{type="sphere", center=[x, y, z], radius=r}``.
* :class:`OrientedBox`: ``obb:CX,CY,CZ,HX,HY,HZ,QW,QX,QY,QZ`` or ``{type="obb", center=[..], half_extents=[..],
  rotation=[qw, qx, qy, qz]}`` (``rotation`` may also be a 3x3 list of rows; identity when omitted).

An oriented box is its centre, its half sizes along its own axes, and the rotation from its local frame to the
world (a wxyz quaternion, normalised; or a 3x3 matrix whose columns are the box axes in world coordinates): a
world point ``p`` is inside when ``|R^T (p - c)| <= h`` on every axis. ``aabb:`` is accepted for ``box:``.

Every ROI reports ``center`` (3,), ``half_extents`` (3,) and ``rotation`` (3, 3) of its own frame (identity for
the box and the sphere; a sphere's half extents are its radius), and ``radius_scale``: the half diagonal of a
box, the radius of a sphere. The engine places training cameras at multiples of ``radius_scale`` from the centre.

:func:`split_scene` divides a scene into the Gaussians inside (G_in, edited) and outside (G_n, kept bit for bit).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.rotations import (
    is_rotation_matrix,
    quaternion_to_rotation_matrix,
    rotation_matrix_to_quaternion,
)
from gaussedit.errors import ConfigError
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.gaussians import Gaussians
from gaussedit.scene.region import ROI

logger = logging.getLogger(__name__)

ROI_FORMS = {
    "box": "box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX",
    "sphere": "sphere:CX,CY,CZ,R",
    "obb": "obb:CX,CY,CZ,HX,HY,HZ,QW,QX,QY,QZ",
}
"""ROI type -> its spec-string form."""

_ALIASES = {"box": "box", "aabb": "box", "sphere": "sphere", "obb": "obb"}
SELECT_FORM = "select:FILE.safetensors"
"""The spec form of a saved selection (:mod:`gaussedit.scene.selection`)."""
_ALL_FORMS = " or ".join([*ROI_FORMS.values(), SELECT_FORM])


def _fmt(v: float) -> str:
    """Shortest string that parses back to the same float64."""
    return repr(float(v) + 0.0)  # + 0.0 turns -0.0 into 0.0


def _vec3(value: Any, what: str) -> tuple[float, float, float]:
    """Three finite floats, or a one-line ConfigError naming ``what``."""
    try:
        seq = [float(v) for v in (value.tolist() if isinstance(value, Tensor) else value)]
    except (TypeError, ValueError):
        raise ConfigError(f"ROI {what} is {value!r}; expected three numbers [x, y, z]") from None
    if len(seq) != 3 or not all(math.isfinite(v) for v in seq):
        raise ConfigError(f"ROI {what} is {value!r}; expected three finite numbers [x, y, z]")
    return seq[0], seq[1], seq[2]


def _uniform(n: int, generator: torch.Generator) -> Tensor:
    """(n, 3) float64 CPU uniforms in [0, 1) from ``generator`` (drawn on the generator's device)."""
    return torch.rand(n, 3, generator=generator, dtype=torch.float64, device=generator.device).cpu()


def _points64(points: Tensor) -> Tensor:
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points has shape {tuple(points.shape)}; expected (N, 3)")
    return points.detach().to(torch.float64)


class AxisAlignedBox(ROI):
    """The box ``min <= p <= max`` (per axis, boundary included). ``min == max`` on an axis is a flat box."""

    kind = "box"

    def __init__(self, min: Sequence[float] | Tensor, max: Sequence[float] | Tensor) -> None:
        lo, hi = _vec3(min, "box min"), _vec3(max, "box max")
        for axis, a, b in zip("xyz", lo, hi):
            if a > b:
                raise ConfigError(f"box min {_fmt(a)} > max {_fmt(b)} on the {axis} axis; expected XMIN <= XMAX etc.")
        if lo == hi:
            raise ConfigError("box min equals max on every axis; the box has no size")
        self._min = torch.tensor(lo, dtype=torch.float64)
        self._max = torch.tensor(hi, dtype=torch.float64)

    @property
    def min(self) -> Tensor:
        """(3,) float64 lower corner."""
        return self._min.clone()

    @property
    def max(self) -> Tensor:
        """(3,) float64 upper corner."""
        return self._max.clone()

    @property
    def center(self) -> Tensor:
        return (self._min + self._max) / 2

    @property
    def half_extents(self) -> Tensor:
        return (self._max - self._min) / 2

    def contains(self, points: Tensor) -> Tensor:
        p = _points64(points)
        lo, hi = self._min.to(p.device), self._max.to(p.device)
        return ((p >= lo) & (p <= hi)).all(dim=1)

    def to_spec(self) -> str:
        return "box:" + ",".join(_fmt(v) for v in [*self._min.tolist(), *self._max.tolist()])

    def _sample_local(self, n: int, generator: torch.Generator) -> Tensor:
        return self._min + _uniform(n, generator) * (self._max - self._min)


class OrientedBox(ROI):
    """A box of half sizes ``half_extents`` along its own axes, centred at ``center``, rotated by ``rotation``
    (local to world: a wxyz quaternion (4,), normalised here, or a (3, 3) rotation matrix)."""

    kind = "obb"

    def __init__(
        self,
        center: Sequence[float] | Tensor,
        half_extents: Sequence[float] | Tensor,
        rotation: Sequence[float] | Sequence[Sequence[float]] | Tensor = (1.0, 0.0, 0.0, 0.0),
    ) -> None:
        self._center = torch.tensor(_vec3(center, "obb center"), dtype=torch.float64)
        h = _vec3(half_extents, "obb half_extents")
        if any(v < 0 for v in h):
            raise ConfigError(f"obb half_extents {list(h)} must not be negative")
        if not any(v > 0 for v in h):
            raise ConfigError("obb half_extents are all zero; the box has no size")
        self._half = torch.tensor(h, dtype=torch.float64)
        self._quat = _rotation_to_quat(rotation)
        self._rotation = quaternion_to_rotation_matrix(self._quat)

    @property
    def center(self) -> Tensor:
        return self._center.clone()

    @property
    def half_extents(self) -> Tensor:
        return self._half.clone()

    @property
    def rotation(self) -> Tensor:
        return self._rotation.clone()

    @property
    def quaternion(self) -> Tensor:
        """(4,) float64 unit wxyz quaternion (w >= 0) of :attr:`rotation`."""
        return self._quat.clone()

    def contains(self, points: Tensor) -> Tensor:
        p = _points64(points)
        local = (p - self._center.to(p.device)) @ self._rotation.to(p.device)  # rows: R^T (p - c)
        return (local.abs() <= self._half.to(p.device)).all(dim=1)

    def to_spec(self) -> str:
        values = [*self._center.tolist(), *self._half.tolist(), *self._quat.tolist()]
        return "obb:" + ",".join(_fmt(v) for v in values)

    def _sample_local(self, n: int, generator: torch.Generator) -> Tensor:
        local = (2 * _uniform(n, generator) - 1) * self._half
        return self._center + local @ self._rotation.T


class Sphere(ROI):
    """The ball ``|p - center| <= radius``."""

    kind = "sphere"

    def __init__(self, center: Sequence[float] | Tensor, radius: float) -> None:
        self._center = torch.tensor(_vec3(center, "sphere center"), dtype=torch.float64)
        try:
            r = float(radius)
        except (TypeError, ValueError):
            raise ConfigError(f"sphere radius is {radius!r}; expected a positive number") from None
        if not (math.isfinite(r) and r > 0):
            raise ConfigError(f"sphere radius {radius!r} must be a positive number")
        self._radius = r

    @property
    def radius(self) -> float:
        return self._radius

    @property
    def center(self) -> Tensor:
        return self._center.clone()

    @property
    def half_extents(self) -> Tensor:
        return torch.full((3,), self._radius, dtype=torch.float64)

    @property
    def radius_scale(self) -> float:
        return self._radius

    def contains(self, points: Tensor) -> Tensor:
        p = _points64(points)
        d2 = ((p - self._center.to(p.device)) ** 2).sum(dim=1)
        return d2 <= self._radius**2

    def to_spec(self) -> str:
        return "sphere:" + ",".join(_fmt(v) for v in [*self._center.tolist(), self._radius])

    def _sample_local(self, n: int, generator: torch.Generator) -> Tensor:
        direction = torch.randn(n, 3, generator=generator, dtype=torch.float64, device=generator.device).cpu()
        direction = direction / direction.norm(dim=1, keepdim=True).clamp_min(1e-300)
        u = torch.rand(n, 1, generator=generator, dtype=torch.float64, device=generator.device).cpu()
        return self._center + direction * (self._radius * u.pow(1.0 / 3.0))


def _rotation_to_quat(rotation: Any) -> Tensor:
    """(4,) float64 unit wxyz quaternion (w >= 0) of a quaternion (4,) or a 3x3 rotation matrix."""
    try:
        r = torch.as_tensor(rotation.tolist() if isinstance(rotation, Tensor) else rotation, dtype=torch.float64)
    except (TypeError, ValueError, RuntimeError):
        raise ConfigError(f"obb rotation is {rotation!r}; expected a wxyz quaternion or a 3x3 matrix") from None
    if not torch.isfinite(r).all():
        raise ConfigError("obb rotation has non-finite values; expected a wxyz quaternion or a 3x3 matrix")
    if r.shape == (4,):
        norm = float(r.norm())
        if norm < 1e-12:
            raise ConfigError("obb rotation quaternion is zero; expected a non-zero QW,QX,QY,QZ (1,0,0,0 = none)")
        q = r if abs(norm - 1.0) < 1e-12 else r / norm  # keep unit input as is, so specs round-trip exactly
        return -q if q[0] < 0 else q
    if r.shape == (3, 3):
        if not is_rotation_matrix(r, atol=1e-4):
            raise ConfigError("obb rotation matrix is not a rotation (orthonormal, determinant +1)")
        return rotation_matrix_to_quaternion(r)
    raise ConfigError(
        f"obb rotation has shape {tuple(r.shape)}; expected a wxyz quaternion (4 numbers) or a 3x3 matrix"
    )


# ---------------------------------------------------------------------------------------------- parsing
def parse_roi(spec: str) -> ROI:
    """An ROI from its spec string (see the module docstring for the forms).

    Raises:
        ConfigError: one line showing the expected form, for an unknown type, a wrong count of numbers,
            non-numbers, min > max, a non-positive radius, a zero quaternion.
    """
    if not isinstance(spec, str):
        raise ConfigError(f"ROI is {spec!r}; expected a string like {_ALL_FORMS}")
    head, sep, body = spec.strip().partition(":")
    if sep and head.strip().lower() == "select":
        from gaussedit.scene.selection import Selection

        if not body.strip():
            raise ConfigError(f"ROI {spec!r} names no file; expected {SELECT_FORM}")
        return Selection.load(body.strip())
    kind = _ALIASES.get(head.strip().lower())
    if not sep or kind is None:
        raise ConfigError(f"ROI {spec!r} is not valid; expected {_ALL_FORMS}")
    form = ROI_FORMS[kind]
    parts = [p.strip() for p in body.split(",")] if body.strip() else []
    values = []
    for part in parts:
        try:
            v = float(part)
        except ValueError:
            raise ConfigError(f"ROI {spec!r}: {part!r} is not a number; expected {form}") from None
        if not math.isfinite(v):
            raise ConfigError(f"ROI {spec!r}: {part!r} is not a finite number; expected {form}")
        values.append(v)
    expected = form.count(",") + 1
    if len(values) != expected:
        raise ConfigError(f"ROI {spec!r} has {len(values)} numbers; expected {expected}: {form}")
    try:
        if kind == "box":
            return AxisAlignedBox(values[:3], values[3:])
        if kind == "sphere":
            return Sphere(values[:3], values[3])
        return OrientedBox(values[:3], values[3:6], values[6:])
    except ConfigError as exc:
        reason = str(exc).split("; expected")[0]
        raise ConfigError(f"ROI {spec!r}: {reason}; expected {form}") from None


def format_roi_spec(roi: ROI, digits: int = 6) -> str:
    """A short spec string of ``roi``: each number with at most ``digits`` significant digits (``-0`` -> ``0``).

    Unlike :meth:`ROI.to_spec` (exact, for round trips) this is for people to read and copy; parse it back with
    :func:`parse_roi` for the ROI it names (which may differ from ``roi`` in the last digits).
    """
    kind, _, body = roi.to_spec().partition(":")
    numbers = []
    for part in body.split(","):
        text = f"{float(part):.{digits}g}"
        numbers.append("0" if float(text) == 0 else text)
    return f"{kind}:{','.join(numbers)}"


_MAPPING_KEYS = {
    "box": ("min", "max"),
    "sphere": ("center", "radius"),
    "obb": ("center", "half_extents", "rotation"),
}


def roi_from_mapping(mapping: Mapping[str, Any]) -> ROI:
    """An ROI from a TOML table: ``{spec="box:..."}`` or ``{type="box", min=[..], max=[..]}``,
    ``{type="sphere", center=[..], radius=r}``, ``{type="obb", center=[..], half_extents=[..],
    rotation=[qw, qx, qy, qz]}`` (``rotation`` optional, identity by default; a 3x3 list of rows also works).

    Raises:
        ConfigError: unknown type or keys, missing keys, bad values.
    """
    if isinstance(mapping, ROI):
        return mapping
    if isinstance(mapping, str):
        return parse_roi(mapping)
    if not isinstance(mapping, Mapping):
        raise ConfigError(f"ROI is {mapping!r}; expected a table with 'type' or a string like {_ALL_FORMS}")
    if str(mapping.get("type", "")).strip().lower() == "select":
        extra = sorted(set(mapping) - {"type", "path"})
        if extra or "path" not in mapping:
            raise ConfigError("ROI select takes one key, path (the selection file): {type = \"select\", path = ...}")
        return parse_roi(f"select:{mapping['path']}")
    if "spec" in mapping:
        extra = sorted(set(mapping) - {"spec"})
        if extra:
            raise ConfigError(f"ROI table with 'spec' takes no other keys; remove {', '.join(extra)}")
        return parse_roi(mapping["spec"])
    kind = _ALIASES.get(str(mapping.get("type", "")).strip().lower())
    if kind is None:
        raise ConfigError(f"ROI type is {mapping.get('type')!r}; expected 'box', 'sphere' or 'obb'")
    allowed = _MAPPING_KEYS[kind]
    extra = sorted(set(mapping) - {"type", *allowed})
    if extra:
        raise ConfigError(f"ROI {kind} got unknown keys {', '.join(extra)}; expected {', '.join(allowed)}")
    required = allowed[:2] if kind == "obb" else allowed
    missing = [k for k in required if k not in mapping]
    if missing:
        raise ConfigError(f"ROI {kind} is missing {', '.join(missing)}; expected keys {', '.join(allowed)}")
    if kind == "box":
        return AxisAlignedBox(mapping["min"], mapping["max"])
    if kind == "sphere":
        return Sphere(mapping["center"], mapping["radius"])
    return OrientedBox(mapping["center"], mapping["half_extents"], mapping.get("rotation", (1.0, 0.0, 0.0, 0.0)))


def resolve_roi(spec: str | Mapping[str, Any] | ROI | None) -> ROI:
    """A pipeline's ``roi`` (spec string or table) as an :class:`ROI`.

    Raises:
        ConfigError: no ROI given, or a bad one.
    """
    if spec is None or (isinstance(spec, str) and not spec.strip()):
        raise ConfigError("no ROI given: pass --roi box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX (or sphere:/obb:) or set roi")
    if isinstance(spec, ROI):
        return spec
    return parse_roi(spec) if isinstance(spec, str) else roi_from_mapping(spec)


# ---------------------------------------------------------------------------------------------- split
@dataclass
class RoiSplit:
    """A scene divided by an ROI.

    Attributes:
        roi: the region.
        inside_mask: (N,) bool on the scene's device, True for Gaussians whose centre is inside.
        inside: G_in, the Gaussians inside, in scene order.
        outside: G_n, the Gaussians outside, in scene order (bit-identical rows of the scene).
        n_inside, n_outside: their counts.
    """

    roi: ROI
    inside_mask: Tensor
    inside: Gaussians
    outside: Gaussians
    n_inside: int
    n_outside: int

    @property
    def inside_indices(self) -> Tensor:
        """(n_inside,) int64 scene rows of G_in, ascending."""
        return torch.nonzero(self.inside_mask, as_tuple=False)[:, 0]

    @property
    def outside_indices(self) -> Tensor:
        """(n_outside,) int64 scene rows of G_n, ascending."""
        return torch.nonzero(~self.inside_mask, as_tuple=False)[:, 0]


def split_scene(gaussians: Gaussians, roi: ROI) -> RoiSplit:
    """Split a scene into the Gaussians whose centres lie inside ``roi`` (G_in) and the rest (G_n).

    Raises:
        ConfigError: when no Gaussian is inside; the message gives the scene's Gaussian count and bounding box
            so the ROI can be fixed.
    """
    n = len(gaussians)
    if n == 0:
        raise ConfigError("the scene has no Gaussians, so no ROI can select any; load a non-empty scene")
    mask = roi.select_rows(gaussians.means, lambda: scene_fingerprint(gaussians))
    n_inside = int(mask.sum())
    if n_inside == 0:
        lo, hi = gaussians.bounding_box()
        box = ",".join(f"{v:.4g}" for v in [*lo.tolist(), *hi.tolist()])
        raise ConfigError(
            f"ROI {roi.to_spec()} contains none of the scene's {n} Gaussians; the scene's centres span "
            f"box:{box}; move or enlarge the ROI"
        )
    split = RoiSplit(roi, mask, gaussians.subset(mask), gaussians.subset(~mask), n_inside, n - n_inside)
    logger.info("ROI %s: %d Gaussians inside (G_in), %d outside (G_n)", roi.to_spec(), n_inside, n - n_inside)
    return split

