"""A fixed-geometry triangle rasterizer for texture refinement (GaussEdit stage 3), in pure torch.

The mesh does not move while its colours or texture are optimised, so visibility is computed **once per view**
and without gradients (:func:`rasterize_mesh`): for every pixel, the id of the nearest face covering its centre
and the perspective-correct barycentric coordinates of that centre in the face. Shading is then a cheap,
differentiable gather (:func:`shade_vertex_colors`, :func:`shade_texture`, or :func:`interpolate` for any
per-vertex attribute) that can be re-run every optimisation step.

Conventions:

* Cameras are :class:`~gaussedit.cameras.Cameras`: OpenCV world-to-camera ``viewmats`` (x right, y down,
  z forward), intrinsics ``Ks`` in pixels; pixel ``(x, y)`` covers ``[x, x+1) x [y, y+1)`` and is sampled at its
  centre ``(x + 0.5, y + 0.5)``.
* A pixel is covered by a face when its centre lies inside the projected triangle, edges included (pixels on a
  shared edge belong to both faces; the depth test picks one, so closed meshes have no cracks). Faces with a
  vertex closer than ``near`` to the camera plane are dropped (no clipping), as are degenerate (zero-area)
  projections. Faces are two-sided unless ``cull_backfaces`` (then faces whose counter-clockwise normal points
  away from the camera are dropped).
* Depth test: the smallest camera-space z at the pixel centre wins; exact ties go to the lower face id.
* Barycentrics ``bary[..., k]`` weight vertex ``faces[face_id, k]``, sum to 1, and are perspective-correct: the
  3D point ``sum_k bary_k X_k`` lies on the pixel centre's ray.
* Images are (C, H, W, 3) float, alpha (coverage) masks (C, H, W, 1); background pixels take ``background``.
* Textures are (T_h, T_w, 3) arrays indexed ``texture[row, col]``; a UV ``(u, v)`` in [0, 1]² addresses the
  point ``(col, row) = (u * T_w, v * T_h)`` (so (0, 0) is the top-left corner of texel [0, 0], the image / glTF
  convention) and is sampled bilinearly (``grid_sample``, border padding). trimesh uses OpenGL's ``v`` upwards;
  :func:`textured_mesh` flips it when building an exportable mesh.

Implementation: per view, faces are projected, their pixel bounding boxes computed and the faces bucketed by box
size (rounded up to a short list), so each bucket is one batched evaluation of the three affine edge functions
(and the affine inverse depth) over ``(face, box pixel)`` candidates. The depth test packs the float32 depth
bits and the face id into one int64 key and keeps the per-pixel minimum with ``scatter_reduce_("amin")``; the
barycentrics of the winners are computed afterwards, in float64, once per covered pixel.

:func:`uv_atlas` gives every face its own texture region without an unwrapper: faces are paired into the square
cells of a regular grid atlas, each taking one half of its cell (split along the anti-diagonal), shrunk by a
texel margin so bilinear sampling never reads a neighbour's texels.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.mesh import MeshError

if TYPE_CHECKING:
    import trimesh

logger = logging.getLogger(__name__)

_CHUNK = 1 << 21
"""(face, pixel) candidates evaluated per vectorised step (bounds temporary memory to ~150 MB)."""

_NO_HIT = torch.iinfo(torch.int64).max


@dataclass(frozen=True)
class MeshFragments:
    """What each pixel of each view sees of a fixed mesh (no gradients; see the module docstring).

    Attributes:
        face_ids: (C, H, W) int64 id of the visible face, -1 for background.
        bary: (C, H, W, 3) float perspective-correct barycentrics of the pixel centre in that face (0 on
            background), weighting ``faces[face_id, 0..2]``.
        depth: (C, H, W) float camera-space z of the visible surface at the pixel centre (inf on background).
        faces: (F, 3) int64 the rasterized faces (on the vertices' device).
        n_vertices: V, the number of vertices the faces index.
    """

    face_ids: Tensor
    bary: Tensor
    depth: Tensor
    faces: Tensor
    n_vertices: int

    @property
    def mask(self) -> Tensor:
        """(C, H, W) bool, True where a face is visible."""
        return self.face_ids >= 0

    @property
    def alpha(self) -> Tensor:
        """(C, H, W, 1) float coverage mask (1 where a face is visible, else 0), dtype of ``bary``."""
        return self.mask[..., None].to(self.bary.dtype)

    @property
    def shape(self) -> tuple[int, int, int]:
        c, h, w = self.face_ids.shape
        return int(c), int(h), int(w)


# ---------------------------------------------------------------------------------------------- rasterization
def _sizes(limit: int) -> Tensor:
    """Allowed box sides: 1..8, then ~1.25x steps, ending at ``limit``."""
    sizes, k = list(range(1, 9)), 8.0
    while sizes[-1] < limit:
        k *= 1.25
        sizes.append(max(sizes[-1] + 1, math.ceil(k)))
    return torch.tensor([s for s in sizes if s < limit] + [limit])


def _check_mesh(vertices: Tensor, faces: Tensor) -> None:
    if vertices.ndim != 2 or vertices.shape[1] != 3 or not vertices.is_floating_point():
        raise MeshError(f"vertices have shape {tuple(vertices.shape)} ({vertices.dtype}); expected (V, 3) floats")
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.is_floating_point():
        raise MeshError(f"faces have shape {tuple(faces.shape)} ({faces.dtype}); expected (F, 3) integers")
    if faces.numel() and (int(faces.min()) < 0 or int(faces.max()) >= vertices.shape[0]):
        raise MeshError(f"faces index vertices outside [0, {vertices.shape[0]}); check the mesh")


@torch.no_grad()
def rasterize_mesh(
    vertices: Tensor | np.ndarray,
    faces: Tensor | np.ndarray,
    cameras: Cameras,
    *,
    near: float = 1e-4,
    cull_backfaces: bool = False,
) -> MeshFragments:
    """Visible face and perspective-correct barycentrics per pixel, for every camera (computed once, no grad).

    Args:
        vertices: (V, 3) world positions (float; the output barycentrics take this dtype, float32 for numpy).
        faces: (F, 3) vertex indices.
        cameras: C OpenCV cameras sharing one image size.
        near: faces with a vertex at camera z <= ``near`` are dropped.
        cull_backfaces: drop faces whose counter-clockwise normal points away from the camera.

    Returns:
        :class:`MeshFragments` with (C, H, W) face ids, (C, H, W, 3) barycentrics, (C, H, W) depth.
    """
    v = torch.as_tensor(vertices)
    if not v.is_floating_point():
        v = v.to(torch.float32)
    if v.dtype == torch.float64 and not isinstance(vertices, Tensor):
        v = v.to(torch.float32)
    f = torch.as_tensor(faces, device=v.device)
    _check_mesh(v, f)
    f = f.long()
    out_dtype, device = v.dtype, v.device
    n_views, width, height = len(cameras), int(cameras.width), int(cameras.height)
    face_ids = torch.full((n_views, height, width), -1, dtype=torch.long, device=device)
    bary = torch.zeros(n_views, height, width, 3, dtype=out_dtype, device=device)
    depth = torch.full((n_views, height, width), math.inf, dtype=out_dtype, device=device)
    viewmats = cameras.viewmats.to(device=device, dtype=torch.float64)
    Ks = cameras.Ks.to(device=device, dtype=torch.float64)
    v64 = v.double()
    for c in range(n_views):
        ids, b, z = _rasterize_view(v64, f, viewmats[c], Ks[c], width, height, near, cull_backfaces)
        face_ids[c], bary[c], depth[c] = ids, b.to(out_dtype), z.to(out_dtype)
    return MeshFragments(face_ids, bary, depth, f, int(v.shape[0]))


def _rasterize_view(
    v: Tensor, f: Tensor, viewmat: Tensor, K: Tensor, width: int, height: int, near: float, cull: bool
) -> tuple[Tensor, Tensor, Tensor]:
    device = v.device
    cam = v @ viewmat[:3, :3].T + viewmat[:3, 3]  # (V, 3) camera coordinates
    z = cam[:, 2]
    proj = cam @ K.T
    uv = proj[:, :2] / torch.where(z > near, z, torch.ones_like(z))[:, None]  # (V, 2) pixels (garbage if z<=near)
    tri_uv, tri_z = uv[f], z[f]  # (F, 3, 2), (F, 3)
    p0, p1, p2 = tri_uv.unbind(1)
    area2 = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0])
    valid = (tri_z > near).all(dim=1) & (area2.abs() > 1e-12) & torch.isfinite(area2)
    if cull:
        tri = cam[f]
        normal = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
        valid &= (normal * tri[:, 0]).sum(dim=1) < 0  # front faces point back towards the camera at the origin
    lo, hi = tri_uv.min(dim=1).values, tri_uv.max(dim=1).values
    x0 = torch.ceil(lo[:, 0] - 0.5).clamp(0, width - 1)
    x1 = torch.floor(hi[:, 0] - 0.5).clamp(-1, width - 1)
    y0 = torch.ceil(lo[:, 1] - 0.5).clamp(0, height - 1)
    y1 = torch.floor(hi[:, 1] - 0.5).clamp(-1, height - 1)
    valid &= (x1 >= x0) & (y1 >= y0) & (lo[:, 0] < width) & (lo[:, 1] < height)
    idx = torch.nonzero(valid)[:, 0]
    zbuf = torch.full((height * width,), _NO_HIT, dtype=torch.long, device=device)
    if idx.numel():
        # Affine edge functions w_k(x, y) = a_k x + b_k y + c_k (normalised by the signed area) and inverse depth.
        q0, q1, q2, ar = p0[idx], p1[idx], p2[idx], area2[idx]
        coef = [
            torch.stack([pa[:, 1] - pb[:, 1], pb[:, 0] - pa[:, 0], pa[:, 0] * pb[:, 1] - pb[:, 0] * pa[:, 1]], 1)
            for pa, pb in ((q1, q2), (q2, q0), (q0, q1))
        ]
        edge = torch.stack(coef, dim=1) / ar[:, None, None]  # (n, 3 edges, 3 coefficients)
        inv_z = (edge / tri_z[idx][:, :, None]).sum(dim=1)  # (n, 3): 1/z = sum_k w_k / z_k is affine too
        bx0, by0 = x0[idx].long(), y0[idx].long()
        bw, bh = (x1[idx] - x0[idx]).long() + 1, (y1[idx] - y0[idx]).long() + 1
        sw, sh = _sizes(width).to(device), _sizes(height).to(device)
        kw = sw[torch.searchsorted(sw, bw.contiguous()).clamp_max(len(sw) - 1)]
        kh = sh[torch.searchsorted(sh, bh.contiguous()).clamp_max(len(sh) - 1)]
        packed = kh * (width + 1) + kw  # one bucket per distinct (rounded) box size
        order = torch.argsort(packed)
        codes, counts = torch.unique_consecutive(packed[order], return_counts=True)
        bounds = [0, *torch.cumsum(counts, 0).tolist()]
        for bucket, code in enumerate(codes.tolist()):
            kh_b, kw_b = divmod(int(code), width + 1)
            members = order[bounds[bucket] : bounds[bucket + 1]]
            step = max(1, _CHUNK // (kh_b * kw_b))
            for s in range(0, members.numel(), step):
                m = members[s : s + step]
                xs = bx0[m, None] + torch.arange(kw_b, device=device)  # (n, kw)
                ys = by0[m, None] + torch.arange(kh_b, device=device)  # (n, kh)
                in_box = (xs < (bx0[m] + bw[m])[:, None])[:, None, :] & (ys < (by0[m] + bh[m])[:, None])[:, :, None]
                cx, cy = (xs.double() + 0.5)[:, None, :], (ys.double() + 0.5)[:, :, None]
                e = edge[m][:, :, :, None, None]  # (n, 3, 3, 1, 1)
                inside = in_box & ((e[:, :, 0] * cx[:, None] + e[:, :, 1] * cy[:, None] + e[:, :, 2]) >= 0).all(1)
                iz = inv_z[m][:, :, None, None]
                w_inv = iz[:, 0] * cx + iz[:, 1] * cy + iz[:, 2]  # (n, kh, kw) inverse depth
                inside &= w_inv > 0
                hit = torch.nonzero(inside)
                if hit.numel() == 0:
                    continue
                fi, yy, xx = hit.unbind(1)
                d = (1.0 / w_inv[fi, yy, xx]).to(torch.float32)
                pix = ys[fi, yy] * width + xs[fi, xx]
                key = (d.view(torch.int32).long() << 32) | idx[m][fi]
                zbuf.scatter_reduce_(0, pix, key, reduce="amin", include_self=True)
    covered = zbuf != _NO_HIT
    ids = torch.where(covered, zbuf & 0xFFFFFFFF, torch.full_like(zbuf, -1))
    bary = torch.zeros(height * width, 3, dtype=torch.float64, device=device)
    depth = torch.full((height * width,), math.inf, dtype=torch.float64, device=device)
    pix = torch.nonzero(covered)[:, 0]
    if pix.numel():
        fid = ids[pix]
        px = (pix % width).double() + 0.5
        py = torch.div(pix, width, rounding_mode="floor").double() + 0.5
        a, b_, c_ = tri_uv[fid, 0], tri_uv[fid, 1], tri_uv[fid, 2]
        ar = area2[fid]
        w = torch.stack(
            [
                ((b_[:, 0] - px) * (c_[:, 1] - py) - (b_[:, 1] - py) * (c_[:, 0] - px)) / ar,
                ((c_[:, 0] - px) * (a[:, 1] - py) - (c_[:, 1] - py) * (a[:, 0] - px)) / ar,
                ((a[:, 0] - px) * (b_[:, 1] - py) - (a[:, 1] - py) * (b_[:, 0] - px)) / ar,
            ],
            dim=1,
        ).clamp_min(0.0)
        wz = w / tri_z[fid]
        total = wz.sum(dim=1, keepdim=True)
        bary[pix] = wz / total
        depth[pix] = 1.0 / total[:, 0]
    return ids.reshape(height, width), bary.reshape(height, width, 3), depth.reshape(height, width)


# ---------------------------------------------------------------------------------------------- shading
def interpolate(fragments: MeshFragments, attributes: Tensor) -> Tensor:
    """Per-pixel barycentric interpolation of per-vertex (or per-face-corner) attributes; differentiable.

    Args:
        fragments: from :func:`rasterize_mesh`.
        attributes: (V, D) per-vertex values, or (F, 3, D) per face corner (e.g. :attr:`UVAtlas.face_uvs`).

    Returns:
        (C, H, W, D), zero on background pixels; gradients flow to ``attributes``.
    """
    faces = fragments.faces.to(attributes.device)
    n_faces = faces.shape[0]
    if attributes.ndim == 3:
        if attributes.shape[:2] != (n_faces, 3):
            raise MeshError(f"per-corner attributes have shape {tuple(attributes.shape)}; expected ({n_faces}, 3, D)")
        corner_values = attributes
    elif attributes.ndim == 2 and attributes.shape[0] == fragments.n_vertices:
        corner_values = None
    else:
        raise MeshError(
            f"attributes have shape {tuple(attributes.shape)}; expected ({fragments.n_vertices}, D) per vertex "
            f"or ({n_faces}, 3, D) per face corner"
        )
    c, h, w = fragments.shape
    depth_dim = attributes.shape[-1]
    mask = fragments.mask.reshape(-1).to(attributes.device)
    fid = fragments.face_ids.reshape(-1).to(attributes.device)[mask]
    bary = fragments.bary.reshape(-1, 3).to(device=attributes.device, dtype=attributes.dtype)[mask]
    if corner_values is None:
        values = attributes[faces[fid]]  # (P, 3, D)
    else:
        values = corner_values[fid]
    hit = (bary[:, :, None] * values).sum(dim=1)
    out = torch.zeros(c * h * w, depth_dim, dtype=attributes.dtype, device=attributes.device)
    out = out.index_put((torch.nonzero(mask)[:, 0],), hit)
    return out.reshape(c, h, w, depth_dim)


def _composite(fragments: MeshFragments, colour: Tensor, background: Tensor | None) -> Tensor:
    """``colour`` on covered pixels, ``background`` ((3,) or (C, 3); black if None) elsewhere."""
    if background is None:
        return colour
    bg = torch.as_tensor(background, dtype=colour.dtype, device=colour.device)
    c = fragments.shape[0]
    if bg.shape == (3,):
        bg = bg.expand(c, 3)
    if bg.shape != (c, 3):
        raise MeshError(f"background has shape {tuple(bg.shape)}; expected (3,) or ({c}, 3)")
    alpha = fragments.alpha.to(device=colour.device, dtype=colour.dtype)
    return colour * alpha + bg[:, None, None, :] * (1 - alpha)


def shade_vertex_colors(
    fragments: MeshFragments, vertex_colors: Tensor, background: Tensor | None = None
) -> Tensor:
    """Render per-vertex colours: (C, H, W, 3), differentiable w.r.t. ``vertex_colors`` (V, 3).

    Each covered pixel is the barycentric blend of its face's three vertex colours; others take ``background``
    ((3,) or (C, 3); black when None). The coverage mask is ``fragments.alpha``.
    """
    if vertex_colors.ndim != 2 or vertex_colors.shape[1] != 3:
        raise MeshError(f"vertex colours have shape {tuple(vertex_colors.shape)}; expected (V, 3)")
    return _composite(fragments, interpolate(fragments, vertex_colors), background)


def shade_texture(
    fragments: MeshFragments, uvs: Tensor, texture: Tensor, background: Tensor | None = None
) -> Tensor:
    """Render a textured mesh: (C, H, W, 3), differentiable w.r.t. ``texture`` (and ``uvs``).

    Args:
        fragments: from :func:`rasterize_mesh`.
        uvs: (V, 2) per-vertex or (F, 3, 2) per-face-corner UVs in [0, 1] (see the module docstring for the
            convention; :func:`uv_atlas` gives per-corner ones).
        texture: (T_h, T_w, 3) float texels.
        background: (3,) or (C, 3) colour of uncovered pixels (black when None).
    """
    if texture.ndim != 3 or texture.shape[2] != 3:
        raise MeshError(f"texture has shape {tuple(texture.shape)}; expected (T_h, T_w, 3)")
    if uvs.shape[-1] != 2:
        raise MeshError(f"uvs have shape {tuple(uvs.shape)}; expected (V, 2) or (F, 3, 2)")
    c, h, w = fragments.shape
    uv = interpolate(fragments, uvs.to(device=texture.device, dtype=texture.dtype))  # (C, H, W, 2)
    grid = (uv * 2 - 1).reshape(1, c * h, w, 2)
    image = texture.permute(2, 0, 1)[None]  # (1, 3, T_h, T_w)
    sampled = F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=False)
    colour = sampled[0].permute(1, 2, 0).reshape(c, h, w, 3)
    colour = colour * fragments.alpha.to(device=colour.device, dtype=colour.dtype)
    return _composite(fragments, colour, background)


# ---------------------------------------------------------------------------------------------- UV atlas
@dataclass(frozen=True)
class UVAtlas:
    """Per-face UVs in a regular grid atlas.

    Attributes:
        face_uvs: (F, 3, 2) float32 UV of each face corner (corner k is vertex ``faces[f, k]``).
        texture_size: T, the side of the square texture the margins were computed for.
        cells: cells per atlas side (``cells**2 >= ceil(F / 2)``); face ``f`` lives in cell ``f // 2``, row-major,
            taking the cell's upper-left half (even ``f``) or lower-right half (odd ``f``).
    """

    face_uvs: Tensor
    texture_size: int
    cells: int


def uv_atlas(
    mesh_or_faces: object, *, texture_size: int | None = None, margin: float = 1.0, texels_per_cell: int = 8
) -> UVAtlas:
    """A trivial UV layout: every face gets its own half of a square cell of a grid atlas.

    Faces ``2i`` and ``2i + 1`` share cell ``i`` (row-major over a ``cells x cells`` grid): face ``2i`` is mapped to
    the right isosceles triangle at the cell's top-left corner, face ``2i + 1`` to the one at its bottom-right, their
    corners 0, 1, 2 going to (corner, along u, along v) of the triangle. Each triangle is shrunk towards its
    incentre so its edges stay ``margin`` texels away from the cell's other half and from the neighbouring cells:
    bilinear sampling inside a face never reads another face's texels, so every face's texels are independent
    parameters. The layout ignores the 3D shape (faces of any size get the same texel count), which is fine for
    optimising a texture against renders and for export; it is not a seamless unwrap.

    Args:
        mesh_or_faces: a ``trimesh.Trimesh``, or its (F, 3) faces (only the face count matters).
        texture_size: side T of the square texture; default: the smallest power of two giving each cell at least
            ``texels_per_cell`` texels (capped at 8192).
        margin: texels kept free around each triangle (>= 0.5 for bilinear sampling).
        texels_per_cell: cell size used to pick the default ``texture_size``.

    Raises:
        MeshError: no faces, or cells too small for the margin at ``texture_size``.
    """
    faces = getattr(mesh_or_faces, "faces", mesh_or_faces)
    n_faces = len(faces)
    if n_faces == 0:
        raise MeshError("the mesh has no faces to lay out in a UV atlas")
    cells = max(1, math.ceil(math.sqrt(math.ceil(n_faces / 2))))
    if texture_size is None:
        texture_size = min(8192, 1 << max(0, math.ceil(math.log2(cells * texels_per_cell))))
    per_cell = texture_size / cells
    inradius = per_cell / (2 + math.sqrt(2))  # of the right isosceles half-cell triangle, in texels
    if inradius - margin <= 0.25:
        need = math.ceil(cells * (2 + math.sqrt(2)) * (margin + 0.5))
        raise MeshError(
            f"a {texture_size}x{texture_size} texture gives {per_cell:.2g} texels per atlas cell for {n_faces} faces, "
            f"too few for a {margin:g}-texel margin; use a texture of at least {need} texels or fewer faces"
        )
    shrink = (inradius - margin) / inradius
    r = 1 / (2 + math.sqrt(2))  # incentre offset in cell units
    upper = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=torch.float64)
    lower = torch.tensor([[1.0, 1.0], [0.0, 1.0], [1.0, 0.0]], dtype=torch.float64)
    upper = torch.tensor([r, r], dtype=torch.float64) + (upper - r) * shrink
    lower = torch.tensor([1 - r, 1 - r], dtype=torch.float64) + (lower - (1 - r)) * shrink
    f = torch.arange(n_faces)
    cell = f // 2
    origin = torch.stack([cell % cells, cell // cells], dim=1).double()  # (u, v) cell index
    local = torch.where((f % 2 == 0)[:, None, None], upper[None], lower[None])  # (F, 3, 2)
    face_uvs = ((origin[:, None, :] + local) / cells).to(torch.float32)
    return UVAtlas(face_uvs=face_uvs, texture_size=int(texture_size), cells=cells)


def textured_mesh(
    vertices: Tensor | np.ndarray, faces: Tensor | np.ndarray, face_uvs: Tensor, texture: Tensor
) -> trimesh.Trimesh:
    """A ``trimesh.Trimesh`` carrying ``texture`` through per-corner UVs (for :func:`gaussedit.mesh.extract.save_mesh`).

    Vertices are unwelded (3 per face) so every corner keeps its own UV; UVs are converted to trimesh's OpenGL
    convention (``v`` up). ``texture`` (T_h, T_w, 3) floats in [0, 1] becomes an 8-bit RGB image.
    """
    import trimesh
    from PIL import Image

    v = np.asarray(vertices.detach().cpu() if isinstance(vertices, Tensor) else vertices, dtype=np.float64)
    f = np.asarray(faces.detach().cpu() if isinstance(faces, Tensor) else faces, dtype=np.int64)
    uv = face_uvs.detach().cpu().double().numpy().reshape(-1, 2).copy()
    uv[:, 1] = 1.0 - uv[:, 1]
    pixels = (texture.detach().cpu().clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
    # White diffuse/ambient and no specular: viewers multiply the texture by these (OBJ Kd, glTF baseColorFactor).
    material = trimesh.visual.material.SimpleMaterial(
        image=Image.fromarray(pixels), diffuse=(255, 255, 255, 255), ambient=(255, 255, 255, 255),
        specular=(0, 0, 0, 255),
    )
    visual = trimesh.visual.TextureVisuals(uv=uv, material=material)
    return trimesh.Trimesh(
        vertices=v[f].reshape(-1, 3), faces=np.arange(3 * len(f)).reshape(-1, 3), visual=visual, process=False
    )


__all__ = [
    "MeshFragments",
    "UVAtlas",
    "interpolate",
    "rasterize_mesh",
    "shade_texture",
    "shade_vertex_colors",
    "textured_mesh",
    "uv_atlas",
]
