"""Orbit cameras around a centre: the random training view sampler and evenly spaced preview orbits.

Spherical coordinates, relative to the world ``up`` axis (``up_axis``, one of "+z", "-z", "+y", "-y", "+x",
"-x"; "-y" suits COLMAP/OpenCV captures, "+y" OpenGL/Blender-like scenes):

* **azimuth 0** puts the camera on the **+x** side of the centre (on the +y side when the up axis is ±x), and
  the azimuth grows counter-clockwise seen from above (right-handed about ``up``): with up "+z", azimuth 90° is
  the +y side.
* **elevation** is the angle above the horizontal plane through the centre: positive is above (towards up),
  90° looks straight down.
* **radius** is the camera's distance to the look-at point, **fov** the horizontal field of view in degrees.

Every camera looks at its target (the centre, optionally jittered) with its image "up" towards world up, in the
OpenCV convention (:func:`~gaussedit.cameras.camera.look_at`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.errors import ConfigError
from gaussedit.registry.spec import ComponentSpec

UP_AXES = ("+z", "-z", "+y", "-y", "+x", "-x")


def orbit_basis(up_axis: str, *, dtype: torch.dtype = torch.float64) -> tuple[Tensor, Tensor, Tensor]:
    """World directions of an orbit frame: (up, azimuth-0 direction, azimuth-90° direction), each (3,).

    The three form a right-handed set: ``a90 = up x a0``.

    Raises:
        ConfigError: for an unknown ``up_axis``.
    """
    if up_axis not in UP_AXES:
        raise ConfigError(f"up_axis {up_axis!r} is not valid; expected one of {', '.join(UP_AXES)}")
    axis = "xyz".index(up_axis[1])
    up = torch.zeros(3, dtype=dtype)
    up[axis] = 1.0 if up_axis[0] == "+" else -1.0
    a0 = torch.zeros(3, dtype=dtype)
    a0[1 if axis == 0 else 0] = 1.0
    return up, a0, torch.linalg.cross(up, a0)


def orbit_eyes(center: Tensor, radius: Tensor, elevation_deg: Tensor, azimuth_deg: Tensor, up_axis: str) -> Tensor:
    """Camera positions on spheres around ``center``.

    Args:
        center: (3,) or (C, 3) points the cameras orbit.
        radius, elevation_deg, azimuth_deg: (C,) spherical coordinates (see the module docstring).
        up_axis: world up axis.

    Returns:
        (C, 3) eye positions in the dtype of ``radius``.
    """
    dtype = radius.dtype
    up, a0, a90 = orbit_basis(up_axis, dtype=dtype)
    el, az = torch.deg2rad(elevation_deg), torch.deg2rad(azimuth_deg)
    direction = (
        torch.cos(el)[:, None] * (torch.cos(az)[:, None] * a0 + torch.sin(az)[:, None] * a90)
        + torch.sin(el)[:, None] * up
    )
    return center.to(dtype).reshape(-1, 3) + radius[:, None] * direction


@dataclass
class OrbitConfig:
    """Ranges of the random orbit view sampler (uniform in each range, elevation uniform in degrees).

    Attributes:
        radius_range: camera distance range, in multiples of the ``radius_scale`` the engine passes (the ROI's
            half diagonal).
        elevation_range_deg: elevation range in degrees, in [-90, 90].
        azimuth_range_deg: azimuth range in degrees (0 = the +x side; see the module docstring).
        fov_range_deg: horizontal field of view range in degrees, in (0, 180).
        width, height: image size in pixels.
        up_axis: world up axis, one of "+z", "-z", "+y", "-y", "+x", "-x".
        center_jitter: look-at point jitter: each coordinate moves uniformly by up to
            ``center_jitter * radius_scale``; 0 looks exactly at the centre.
    """

    radius_range: tuple[float, float] = (2.5, 3.5)
    elevation_range_deg: tuple[float, float] = (-10.0, 45.0)
    azimuth_range_deg: tuple[float, float] = (-180.0, 180.0)
    fov_range_deg: tuple[float, float] = (40.0, 70.0)
    width: int = 64
    height: int = 64
    up_axis: str = "+z"
    center_jitter: float = 0.0


RANGE_BOUNDS: dict[str, tuple[float, float, bool]] = {
    "radius_range": (0.0, math.inf, False),
    "elevation_range_deg": (-90.0, 90.0, True),
    "azimuth_range_deg": (-math.inf, math.inf, True),
    "fov_range_deg": (0.0, 180.0, False),
}
"""Range fields of the orbit-style samplers -> (low bound, high bound, bounds included)."""


def validate_camera_config(config: Any, label: str) -> None:
    """Checks shared by the orbit-style samplers: each :data:`RANGE_BOUNDS` field the config has, ``width``,
    ``height`` and ``up_axis``. Raises :class:`ConfigError` (one line, ``label`` and the field) on the first."""
    for name, (lo, hi, closed) in RANGE_BOUNDS.items():
        if not hasattr(config, name):
            continue
        rng = getattr(config, name)
        try:
            a, b = (float(v) for v in rng)
        except (TypeError, ValueError):
            raise ConfigError(f"{label} {name} is {rng!r}; expected two numbers [low, high]") from None
        inside = all((lo <= v <= hi) if closed else (lo < v < hi) for v in (a, b))
        if not (math.isfinite(a) and math.isfinite(b)) or a > b or not inside:
            bounds = f"[{lo:g}, {hi:g}]" if closed else f"({lo:g}, {hi:g})"
            raise ConfigError(f"{label} {name} is {list(rng)}; expected low <= high, both in {bounds}")
    if int(config.width) <= 0 or int(config.height) <= 0:
        raise ConfigError(f"{label} image size {config.width}x{config.height} must be positive")
    if config.up_axis not in UP_AXES:
        raise ConfigError(f"{label} up_axis {config.up_axis!r} is not valid; expected one of {', '.join(UP_AXES)}")


def validate_orbit_config(config: OrbitConfig) -> None:
    """Raise :class:`ConfigError` (one line, naming the field) for an unusable config."""
    validate_camera_config(config, "orbit")
    if not (math.isfinite(config.center_jitter) and config.center_jitter >= 0):
        raise ConfigError(f"orbit center_jitter is {config.center_jitter}; expected a number >= 0")


def lerp_range(u: Tensor, rng: Sequence[float]) -> Tensor:
    """``low + u (high − low)``: uniform draws u in [0, 1) mapped onto a [low, high] range, same shape and dtype."""
    return float(rng[0]) + u * (float(rng[1]) - float(rng[0]))


def output_dtype(center: Tensor) -> torch.dtype:
    """The dtype of sampled cameras: the centre's floating dtype, else float32."""
    return center.dtype if center.is_floating_point() else torch.float32


