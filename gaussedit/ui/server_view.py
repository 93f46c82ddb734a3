"""The server-rendered view for weak clients: the scene drawn by a gaussedit renderer at the camera a browser
reports, sent back as an image, at a resolution that follows the frame time.

A browser in software WebGL draws a 100k-Gaussian scene at one frame in several seconds; this view needs none of
it (the page only shows an image behind the gizmo), the way nerfstudio's viewer streams renders. viser reports
each browser's camera as a camera-to-world pose in OpenCV axes (x right, y down, z forward: ``P_world = R
p_camera + t``) with a vertical field of view and the canvas size in pixels; :func:`view_cameras` turns that into
gaussedit :class:`~gaussedit.cameras.camera.Cameras` (world-to-camera). :class:`AdaptiveScale` picks the fraction
of the canvas resolution to render: it shrinks while frames take longer than its target and grows back while
they are quicker, and :class:`ServerRenderer` renders a still camera once more at full size ("refine when still").

viser-free (tested without a browser); :mod:`gaussedit.ui.app` wires it to the page.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from gaussedit.cameras.camera import Cameras
from gaussedit.cameras.rotations import quaternion_to_rotation_matrix
from gaussedit.scene.gaussians import Gaussians

logger = logging.getLogger(__name__)

VIEW_MODES = ("splats in the browser", "rendered on the server")
"""The 3D view's modes: viser's own splat renderer in the browser, or images from :class:`ServerRenderer`."""


@dataclass(frozen=True)
class BrowserCamera:
    """A browser's camera as viser reports it.

    Attributes:
        position: (3,) camera centre in scene coordinates.
        wxyz: (4,) unit quaternion of the camera-to-world rotation, OpenCV camera axes.
        fov_y: vertical field of view in radians.
        width, height: the canvas size in pixels.
    """

    position: tuple[float, float, float]
    wxyz: tuple[float, float, float, float]
    fov_y: float
    width: int
    height: int


def view_cameras(camera: BrowserCamera, scale: float = 1.0) -> Cameras:
    """One camera of ``camera`` at ``scale`` times its canvas size (at least 16 px a side), float32, CPU."""
    width = max(16, int(round(camera.width * scale)))
    height = max(16, int(round(camera.height * scale)))
    rotation = quaternion_to_rotation_matrix(torch.tensor([camera.wxyz], dtype=torch.float64))[0]  # camera -> world
    viewmat = torch.eye(4, dtype=torch.float64)
    viewmat[:3, :3] = rotation.T
    viewmat[:3, 3] = -rotation.T @ torch.tensor(camera.position, dtype=torch.float64)
    focal = 0.5 * height / math.tan(0.5 * camera.fov_y)
    K = torch.tensor([[focal, 0.0, width / 2], [0.0, focal, height / 2], [0.0, 0.0, 1.0]], dtype=torch.float64)
    return Cameras(viewmat[None].float(), K[None].float(), width, height)


@dataclass
class AdaptiveScale:
    """The fraction of the canvas resolution to render, adapted to the frame time.

    Attributes:
        target_seconds: the frame time aimed at while the camera moves.
        scale: the current fraction, in [minimum, maximum].
        minimum, maximum: its bounds.
    """

    target_seconds: float = 0.2
    scale: float = 0.5
    minimum: float = 0.125
    maximum: float = 1.0

    def update(self, seconds: float, rendered_scale: float) -> float:
        """Take the time of a frame rendered at ``rendered_scale``; the scale for the next moving frame.

        The cost of a frame grows with its pixel count (scale²), so the scale that meets the target is
        ``rendered_scale * sqrt(target / seconds)``; the step is damped (at most ×1.5 up, ÷2 down per frame).
        """
        if seconds <= 0 or not math.isfinite(seconds):
            return self.scale
        ideal = rendered_scale * math.sqrt(self.target_seconds / seconds)
        step = min(1.5, max(0.5, ideal / max(self.scale, 1e-6)))
        self.scale = min(self.maximum, max(self.minimum, self.scale * step))
        return self.scale


@dataclass
class FrameStats:
    """What the server view last did, for the page ("640x360 (scale 0.5) in 85 ms, frame 12")."""

    frames: int = 0
    width: int = 0
    height: int = 0
    scale: float = 0.0
    seconds: float = 0.0
    latency: float = 0.0  # from the camera's arrival to the image handed to viser

    def text(self) -> str:
        if self.frames == 0:
            return "no frame yet"
        return (f"{self.width}x{self.height} (scale {self.scale:.2f}) in {1000 * self.seconds:.0f} ms, "
                f"{1000 * self.latency:.0f} ms after the camera moved; frame {self.frames}")  # fmt: skip


@dataclass
class ServerRenderer:
    """Renders the scene for browsers' cameras.

    Args:
        renderer: a gaussedit renderer (``cpu`` where installed, else ``torch``).
        background: the RGB background in [0, 1] (white, as ``gaussedit render`` and the previews).
        still_seconds: after this long without a new camera, a frame below full size is rendered again at full size.
    """

    renderer: Any
    background: tuple[float, float, float] = (1.0, 1.0, 1.0)
    still_seconds: float = 0.4
    scale: AdaptiveScale = field(default_factory=AdaptiveScale)
    stats: FrameStats = field(default_factory=FrameStats)

    @torch.no_grad()
    def render(self, gaussians: Gaussians, camera: BrowserCamera, scale: float) -> np.ndarray:
        """(H, W, 3) uint8 image of ``gaussians`` seen by ``camera`` at ``scale`` of its canvas size."""
        from gaussedit.io.images import to_uint8
        from gaussedit.render import render_gaussians

        cams = view_cameras(camera, scale)
        scene = gaussians.detach().to("cpu", torch.float32)
        background = torch.tensor([self.background], dtype=torch.float32)
        images, _, _ = render_gaussians(self.renderer, scene, cams, backgrounds=background)
        return to_uint8(images[0, ..., :3].clamp(0, 1))

    def frame(self, gaussians: Gaussians, camera: BrowserCamera, *, moving: bool, camera_time: float) -> np.ndarray:
        """Render one frame: at the adaptive scale while ``moving``, else at full size; records :attr:`stats`
        and adapts the scale from the moving frames' times. ``camera_time``: ``time.monotonic()`` when the
        camera arrived."""
        scale = self.scale.scale if moving else self.scale.maximum
        start = time.monotonic()
        image = self.render(gaussians, camera, scale)
        seconds = time.monotonic() - start
        if moving:
            self.scale.update(seconds, scale)
        s = self.stats
        s.frames, s.height, s.width, s.scale = s.frames + 1, image.shape[0], image.shape[1], scale
        s.seconds, s.latency = seconds, time.monotonic() - camera_time
        return image


def server_renderer(registry: Any = None) -> ServerRenderer:
    """A :class:`ServerRenderer` on the fastest installed CPU renderer (``cpu``, else ``torch``)."""
    from gaussedit.registry import Registry

    registry = registry or Registry()
    names = registry.names("renderer")
    name = "cpu" if "cpu" in names else "torch"
    logger.info("server-rendered view: renderer %r", name)
    return ServerRenderer(registry.create("renderer", name, {}))


__all__ = ["VIEW_MODES", "AdaptiveScale", "BrowserCamera", "FrameStats", "ServerRenderer", "server_renderer",
           "view_cameras"]  # fmt: skip
