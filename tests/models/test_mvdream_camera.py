"""MVDream's camera conditioning from OpenCV cameras: equal to MVDream's own get_camera formula on fixed poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.cameras.orbit import orbit_eyes
from gaussedit.cameras.rotations import quaternion_to_rotation_matrix
from gaussedit.models.mvdream import mvdream_camera, mvdream_camera_from_context


def reference_camera(elevation_deg: float, azimuth_deg: float) -> np.ndarray:
    """MVDream's get_camera for one view, written out from its published formula (y-up OpenGL, then flip_yz)."""
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    position = np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
    forward = -position / np.linalg.norm(position)
    right = np.cross(forward, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    up /= np.linalg.norm(up)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, up, -forward], axis=1)
    c2w[:3, 3] = position
    flip_yz = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
    return (flip_yz @ c2w).reshape(16)


def orbit_cameras(center, elevation_deg, azimuths_deg, radius, up_axis="+z", rotation=None):
    n = len(azimuths_deg)
    center = torch.as_tensor(center, dtype=torch.float64)
    from gaussedit.models.mvdream import scene_frame_basis

    basis = scene_frame_basis(rotation, up_axis)
    if rotation is None:
        eyes = orbit_eyes(
            center,
            torch.full((n,), float(radius), dtype=torch.float64),
            torch.full((n,), float(elevation_deg), dtype=torch.float64),
            torch.tensor(azimuths_deg, dtype=torch.float64),
            up_axis,
        )
    else:  # orbit in the rotated frame: positions from the basis directly
        e = math.radians(elevation_deg)
        eyes = torch.stack(
            [
                center
                + radius
                * (
                    math.cos(e) * math.cos(math.radians(a)) * basis[:, 0]
                    + math.cos(e) * math.sin(math.radians(a)) * basis[:, 1]
                    + math.sin(e) * basis[:, 2]
                )
                for a in azimuths_deg
            ]
        )
    viewmats = look_at(eyes, center.expand(n, 3), basis[:, 2])
    K = intrinsics_from_fov(50.0, 64, 64).to(torch.float64).expand(n, 3, 3)
    return Cameras(viewmats=viewmats, Ks=K.clone(), width=64, height=64)


@pytest.mark.parametrize("elevation", [0.0, 15.0, 30.0, -10.0])
@pytest.mark.parametrize("start", [0.0, 37.0])
def test_ring_matches_mvdream_get_camera(elevation: float, start: float) -> None:
    azimuths = [start + 90.0 * k for k in range(4)]
    cams = orbit_cameras([0.3, -0.2, 1.0], elevation, azimuths, radius=2.7)
    got = mvdream_camera(cams, center=torch.tensor([0.3, -0.2, 1.0], dtype=torch.float64)).numpy()
    want = np.stack([reference_camera(elevation, a + 90.0) for a in azimuths])
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_azimuth_offset_adds_to_mvdream_azimuth() -> None:
    cams = orbit_cameras([0, 0, 0], 20.0, [10.0, 100.0], radius=1.5)
    got = mvdream_camera(cams, center=torch.zeros(3), azimuth_offset_deg=-90.0).numpy()
    np.testing.assert_allclose(got, np.stack([reference_camera(20.0, 10.0), reference_camera(20.0, 100.0)]), atol=1e-6)


@pytest.mark.parametrize("up_axis", ["-y", "+y", "-z", "+x"])
def test_other_up_axes(up_axis: str) -> None:
    cams = orbit_cameras([1.0, 2.0, 3.0], 25.0, [0.0, 45.0, 200.0], radius=3.0, up_axis=up_axis)
    context = {"object_center": torch.tensor([1.0, 2.0, 3.0]), "up_axis": up_axis}
    got = mvdream_camera_from_context(cams, context).numpy()
    want = np.stack([reference_camera(25.0, a + 90.0) for a in (0.0, 45.0, 200.0)])
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_rotated_roi_frame() -> None:
    rotation = quaternion_to_rotation_matrix(torch.nn.functional.normalize(torch.tensor([0.9, 0.1, -0.3, 0.2]), dim=0))
    rotation = rotation.to(torch.float64)
    cams = orbit_cameras([0.5, 0.0, 0.0], 12.0, [0.0, 90.0, 180.0, 270.0], radius=2.0, rotation=rotation)
    got = mvdream_camera(cams, center=torch.tensor([0.5, 0.0, 0.0]), rotation=rotation).numpy()
    want = np.stack([reference_camera(12.0, a + 90.0) for a in (0.0, 90.0, 180.0, 270.0)])
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_distance_is_normalised_away() -> None:
    near = orbit_cameras([0, 0, 0], 10.0, [30.0], radius=0.5)
    far = orbit_cameras([0, 0, 0], 10.0, [30.0], radius=50.0)
    a = mvdream_camera(near, center=torch.zeros(3))
    b = mvdream_camera(far, center=torch.zeros(3))
    assert a.dtype == torch.float32 and a.shape == (1, 16)
    torch.testing.assert_close(a, b, atol=1e-6, rtol=0)
