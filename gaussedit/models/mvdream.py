"""MVDream's camera conditioning, computed from gaussedit's OpenCV cameras and the scene frame.

MVDream (Shi et al. 2023) conditions its UNet on a (B, 16) camera per view: the flattened (row-major) 4x4
camera-to-world matrix in its training frame, with the camera position scaled to unit length. MVDream's own
``get_camera(num_frames, elevation, azimuth_start)`` builds them as:

* in a y-up frame, camera position p = (cos e · sin a, sin e, cos e · cos a) for elevation e and azimuth a, looking
  at the origin with up (0, 1, 0), axes in OpenGL's convention (columns: right, up, backward = −forward);
* the matrix is then left-multiplied by ``flip_yz`` ((x, y, z) -> (x, −z, y)): the frame becomes z-up ("Blender"),
  where p = (cos e · sin a, −cos e · cos a, sin e): azimuth 0 is the −y side and azimuth 90° the +x side.

gaussedit expresses each camera in the *scene frame* of the edit (``docs/models.md``):

1. centre on the ROI (``object_center``) and rotate into the ROI frame (``object_rotation``, local axes as columns)
   composed with the orbit frame of the up axis (:func:`gaussedit.cameras.orbit.orbit_basis`): MVDream's x, y and
   z axes are the ROI's orbit azimuth-0 direction, azimuth-90° direction and up direction;
2. OpenCV camera axes (x right, y down, z forward) become OpenGL's (x right, y up, z backward):
   R_gl = R_cv · diag(1, −1, −1);
3. rotate about MVDream's z axis by ``azimuth_offset_deg``;
4. scale the position to unit length (MVDream's ``normalize_camera``: t / (|t| + 1e-8)) and flatten row-major.

So with the default offset 0, a gaussedit orbit camera at azimuth θ (0 = the ROI's +x side) and elevation e gets
exactly MVDream's ``get_camera`` matrix for elevation e and azimuth a = θ + 90°; the offset adds to a.
"""

from __future__ import annotations

import math
from typing import Any, Mapping

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.cameras.orbit import orbit_basis

CAMERA_DIM = 16
"""Width of MVDream's camera input."""

OPENCV_TO_OPENGL = torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))


def scene_frame_basis(rotation: Tensor | None, up_axis: str) -> Tensor:
    """(3, 3) float64 world-from-MVDream rotation: its columns are MVDream's x, y, z axes in world coordinates.

    ``rotation`` is the ROI's local-to-world rotation (identity when None); ``up_axis`` the scene's up axis.
    """
    up, a0, a90 = orbit_basis(up_axis, dtype=torch.float64)
    basis = torch.stack([a0, a90, up], dim=1)
    if rotation is not None:
        basis = rotation.to(torch.float64) @ basis
    return basis


def mvdream_camera(
    cameras: Cameras,
    *,
    center: Tensor,
    rotation: Tensor | None = None,
    up_axis: str = "+z",
    azimuth_offset_deg: float = 0.0,
) -> Tensor:
    """MVDream's (B, 16) float32 camera conditioning of B OpenCV cameras (see the module docstring).

    Args:
        cameras: the views (OpenCV world-to-camera).
        center: (3,) the ROI centre the cameras are taken relative to.
        rotation: (3, 3) the ROI's local-to-world rotation, or None for identity.
        up_axis: the scene's up axis ("+z", "-y", ...).
        azimuth_offset_deg: added to MVDream's azimuth (rotation about the up axis).
    """
    c2w = cameras.camtoworlds.to(torch.float64)
    basis = scene_frame_basis(rotation, up_axis).to(c2w.device)
    position = (c2w[:, :3, 3] - center.to(c2w)) @ basis  # rows: B^T (C - c)
    axes = basis.T @ c2w[:, :3, :3] @ OPENCV_TO_OPENGL.to(c2w.device)
    angle = math.radians(azimuth_offset_deg)
    cos, sin = math.cos(angle), math.sin(angle)
    spin = torch.tensor([[cos, -sin, 0.0], [sin, cos, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64, device=c2w.device)
    position = position @ spin.T
    axes = spin @ axes
    out = torch.zeros(len(cameras), 4, 4, dtype=torch.float64, device=c2w.device)
    out[:, :3, :3] = axes
    out[:, :3, 3] = position / (position.norm(dim=-1, keepdim=True) + 1e-8)
    out[:, 3, 3] = 1.0
    return out.reshape(-1, CAMERA_DIM).to(torch.float32)


def mvdream_camera_from_context(
    cameras: Cameras, context: Mapping[str, Any] | None, *, azimuth_offset_deg: float = 0.0
) -> Tensor:
    """:func:`mvdream_camera` with the scene frame read from a guidance ``context`` (``object_center``,
    ``object_rotation``, ``up_axis``; the world origin, identity and "+z" where absent)."""
    context = context or {}
    center = context.get("object_center")
    if center is None:
        center = torch.zeros(3, dtype=torch.float64)
    return mvdream_camera(
        cameras,
        center=torch.as_tensor(center),
        rotation=context.get("object_rotation"),
        up_axis=str(context.get("up_axis", "+z")),
        azimuth_offset_deg=azimuth_offset_deg,
    )