def orbit_cameras(
    target: Tensor,
    radius: Tensor,
    elevation_deg: Tensor,
    azimuth_deg: Tensor,
    fov_deg: Tensor,
    *,
    width: int,
    height: int,
    up_axis: str,
) -> Cameras:
    """Cameras at spherical coordinates around ``target``, looking at it, image up towards world up.

    Args:
        target: (3,), (1, 3) or (C, 3) float64 look-at points (the orbit centres).
        radius, elevation_deg, azimuth_deg, fov_deg: (C,) float64 distance, angles and horizontal field of view
            (see the module docstring).
        width, height: image size in pixels.
        up_axis: world up axis.

    Returns:
        C float64 CPU cameras (callers move them to their device and dtype).
    """
    eyes = orbit_eyes(target, radius, elevation_deg, azimuth_deg, up_axis)
    up, _, _ = orbit_basis(up_axis)
    viewmats = look_at(eyes, target, up)
    Ks = intrinsics_from_fov(fov_deg, int(width), int(height), dtype=torch.float64)
    return Cameras(viewmats, Ks, int(width), int(height))


class OrbitViewSampler:
    """Random cameras on a spherical shell around a centre (the :class:`~gaussedit.protocols.ViewSampler` of
    GaussEdit's training loop).

    Each call draws one (batch, 7) uniform tensor from ``generator`` (radius, elevation, azimuth, fov, and three
    jitter coordinates), so the same generator state gives the same cameras, bit for bit.
    """

    def __init__(self, config: OrbitConfig | None = None) -> None:
        self.config = config if config is not None else OrbitConfig()
        validate_orbit_config(self.config)

    def sample(
        self, batch: int, *, center: Tensor | Sequence[float], radius_scale: float, generator: torch.Generator
    ) -> Cameras:
        """``batch`` cameras looking at ``center`` (3,), distances in multiples of ``radius_scale``.

        Returns:
            Cameras on the device of ``center`` (CPU for a sequence), in its floating dtype (float32 otherwise).
        """
        cfg = self.config
        if batch < 1:
            raise ConfigError(f"view batch size is {batch}; expected at least 1")
        if not (math.isfinite(radius_scale) and radius_scale > 0):
            raise ConfigError(f"radius_scale is {radius_scale}; expected a positive scene size")
        center_t = torch.as_tensor(center)
        out_dtype, device = output_dtype(center_t), center_t.device
        u = torch.rand(batch, 7, generator=generator, dtype=torch.float64, device=generator.device).cpu()
        radius = lerp_range(u[:, 0], cfg.radius_range) * radius_scale
        elevation = lerp_range(u[:, 1], cfg.elevation_range_deg)
        azimuth = lerp_range(u[:, 2], cfg.azimuth_range_deg)
        fov = lerp_range(u[:, 3], cfg.fov_range_deg)
        target = center_t.detach().cpu().to(torch.float64).reshape(1, 3) + (
            (2 * u[:, 4:7] - 1) * cfg.center_jitter * radius_scale
        )
        cams = orbit_cameras(
            target, radius, elevation, azimuth, fov, width=cfg.width, height=cfg.height, up_axis=cfg.up_axis
        )
        return cams.to(device, out_dtype)


