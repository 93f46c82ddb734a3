"""The up-axis estimate (gaussedit.scene.up_axis): from cameras, from the scene's support, the default, and the
shared real scenes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scene_turns import rotated, rotation_to

from gaussedit.cameras import Cameras, intrinsics_from_fov, look_at, orbit_views
from gaussedit.cameras.rotations import quaternion_to_rotation_matrix, rotation_matrix_to_quaternion
from gaussedit.errors import ConfigError
from gaussedit.scene import Gaussians
from gaussedit.scene.procedural import cube_on_ground
from gaussedit.scene.up_axis import (
    DEFAULT_UP_AXIS,
    UP_AXES,
    axis_vector,
    estimate_up_axis,
    snap_to_axis,
    up_from_cameras,
    up_from_scene,
)


def flat_based_dome(n: int = 40) -> Gaussians:
    """A dome (z >= 0 hemisphere) on a flat disc base at z = 0, surface splats, +z up, no ground."""
    g = torch.Generator().manual_seed(0)
    u = torch.rand(n * n, 2, generator=g, dtype=torch.float64)
    theta, phi = 2 * math.pi * u[:, 0], torch.acos(u[:, 1])  # upper hemisphere, uniform in area
    normal = torch.stack([torch.sin(phi) * torch.cos(theta), torch.sin(phi) * torch.sin(theta), torch.cos(phi)], 1)
    r = torch.sqrt(torch.rand(n * n // 2, generator=g, dtype=torch.float64))
    a = 2 * math.pi * torch.rand(n * n // 2, generator=g, dtype=torch.float64)
    disc = torch.stack([r * torch.cos(a), r * torch.sin(a), torch.zeros_like(r)], 1)
    disc_normal = torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64).expand_as(disc)
    means = torch.cat([normal, disc])
    normals = torch.cat([normal, disc_normal])
    quats = _quats_with_z(normals)
    scales = torch.tensor([0.04, 0.04, 0.004], dtype=torch.float64).expand(len(means), 3)
    rgb = torch.full((len(means), 3), 0.5, dtype=torch.float64)
    return Gaussians.from_rgb(means.float(), rgb.float(), scales=scales.float(), opacities=0.9, quats=quats.float())


def _quats_with_z(normals: torch.Tensor) -> torch.Tensor:
    """wxyz quaternions of rotations whose third column (the smallest-scale axis) is ``normals``."""
    z = torch.nn.functional.normalize(normals, dim=-1)
    helper = torch.where(z[:, :1].abs() < 0.9, torch.tensor([[1.0, 0, 0]], dtype=z.dtype),
                         torch.tensor([[0.0, 1, 0]], dtype=z.dtype))  # fmt: skip
    x = torch.nn.functional.normalize(torch.linalg.cross(helper, z), dim=-1)
    y = torch.linalg.cross(z, x)
    return rotation_matrix_to_quaternion(torch.stack([x, y, z], dim=-1))


@pytest.mark.parametrize("axis", UP_AXES)
def test_ground_scene_gives_its_up_axis(axis):
    scene = rotated(cube_on_ground(face_resolution=6, ground_spacing=0.1).gaussians, rotation_to(axis))
    est = up_from_scene(scene)
    assert est.axis == axis and est.source == "scene"
    assert est.confidence > 0.7
    assert np.dot(est.vector, axis_vector(axis)) > 0.99
    assert estimate_up_axis(scene).axis == axis


@pytest.mark.parametrize("axis", ["+z", "-y", "+x"])
def test_object_on_a_flat_base_without_ground(axis):
    est = up_from_scene(rotated(flat_based_dome(), rotation_to(axis)))
    assert est.axis == axis
    assert est.confidence > 0.5


def test_isotropic_blob_is_ambiguous_and_falls_back_to_the_default():
    g = torch.Generator().manual_seed(1)
    n = 3000
    means = torch.randn(n, 3, generator=g)
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    scene = Gaussians.from_rgb(means, torch.full((n, 3), 0.5), scales=torch.tensor([0.05, 0.05, 0.005]).expand(n, 3),
                               quats=quats)  # fmt: skip
    assert up_from_scene(scene).confidence < 0.2
    est = estimate_up_axis(scene)
    assert est.source == "default" and est.axis == DEFAULT_UP_AXIS and est.confidence == 0.0
    assert "ambiguous" in est.detail


def test_tiny_and_empty_scenes_give_the_default():
    assert up_from_scene(Gaussians.empty()) is None
    assert estimate_up_axis(Gaussians.empty()).source == "default"
    few = Gaussians.from_rgb(torch.randn(5, 3), torch.full((5, 3), 0.5))
    assert estimate_up_axis(few).source == "default"
    assert estimate_up_axis(None).axis == DEFAULT_UP_AXIS


def test_a_flat_plane_is_ambiguous_about_its_sign():
    ground = cube_on_ground(face_resolution=2, ground_spacing=0.1).gaussians
    plane = ground.subset(ground.means[:, 2].abs() < 1e-6)
    est = up_from_scene(plane)
    assert est.axis in ("+z", "-z") and est.confidence < 0.1


@pytest.mark.parametrize("axis", UP_AXES)
def test_orbit_cameras_give_their_up_axis(axis):
    cams = orbit_views(12, center=[0.0, 0.0, 0.0], radius=3.0, elevation_deg=25.0, fov_deg=50.0, width=32,
                       height=32, up_axis=axis)  # fmt: skip
    est = up_from_cameras(cams)
    assert est.axis == axis and est.source == "cameras"
    assert est.confidence > 0.95
    scene = cube_on_ground(face_resolution=2).gaussians  # +z up: the cameras win
    assert estimate_up_axis(scene, cams).axis == axis


def test_cameras_up_is_minus_their_y_axis():
    # one camera at +x looking at the origin with world up +z: its image y axis points to -z
    view = look_at(torch.tensor([[3.0, 0.0, 0.0]]), torch.zeros(1, 3), torch.tensor([0.0, 0.0, 1.0]))
    cams = Cameras(view, intrinsics_from_fov(50.0, 16, 16), 16, 16)
    est = up_from_cameras(cams)
    assert est.axis == "+z" and np.allclose(est.vector, [0, 0, 1])


def test_cameras_pointing_every_way_give_way_to_the_scene():
    g = torch.Generator().manual_seed(3)
    quats = torch.nn.functional.normalize(torch.randn(64, 4, generator=g, dtype=torch.float64), dim=-1)
    viewmats = torch.eye(4, dtype=torch.float64).repeat(64, 1, 1)
    viewmats[:, :3, :3] = quaternion_to_rotation_matrix(quats)
    cam = up_from_cameras(Cameras(viewmats, intrinsics_from_fov(torch.full((64,), 50.0), 8, 8), 8, 8))
    assert cam.confidence < 0.3
    scene = rotated(cube_on_ground(face_resolution=6, ground_spacing=0.1).gaussians, rotation_to("-x"))
    est = estimate_up_axis(scene, viewmats)
    assert est.source == "scene" and est.axis == "-x"


def test_user_override_and_bad_values():
    est = estimate_up_axis(None, override="+y")
    assert (est.axis, est.source, est.confidence) == ("+y", "user", 1.0)
    assert estimate_up_axis(None, override="auto").source == "default"
    with pytest.raises(ConfigError, match="up axis 'y' is not valid"):
        estimate_up_axis(None, override="y")


def test_snap_and_describe():
    assert snap_to_axis(np.array([0.1, -0.9, 0.2]))[0] == "-y"
    est = estimate_up_axis(None, override="-z")
    assert est.describe() == "-z (user: --up, confidence 1.00)"
    assert est.as_dict()["vector"] == [0.0, 0.0, -1.0]


@pytest.mark.parametrize("name, axis", [("splat/plant.splat", "-y"), ("splat/teapot_10k.splat", "-y"),
                                        ("scenes/donut_sh0.ply", "+z"), ("scenes/tile_lod4_sh3.ply", "+z")])
def test_shared_real_scenes(shared_data, name, axis):
    from gaussedit.io import load_scene

    path = shared_data / name
    if not path.is_file():
        pytest.skip(f"{path} not found")
    est = estimate_up_axis(load_scene(path))
    assert est.source == "scene" and est.axis == axis, est.describe()
    assert est.confidence >= 0.3


def test_shared_lego_cameras_are_z_up(shared_data):
    from gaussedit.cameras import load_cameras

    path = shared_data / "multiview/lego_100px/transforms_train.json"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    est = up_from_cameras(load_cameras(path))
    assert est.axis == "+z" and est.confidence > 0.9
