"""gaussedit.mesh.extract: density grid, marching cubes, colours, decimation, saving, and the one-line errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

from gaussedit.cameras.rotations import quaternion_to_rotation_matrix
from gaussedit.scene.roi import parse_roi
from gaussedit.mesh import MeshError
from gaussedit.mesh.extract import density_grid, extract_mesh, save_mesh
from gaussedit.scene.gaussians import Gaussians
from gaussedit.scene.procedural import cube_on_ground

CENTER = np.array([0.3, -0.2, 0.5])
RADIUS = 0.8
N_SPHERE = 4000


def fibonacci_sphere(n: int) -> torch.Tensor:
    """(n, 3) float64 near-uniform unit vectors (Fibonacci lattice)."""
    i = torch.arange(n, dtype=torch.float64) + 0.5
    phi = torch.acos(1 - 2 * i / n)
    theta = math.pi * (1 + 5**0.5) * i
    return torch.stack([torch.cos(theta) * torch.sin(phi), torch.sin(theta) * torch.sin(phi), torch.cos(phi)], 1)


def sphere_gaussians(n: int = N_SPHERE, center=CENTER, radius: float = RADIUS, scale_factor: float = 0.6) -> Gaussians:
    """Isotropic Gaussians on a sphere, std ``scale_factor`` x the mean spacing, colour 0.5 + 0.4 * normal."""
    normals = fibonacci_sphere(n)
    spacing = math.sqrt(4 * math.pi * radius**2 / n)
    means = torch.as_tensor(center, dtype=torch.float64) + radius * normals
    return Gaussians.from_rgb(
        means.float(), (0.5 + 0.4 * normals).float(), scales=scale_factor * spacing, opacities=0.9
    )


@pytest.fixture(scope="module")
def sphere() -> Gaussians:
    return sphere_gaussians()


@pytest.fixture(scope="module")
def sphere_mesh(sphere) -> trimesh.Trimesh:
    return extract_mesh(sphere, resolution=96)


def nearest_colour_error(mesh: trimesh.Trimesh, gaussians: Gaussians) -> float:
    """Mean absolute error between vertex colours and the colour of the nearest Gaussian."""
    tree = cKDTree(gaussians.means.numpy())
    _, nearest = tree.query(mesh.vertices)
    expected = (0.5 + 0.28209479177387814 * gaussians.sh_dc.numpy()).clip(0, 1)[nearest]
    got = mesh.visual.vertex_colors[:, :3] / 255.0
    return float(np.abs(got - expected).mean())


# ---------------------------------------------------------------------------------------------- sphere
def test_sphere_is_watertight_outward_and_on_the_radius(sphere_mesh):
    assert sphere_mesh.is_watertight and sphere_mesh.is_winding_consistent
    assert sphere_mesh.body_count == 1  # the hollow shell's inside is filled: one outer surface
    assert sphere_mesh.volume > 0  # outward normals
    distance = np.linalg.norm(sphere_mesh.vertices - CENTER, axis=1)
    assert abs(distance.mean() - RADIUS) <= 0.05 * RADIUS
    # Half-maximum contour of a shell of round splats: about 1.18 sigma outside it, never inside.
    assert distance.min() > RADIUS
    assert sphere_mesh.visual.vertex_colors.shape == (len(sphere_mesh.vertices), 4)
    meta = sphere_mesh.metadata["gaussedit"]
    assert meta["n_gaussians"] == N_SPHERE and meta["level"] > 0


def test_sphere_vertex_colours_match_the_gaussians(sphere_mesh, sphere):
    assert nearest_colour_error(sphere_mesh, sphere) < 0.05
    # The colour follows the normal: the top is bluer (0.5 + 0.4 n_z), the +x side redder.
    colours = sphere_mesh.visual.vertex_colors[:, :3] / 255.0
    top = np.argmax(sphere_mesh.vertices[:, 2])
    side = np.argmax(sphere_mesh.vertices[:, 0])
    assert colours[top, 2] > 0.85 and colours[side, 0] > 0.85


def test_decimation_to_target_faces(sphere):
    mesh = extract_mesh(sphere, resolution=96, target_faces=2000)
    # fast-simplification stops at the target (it may stop above it when no collapse is allowed, and it promises
    # neither manifoldness nor a closed result): assert the count, then what it does on this smooth sphere.
    assert len(mesh.faces) <= 2000 * 1.1
    assert len(mesh.faces) >= 1000
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    distance = np.linalg.norm(mesh.vertices - CENTER, axis=1)
    assert abs(distance.mean() - RADIUS) <= 0.05 * RADIUS
    # Colours are re-sampled at the decimated vertices.
    assert mesh.visual.vertex_colors.shape == (len(mesh.vertices), 4)
    assert nearest_colour_error(mesh, sphere) < 0.05


def test_decimating_a_sharp_cube_keeps_it_closed():
    scene = cube_on_ground(face_resolution=12, ground_extent=1.5, ground_spacing=0.15)
    full = extract_mesh(scene.gaussians, roi=scene.roi_spec, resolution=96)
    # At its default aggression, fast-simplification leaves a non-manifold edge on this input ...
    plain = full.simplify_quadric_decimation(face_count=800)
    assert not trimesh.Trimesh(plain.vertices, plain.faces, process=True).is_watertight
    # ... so extract_mesh retries more carefully.
    mesh = extract_mesh(scene.gaussians, roi=scene.roi_spec, resolution=96, target_faces=800)
    assert len(mesh.faces) <= 880 and mesh.is_watertight and mesh.volume > 0
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -0.5, 0.05], [0.5, 0.5, 1.05]], atol=0.05)


def test_gaps_in_a_sparse_shell_are_sealed_so_its_inside_is_filled():
    # Random (not lattice) splats leave gaps where the density dips below the level; the inside leaks out through
    # them, and without sealing the mesh gets an inner sheet as well as the outer one.
    normals = torch.nn.functional.normalize(
        torch.randn(3000, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64), dim=1
    )
    spacing = math.sqrt(4 * math.pi * RADIUS**2 / 3000)
    g = Gaussians.from_rgb((RADIUS * normals).float(), (0.5 + 0.4 * normals).float(), scales=spacing, opacities=0.9)
    leaky = extract_mesh(g, resolution=48, hole_radius=0.0)
    sealed = extract_mesh(g, resolution=48)
    assert np.linalg.norm(leaky.vertices, axis=1).min() < 0.92 * RADIUS  # the inner sheet
    assert np.linalg.norm(sealed.vertices, axis=1).min() > 0.95 * RADIUS
    assert sealed.is_watertight and sealed.body_count == 1 and len(sealed.faces) < 0.7 * len(leaky.faces)


def test_roi_selects_the_object_and_components_can_be_limited():
    a = sphere_gaussians(800, center=(0.0, 0.0, 0.0), radius=0.5)
    b = sphere_gaussians(800, center=(3.0, 0.0, 0.0), radius=0.5)
    scene = Gaussians.concat([a, b])
    both = extract_mesh(scene, resolution=64)
    assert both.body_count == 2 and both.is_watertight
    only_a = extract_mesh(scene, roi="sphere:0,0,0,1", resolution=48)
    assert only_a.body_count == 1 and only_a.bounds[1, 0] < 1.0
    also_a = extract_mesh(scene, roi=parse_roi("box:-1,-1,-1,1,1,1"), resolution=48)
    assert also_a.body_count == 1 and also_a.bounds[1, 0] < 1.0
    # b gets more Gaussians, so it is the largest component.
    bigger_b = Gaussians.concat([a, sphere_gaussians(1500, center=(3.0, 0.0, 0.0), radius=0.7)])
    largest = extract_mesh(bigger_b, resolution=64, max_components=1)
    assert largest.body_count == 1 and largest.bounds[0, 0] > 2.0


def test_density_grid_matches_brute_force_for_rotated_anisotropic_gaussians():
    gen = torch.Generator().manual_seed(3)
    n = 12
    means = torch.rand(n, 3, generator=gen) * 2 - 1
    scales = 0.05 + 0.25 * torch.rand(n, 3, generator=gen)
    quats = torch.randn(n, 4, generator=gen)
    g = Gaussians.from_rgb(means, torch.rand(n, 3, generator=gen), scales=scales, opacities=0.8, quats=quats)
    grid = density_grid(g, resolution=24)
    h = grid.voxel_size
    nx, ny, nz = grid.shape
    axes = [grid.origin[a] + h * torch.arange(s, dtype=torch.float64) for a, s in enumerate((nx, ny, nz))]
    points = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    rot = quaternion_to_rotation_matrix(quats.double())
    s_eff = torch.sqrt(scales.double() ** 2 + (0.5 * h) ** 2)
    d = points[:, None, :] - means.double()[None]  # (P, n, 3)
    local = torch.einsum("pni,nij->pnj", d, rot) / s_eff  # R^T d / s
    expected = (0.8 * torch.exp(-0.5 * (local**2).sum(-1))).sum(1).reshape(nx, ny, nz)
    got = grid.density.double()
    # Only the 3-sigma truncation differs: the grid never exceeds the exact sum, and it misses at most
    # exp(-4.5) of the opacity of each Gaussian whose box excludes the point (a few overlap anywhere here).
    assert float((got - expected).max()) <= 1e-5
    assert float((expected - got).max()) <= 0.8 * math.exp(-4.5) * 3
    assert float((expected - got).abs().mean()) < 1e-3


def test_a_rotated_ellipsoid_points_along_its_quaternion():
    # 45 degrees about z: the long local x axis becomes the world (1, 1, 0) / sqrt(2) direction.
    q = torch.tensor([[math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)]])
    g = Gaussians.from_rgb(torch.zeros(1, 3), torch.full((1, 3), 0.5), scales=torch.tensor([[0.3, 0.05, 0.05]]),
                           opacities=0.9, quats=q)
    mesh = extract_mesh(g, resolution=48)
    assert mesh.is_watertight
    v = mesh.vertices
    along = np.abs(v @ np.array([1.0, 1.0, 0.0]) / math.sqrt(2)).max()
    across = np.abs(v @ np.array([1.0, -1.0, 0.0]) / math.sqrt(2)).max()
    assert along > 3 * across


# ---------------------------------------------------------------------------------------------- errors
def one_line_error(excinfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message and message
    return message


def test_degenerate_inputs_raise_one_line_errors(sphere):
    with pytest.raises(MeshError) as e:
        extract_mesh(Gaussians.empty())
    assert "no Gaussians" in one_line_error(e)
    faint = Gaussians.from_rgb(sphere.means, torch.full_like(sphere.means, 0.5), scales=0.02, opacities=0.01)
    with pytest.raises(MeshError) as e:
        extract_mesh(faint)
    assert "--min-opacity" in one_line_error(e)
    with pytest.raises(MeshError) as e:
        extract_mesh(sphere, roi="box:10,10,10,11,11,11")
    assert "contains none" in one_line_error(e)
    with pytest.raises(MeshError) as e:
        extract_mesh(sphere, level=1e6, resolution=16)
    assert "no surface" in one_line_error(e)
    for kwargs in ({"resolution": 4}, {"target_faces": 2}, {"level": -1.0}, {"min_opacity": 1.5},
                   {"max_components": 0}, {"padding": -1.0}, {"hole_radius": -0.1}):
        with pytest.raises(MeshError) as e:
            extract_mesh(sphere, **kwargs)
        one_line_error(e)


# ---------------------------------------------------------------------------------------------- saving
@pytest.fixture(scope="module")
def small_mesh(sphere) -> trimesh.Trimesh:
    return extract_mesh(sphere, resolution=32, target_faces=600)


@pytest.mark.parametrize("suffix", [".glb", ".obj", ".ply"])
def test_save_mesh_round_trip_keeps_vertices_and_colours(small_mesh, tmp_path, suffix):
    path = tmp_path / f"mesh{suffix}"
    save_mesh(small_mesh, path)
    loaded = trimesh.load(path, force="mesh", process=False)
    assert len(loaded.vertices) == len(small_mesh.vertices)
    assert len(loaded.faces) == len(small_mesh.faces)
    np.testing.assert_allclose(loaded.vertices, small_mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(loaded.visual.vertex_colors, small_mesh.visual.vertex_colors)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary files left behind


def test_save_mesh_refuses_other_suffixes_and_missing_folders(small_mesh, tmp_path):
    with pytest.raises(MeshError) as e:
        save_mesh(small_mesh, tmp_path / "mesh.stl")
    assert ".glb" in one_line_error(e)
    with pytest.raises(MeshError) as e:
        save_mesh(small_mesh, tmp_path / "missing" / "mesh.glb")
    assert "does not exist" in one_line_error(e)
    assert list(tmp_path.iterdir()) == []
