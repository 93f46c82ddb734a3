"""gaussedit.mesh.raster: coverage, perspective-correct barycentrics, the depth test, differentiable shading."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.mesh import MeshError
from gaussedit.mesh.extract import save_mesh
from gaussedit.mesh.raster import (
    interpolate,
    rasterize_mesh,
    shade_texture,
    shade_vertex_colors,
    textured_mesh,
    uv_atlas,
)

W, H = 64, 48


def pinhole(viewmats: torch.Tensor, fx: float = 60.0, fy: float = 55.0, width: int = W, height: int = H) -> Cameras:
    K = torch.tensor([[fx, 0.0, width / 2 + 0.3], [0.0, fy, height / 2 - 0.2], [0.0, 0.0, 1.0]])
    return Cameras(viewmats, K.expand(len(viewmats), 3, 3).clone(), width, height)


def project(points: torch.Tensor, cameras: Cameras, c: int) -> torch.Tensor:
    """(P, 2) float64 pixel coordinates of world points in view ``c``."""
    vm, K = cameras.viewmats[c].double(), cameras.Ks[c].double()
    cam = points.double() @ vm[:3, :3].T + vm[:3, 3]
    uvw = cam @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def pixel_centres(height: int, width: int) -> torch.Tensor:
    ys, xs = torch.meshgrid(torch.arange(height), torch.arange(width), indexing="ij")
    return torch.stack([xs, ys], -1).double() + 0.5  # (H, W, 2) as (x, y)


def inside_triangle(p: torch.Tensor, tri: torch.Tensor) -> torch.Tensor:
    """Independent point-in-triangle test (same-sign cross products) for (..., 2) points and a (3, 2) triangle."""
    def cross(a, b, q):
        return (b[0] - a[0]) * (q[..., 1] - a[1]) - (b[1] - a[1]) * (q[..., 0] - a[0])

    s = torch.stack([cross(tri[0], tri[1], p), cross(tri[1], tri[2], p), cross(tri[2], tri[0], p)], -1)
    return (s >= 0).all(-1) | (s <= 0).all(-1)


def check_reprojection(fragments, vertices, cameras) -> None:
    """Interpolated 3D points land on their pixel centres (perspective-correct barycentrics)."""
    points = interpolate(fragments, vertices.double())
    centres = pixel_centres(cameras.height, cameras.width)
    for c in range(len(cameras)):
        mask = fragments.mask[c]
        uv = project(points[c][mask], cameras, c)
        assert float((uv - centres[mask]).abs().max()) < 1e-3


# ---------------------------------------------------------------------------------------------- one triangle
def test_single_slanted_triangle_coverage_and_barycentrics():
    # A triangle receding in depth (z from 2 to 6): screen-space barycentrics would miss the ray.
    vertices = torch.tensor([[-0.8, -0.6, 2.0], [1.5, -0.2, 6.0], [-0.3, 0.9, 3.0]])
    faces = torch.tensor([[0, 1, 2]])
    cameras = pinhole(torch.eye(4)[None])
    frag = rasterize_mesh(vertices, faces, cameras)
    assert frag.face_ids.shape == (1, H, W) and frag.bary.shape == (1, H, W, 3) and frag.alpha.shape == (1, H, W, 1)
    expected = inside_triangle(pixel_centres(H, W), project(vertices, cameras, 0))
    assert expected.sum() > 200
    assert torch.equal(frag.mask[0], expected)
    assert torch.equal(frag.face_ids[0][expected], torch.zeros(int(expected.sum()), dtype=torch.long))
    assert (frag.face_ids[0][~expected] == -1).all()
    bary = frag.bary[0][expected]
    assert torch.allclose(bary.sum(-1), torch.ones(len(bary)), atol=1e-6) and (bary >= 0).all()
    assert (frag.bary[0][~expected] == 0).all() and torch.isinf(frag.depth[0][~expected]).all()
    check_reprojection(frag, vertices, cameras)
    # Depth is the camera z of the interpolated point.
    z = interpolate(frag, vertices.double())[0][expected][:, 2]
    assert torch.allclose(frag.depth[0][expected].double(), z, rtol=1e-5)


def test_depth_test_picks_the_nearer_triangle_in_either_order():
    near = [[-1.0, -1.0, 2.0], [1.0, -1.0, 2.0], [0.0, 1.0, 2.0]]
    far = [[-1.5, -1.2, 3.0], [1.5, -1.2, 3.0], [0.0, 1.5, 3.0]]
    cameras = pinhole(torch.eye(4)[None])
    for order in ((near, far), (far, near)):
        vertices = torch.tensor(order[0] + order[1])
        faces = torch.tensor([[0, 1, 2], [3, 4, 5]])
        frag = rasterize_mesh(vertices, faces, cameras)
        near_id = 0 if order[0] is near else 1
        centres = pixel_centres(H, W)
        in_near = inside_triangle(centres, project(torch.tensor(near), cameras, 0))
        in_far = inside_triangle(centres, project(torch.tensor(far), cameras, 0))
        assert (frag.face_ids[0][in_near] == near_id).all()
        assert (frag.face_ids[0][in_far & ~in_near] == 1 - near_id).all()
        assert torch.allclose(frag.depth[0][in_near], torch.tensor(2.0))
        check_reprojection(frag, vertices, cameras)


def test_faces_behind_the_camera_are_dropped():
    vertices = torch.tensor([[-1.0, -1.0, -2.0], [1.0, -1.0, -2.0], [0.0, 1.0, -2.0]])
    frag = rasterize_mesh(vertices, torch.tensor([[0, 1, 2]]), pinhole(torch.eye(4)[None]))
    assert not frag.mask.any()


# ---------------------------------------------------------------------------------------------- a cube
@pytest.fixture(scope="module")
def cube_views():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    vertices = torch.tensor(box.vertices, dtype=torch.float32)
    faces = torch.tensor(box.faces)
    eyes = torch.tensor([[3.0, 0.0, 0.0], [0.0, -3.0, 0.0], [2.0, 2.0, 2.0], [0.0, 0.0, 3.0]])
    # The last camera looks straight down z, along up: look_at falls back to another axis.
    cameras = Cameras(look_at(eyes, torch.zeros(4, 3), up=torch.tensor([0.0, 0.0, 1.0])),
                      intrinsics_from_fov(torch.full((4,), 45.0), 80, 80), 80, 80)
    return box, vertices, faces, cameras, rasterize_mesh(vertices, faces, cameras)


def test_cube_sees_the_faces_towards_each_camera(cube_views):
    box, vertices, faces, cameras, frag = cube_views
    normals = torch.tensor(box.face_normals)
    for c, axis in ((0, torch.tensor([1.0, 0, 0])), (1, torch.tensor([0, -1.0, 0])), (3, torch.tensor([0, 0, 1.0]))):
        ids = frag.face_ids[c][frag.mask[c]]
        assert ids.numel() > 300
        assert torch.allclose(normals[ids], axis.double().expand(len(ids), 3))
        # The centre pixel sees the face half a unit in front of the origin.
        assert abs(float(frag.depth[c, 40, 40]) - 2.5) < 1e-4
    # The corner view sees three faces, each facing the camera.
    ids = frag.face_ids[2][frag.mask[2]]
    seen = set(torch.unique(ids).tolist())
    towards = {i for i, n in enumerate(normals.tolist()) if np.dot(n, [1, 1, 1]) > 0}
    assert seen == towards
    check_reprojection(frag, vertices, cameras)
    bary = frag.bary[frag.mask]
    assert torch.allclose(bary.sum(-1), torch.ones(len(bary)), atol=1e-6)
    # Culling back faces changes nothing for a closed convex mesh (front faces always win).
    culled = rasterize_mesh(vertices, faces, cameras, cull_backfaces=True)
    assert torch.equal(culled.face_ids, frag.face_ids)


def test_vertex_colour_shading_is_differentiable(cube_views):
    _, vertices, faces, _, frag = cube_views
    colours = torch.rand(len(vertices), 3, generator=torch.Generator().manual_seed(0)).requires_grad_(True)
    background = torch.tensor([0.2, 0.4, 0.6])
    image = shade_vertex_colors(frag, colours, background)
    assert image.shape == (4, 80, 80, 3)
    assert torch.allclose(image[~frag.mask], background.expand(int((~frag.mask).sum()), 3))
    image.sum().backward()
    assert colours.grad is not None and (colours.grad.abs().sum(1) > 0).any()
    # d(sum of the image)/d(colour of v) is the total barycentric weight v gets over the covered pixels.
    weight = torch.zeros(len(vertices), dtype=torch.float64)
    corners = faces[frag.face_ids[frag.mask]]
    weight.index_add_(0, corners.reshape(-1), frag.bary[frag.mask].double().reshape(-1))
    assert torch.allclose(colours.grad.double(), weight[:, None].expand(-1, 3), rtol=1e-4)


# ---------------------------------------------------------------------------------------------- textures
def test_uv_atlas_gives_every_face_its_own_region():
    atlas = uv_atlas(torch.zeros(13, 3, dtype=torch.long), texture_size=64, margin=1.0)
    assert atlas.face_uvs.shape == (13, 3, 2) and atlas.cells == 3
    uv = atlas.face_uvs.double()
    assert (uv >= 0).all() and (uv <= 1).all()
    cell = uv.mean(1).mul(atlas.cells).floor()  # each triangle lies in one cell ...
    assert torch.equal(uv.mul(atlas.cells).floor().clamp_max(atlas.cells - 1), cell[:, None].expand(13, 3, 2))
    local = uv * atlas.cells - cell[:, None]
    texel = 1.0 / (64 / atlas.cells)  # one texel in cell units
    s = local.sum(-1)  # ... in its own half, a margin away from the diagonal
    assert (s[0::2] <= 1 - texel * 1.41).all() and (s[1::2] >= 1 + texel * 1.41).all()
    with pytest.raises(MeshError):
        uv_atlas(torch.zeros(5000, 3, dtype=torch.long), texture_size=32)


def test_texture_fit_lowers_the_l1_error(cube_views, tmp_path):
    box, vertices, faces, _, frag = cube_views
    atlas = uv_atlas(box, texture_size=64)
    gen = torch.Generator().manual_seed(1)
    target_texture = torch.rand(8, 8, 3, generator=gen).repeat_interleave(8, 0).repeat_interleave(8, 1)
    background = torch.ones(3)
    target = shade_texture(frag, atlas.face_uvs, target_texture, background)
    texture = torch.full((64, 64, 3), 0.5, requires_grad=True)
    optimiser = torch.optim.Adam([texture], lr=0.05)
    losses = []
    for _ in range(50):
        optimiser.zero_grad()
        loss = (shade_texture(frag, atlas.face_uvs, texture, background) - target).abs().mean()
        loss.backward()
        optimiser.step()
        losses.append(loss.item())
    assert losses[-1] < 0.3 * losses[0]
    # The fitted texture exports with its UVs: embedded in .glb, as NAME.mtl + NAME.png beside a .obj, and as
    # vertex colours in .ply (which has no textures).
    mesh = textured_mesh(vertices, faces, atlas.face_uvs, texture)
    texels = (texture.detach().clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
    for name in ("textured.glb", "textured.obj", "textured.ply"):
        save_mesh(mesh, tmp_path / name)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "textured.glb", "textured.mtl", "textured.obj", "textured.ply", "textured.png"
    ]
    for name in ("textured.glb", "textured.obj"):
        loaded = trimesh.load(tmp_path / name, force="mesh", process=False)
        assert len(loaded.vertices) == 3 * len(faces)
        np.testing.assert_allclose(loaded.visual.uv, mesh.visual.uv, atol=1e-6)
        material = loaded.visual.material
        image = getattr(material, "baseColorTexture", None) or material.image
        np.testing.assert_array_equal(np.asarray(image.convert("RGB")), texels)
    loaded = trimesh.load(tmp_path / "textured.ply", force="mesh", process=False)
    assert loaded.visual.kind == "vertex" and len(loaded.visual.vertex_colors) == 3 * len(faces)
    # UV (u, v) addresses texel (row v * T, column u * T): a face corner's colour is about the texel under its UV
    # (trimesh samples it its own way; a flipped v would be far off).
    corner_uv = atlas.face_uvs.reshape(-1, 2).numpy()
    rows, cols = (corner_uv[:, 1] * 64).astype(int), (corner_uv[:, 0] * 64).astype(int)
    error = np.abs(loaded.visual.vertex_colors[:, :3].astype(int) - texels[rows, cols].astype(int)).mean()
    flipped = np.abs(loaded.visual.vertex_colors[:, :3].astype(int) - texels[63 - rows, cols].astype(int)).mean()
    assert error < 15 < flipped


def test_bad_inputs_raise_mesh_errors():
    cameras = pinhole(torch.eye(4)[None])
    with pytest.raises(MeshError):
        rasterize_mesh(torch.zeros(3, 2), torch.tensor([[0, 1, 2]]), cameras)
    with pytest.raises(MeshError):
        rasterize_mesh(torch.zeros(3, 3), torch.tensor([[0, 1, 3]]), cameras)
    frag = rasterize_mesh(torch.tensor([[0.0, 0, 2], [1, 0, 2], [0, 1, 2]]), torch.tensor([[0, 1, 2]]), cameras)
    with pytest.raises(MeshError):
        shade_vertex_colors(frag, torch.zeros(4, 3))
    with pytest.raises(MeshError):
        shade_texture(frag, torch.zeros(3, 2), torch.zeros(8, 8))
