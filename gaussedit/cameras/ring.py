"""Ring cameras: the view sampler of multi-view (MVDream-like) models, whose samples are ``frames`` views of one
object taken at evenly spaced azimuths with one shared elevation, distance and field of view.

A batch of B cameras is ``B // frames`` rings, consecutive in the batch (cameras ``k * frames`` to
``(k + 1) * frames - 1`` form ring k). Ring k has one radius r_k, elevation e_k, field of view f_k (uniform in
the configured ranges) and azimuth start a_k (uniform in [0, 360), or 0 with ``random_azimuth = false``); its
camera j sits at azimuth ``a_k + 360 j / frames``. The angles follow :mod:`gaussedit.cameras.orbit` (azimuth 0 on
the +x side, counter-clockwise about ``up_axis``; elevation above the horizontal plane through the centre), and
every camera looks at the centre with image up towards world up (OpenCV axes).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.cameras.orbit import lerp_range, orbit_cameras, output_dtype, validate_camera_config
from gaussedit.errors import ConfigError
from gaussedit.registry.spec import ComponentSpec


@dataclass
class RingConfig:
    """Parameters of the ring view sampler (entry point ``ring``).

    Attributes:
        frames: cameras per ring (MVDream: 4, 90 degrees apart); the batch must be a multiple of it.
        radius_range: camera distance range, in multiples of the ``radius_scale`` the engine passes (the ROI's
            half diagonal); one draw per ring.
        elevation_range_deg: elevation range in degrees, in [-90, 90]; one draw per ring.
        fov_range_deg: horizontal field of view range in degrees, in (0, 180); one draw per ring.
        width, height: image size in pixels (the engine rescales the cameras to the step's render resolution).
        up_axis: world up axis, one of "+z", "-z", "+y", "-y", "+x", "-x".
        random_azimuth: draw each ring's first azimuth uniformly in [0, 360); false starts every ring at 0 (the
            ROI's +x side).
    """

    frames: int = 4
    radius_range: tuple[float, float] = (2.5, 3.5)
    elevation_range_deg: tuple[float, float] = (0.0, 30.0)
    fov_range_deg: tuple[float, float] = (40.0, 60.0)
    width: int = 256
    height: int = 256
    up_axis: str = "+z"
    random_azimuth: bool = True


def validate_ring_config(config: RingConfig) -> None:
    """Raise :class:`ConfigError` (one line, naming the field) for an unusable config."""
    if int(config.frames) < 1:
        raise ConfigError(f"ring frames is {config.frames}; expected at least 1 camera per ring")
    validate_camera_config(config, "ring")


class RingViewSampler:
    """Rings of ``frames`` cameras evenly spaced in azimuth (the :class:`~gaussedit.protocols.ViewSampler` for
    multi-view regularisers; see the module docstring).

    Each call draws one (batch // frames, 4) float64 uniform tensor from ``generator`` (radius, elevation, fov,
    azimuth start, whatever ``random_azimuth`` says), so the same generator state gives the same cameras, bit for
    bit.

    Attributes:
        config: the validated :class:`RingConfig`.
        frames: cameras per ring (``config.frames``).
    """

    def __init__(self, config: RingConfig | None = None) -> None:
        self.config = config if config is not None else RingConfig()
        validate_ring_config(self.config)
        self.frames = int(self.config.frames)

    def sample(
        self, batch: int, *, center: Tensor | Sequence[float], radius_scale: float, generator: torch.Generator
    ) -> Cameras:
        """``batch`` cameras (``batch // frames`` rings) looking at ``center`` (3,), distances in multiples of
        ``radius_scale``.

        Returns:
            Cameras on the device of ``center`` (CPU for a sequence), in its floating dtype (float32 otherwise).

        Raises:
            ConfigError: ``batch`` is not a positive multiple of ``frames``, or ``radius_scale`` is not positive.
        """
        cfg, frames = self.config, self.frames
        if batch < 1 or batch % frames:
            raise ConfigError(
                f"view batch size is {batch} but the ring sampler draws rings of {frames} cameras; set "
                f"edit.batch_size to a multiple of {frames} (or the ring's frames to a divisor of {batch})"
            )
        if not (math.isfinite(radius_scale) and radius_scale > 0):
            raise ConfigError(f"radius_scale is {radius_scale}; expected a positive scene size")
        center_t = torch.as_tensor(center)
        out_dtype, device = output_dtype(center_t), center_t.device
        rings = batch // frames
        u = torch.rand(rings, 4, generator=generator, dtype=torch.float64, device=generator.device).cpu()
        radius = lerp_range(u[:, 0], cfg.radius_range) * radius_scale
        elevation = lerp_range(u[:, 1], cfg.elevation_range_deg)
        fov = lerp_range(u[:, 2], cfg.fov_range_deg)
        start = 360.0 * u[:, 3] if cfg.random_azimuth else torch.zeros(rings, dtype=torch.float64)
        steps = 360.0 * torch.arange(frames, dtype=torch.float64) / frames
        azimuth = (start[:, None] + steps[None, :]).reshape(batch)
        target = center_t.detach().cpu().to(torch.float64).reshape(1, 3)
        cams = orbit_cameras(
            target,
            radius.repeat_interleave(frames),
            elevation.repeat_interleave(frames),
            azimuth,
            fov.repeat_interleave(frames),
            width=cfg.width,
            height=cfg.height,
            up_axis=cfg.up_axis,
        )
        return cams.to(device, out_dtype)


SPEC = ComponentSpec(
    kind="view_sampler",
    description="rings of `frames` cameras evenly spaced in azimuth, one elevation/radius/fov per ring (MVDream)",
    config=RingConfig,
    build=lambda cfg, ctx: RingViewSampler(cfg),
)