def orbit_views(
    n: int,
    *,
    center: Tensor | Sequence[float],
    radius: float,
    elevation_deg: float,
    fov_deg: float,
    width: int,
    height: int,
    up_axis: str = "+z",
    azimuth_start_deg: float = 0.0,
) -> Cameras:
    """``n`` cameras at evenly spaced azimuths ``azimuth_start_deg + 360 i / n`` around ``center`` (3,), for
    previews and evaluation (see the module docstring for the angles).

    Returns:
        Cameras on the device of ``center``, in its floating dtype (float32 otherwise).

    Raises:
        ConfigError: for n < 1, a non-positive radius or size, an elevation outside [-90, 90] or a field of view
            outside (0, 180).
    """
    if n < 1:
        raise ConfigError(f"orbit view count is {n}; expected at least 1")
    if not (radius > 0 and math.isfinite(radius)):
        raise ConfigError(f"orbit radius is {radius}; expected a positive distance")
    if not -90 <= elevation_deg <= 90:
        raise ConfigError(f"orbit elevation is {elevation_deg} degrees; expected a value in [-90, 90]")
    if not 0 < fov_deg < 180:
        raise ConfigError(f"orbit field of view is {fov_deg} degrees; expected a value in (0, 180)")
    if not math.isfinite(azimuth_start_deg):
        raise ConfigError(f"orbit start azimuth is {azimuth_start_deg} degrees; expected a finite angle")
    if width <= 0 or height <= 0:
        raise ConfigError(f"orbit image size {width}x{height} must be positive")
    center_t = torch.as_tensor(center)
    out_dtype, device = output_dtype(center_t), center_t.device
    target = center_t.detach().cpu().to(torch.float64).reshape(1, 3)
    azimuth = azimuth_start_deg + 360.0 * torch.arange(n, dtype=torch.float64) / n
    full = [torch.full((n,), float(v), dtype=torch.float64) for v in (radius, elevation_deg, fov_deg)]
    cams = orbit_cameras(
        target, full[0], full[1], azimuth, full[2], width=width, height=height, up_axis=up_axis
    )
    return cams.to(device, out_dtype)


SPEC = ComponentSpec(
    kind="view_sampler",
    description="random orbit cameras around the ROI (radius, elevation, azimuth and fov ranges, seeded)",
    config=OrbitConfig,
    build=lambda cfg, ctx: OrbitViewSampler(cfg),
)
