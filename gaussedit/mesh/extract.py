"""Gaussians -> a watertight, vertex-coloured triangle mesh (marching cubes on an opacity-density grid).

Pipeline of :func:`extract_mesh`:

1. **Selection.** Gaussians whose centre is inside ``roi`` (when given) and whose opacity is at least
   ``min_opacity`` (transparent floaters and pruned-but-kept rows drop out).
2. **Density grid** (:func:`density_grid`). On a regular grid of cubic voxels over the selected centres'
   bounding box plus ``padding`` (``resolution`` grid points along its longest side), evaluate the opacity density

       D(x) = sum_i o_i exp(-1/2 (x - mu_i)^T Sigma_i^-1 (x - mu_i)),   Sigma_i = R_i diag(s_i^2) R_i^T

   (``s_i = exp(log_scales)``, ``R_i`` from the wxyz quaternion), i.e. every Gaussian peaks at its opacity. Each
   Gaussian is evaluated only inside its axis-aligned 3-sigma box, vectorised with torch: Gaussians are bucketed by
   box size (rounded up to a short geometric list), and each bucket is one batched evaluation + ``index_add_``
   per chunk of ~2M (Gaussian, grid point) pairs. The same pass accumulates the colour field
   ``C(x) = sum_i w_i(x) rgb_i`` (``rgb_i = clip(0.5 + SH_C0 * sh_dc_i, 0, 1)``, the view-independent colour),
   so ``C / D`` is the density-weighted average colour at any point. Splats thinner than the grid would fall
   between grid points and vanish, so every standard deviation is widened to ``sqrt(s^2 + (h/2)^2)`` (``h``: the
   voxel size), a half-voxel low-pass that leaves the peak (the opacity) unchanged.
3. **Iso level.** ``level=None`` (the default) picks ``LEVEL_FRACTION`` (0.5) times the median density at the
   selected Gaussians' centres: the *half-maximum* contour of the object's own density. This is scale-free (it
   does not matter how many Gaussians overlap, which in trained scenes varies by orders of magnitude, or what
   opacities the optimiser settled on), and it puts the surface where it belongs for both kinds of Gaussian
   object: for a solid, filled region (density plateau P inside) the half-maximum lies on the boundary of the
   centres; for a thin shell of surface splats (density P on the shell) it lies about 1.18 sigma_n outside the
   shell, sigma_n being the splats' standard deviation along the normal -- negligible for the flat splats a 3DGS
   optimisation produces, and about one splat radius for round ones (a sphere of round splats with sigma = 0.6x
   their spacing comes out ~4% large). Higher fractions hug the centres closer but open holes wherever the
   splats thin out. A number passed as ``level`` is used as an absolute density (units of opacity: an isolated
   Gaussian of opacity o reaches o at its centre).
4. **Marching cubes** (``skimage.measure.marching_cubes``, Lewiner) on the grid padded with one layer of zeros, so
   the surface is always closed (an object cut by the grid or ROI is capped). With ``fill_cavities`` (default),
   the object's empty inside is filled first, so a hollow object (a shell of surface splats, as 3DGS produces)
   gives one outer surface rather than an outer and an inner sheet: exactly enclosed regions, and also rooms that
   are open to the outside only through gaps narrower than ``hole_radius`` (sparse splats leave such gaps; a ball
   of that radius rolled in from the grid border cannot pass them).
5. **Clean-up.** Duplicate vertices merged, optionally only the ``max_components`` largest connected components
   kept (by face count), winding made consistent and outward (positive volume per closed body), then optional
   quadric decimation to ``target_faces`` (trimesh's ``simplify_quadric_decimation``, i.e. fast-simplification,
   retried at lower aggression when it opens a closed surface). Vertex colours are sampled from the colour field
   at the final vertices (after decimation too), trilinearly.

Conventions: world coordinates in and out (the scene's units); the mesh is float64 ``trimesh.Trimesh`` with
``visual.vertex_colors`` (V, 4) uint8 RGBA (alpha 255) and ``metadata["gaussedit"]`` holding the level, voxel
size, grid shape and Gaussian count used. Computation runs in float32 on the Gaussians' device; marching cubes
and the mesh live on the host.

Failures the user can fix (no Gaussians, none opaque enough, no surface at the level, bad arguments, an
unsupported output suffix) raise :class:`~gaussedit.mesh.MeshError` with a one-line message; an empty mesh is
never returned.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch
import trimesh
from torch import Tensor

from gaussedit.cameras.rotations import quaternion_to_rotation_matrix
from gaussedit.mesh import MeshError
from gaussedit.scene.gaussians import SH_C0, Gaussians

if TYPE_CHECKING:
    from gaussedit.scene.roi import ROI

logger = logging.getLogger(__name__)

SIGMA_CUTOFF = 3.0
"""Each Gaussian is evaluated inside its axis-aligned box of this many standard deviations (3: exp(-4.5) ~ 1%)."""

LEVEL_FRACTION = 0.5
"""The default iso level is this fraction of the median density at the selected Gaussians' centres."""

HOLE_RADIUS_SIGMAS = 3.0
"""Default hole-sealing radius, in median largest standard deviations of the Gaussians (see ``hole_radius``)."""

MIN_RESOLUTION, MAX_RESOLUTION = 8, 512
"""Allowed grid resolutions (points along the longest side); 512 needs ~2 GiB of float32 grid memory."""

MESH_SUFFIXES = (".glb", ".obj", ".ply")
"""Output formats :func:`save_mesh` writes, chosen by suffix."""

_CHUNK = 1 << 21
"""(Gaussian, grid point) pairs evaluated per vectorised step: bounds the temporary memory to ~100 MB."""


# ---------------------------------------------------------------------------------------------- density grid
@dataclass
class DensityGrid:
    """Opacity density and colour sums on a regular grid.

    Attributes:
        values: (X, Y, Z, 4) float32; channel 0 is the density ``D`` at grid point ``(i, j, k)`` (world position
            ``origin + voxel_size * (i, j, k)``), channels 1-3 the colour sums ``sum_i w_i rgb_i``, so that
            ``values[..., 1:] / values[..., :1]`` is the density-weighted colour.
        origin: (3,) float64 (CPU) world position of grid point (0, 0, 0).
        voxel_size: ``h``, the grid spacing (world units, the same along every axis).
    """

    values: Tensor
    origin: Tensor
    voxel_size: float

    @property
    def density(self) -> Tensor:
        """(X, Y, Z) float32 view of the density."""
        return self.values[..., 0]

    @property
    def shape(self) -> tuple[int, int, int]:
        x, y, z, _ = self.values.shape
        return int(x), int(y), int(z)

    def sample(self, points: Tensor | np.ndarray) -> tuple[Tensor, Tensor]:
        """Trilinear density and weighted colour at world points.

        Args:
            points: (P, 3) world positions (outside the grid they are clamped to its border).

        Returns:
            density (P,) float32 and rgb (P, 3) float32 in [0, 1] (the interpolated colour sums over the
            interpolated density; 0.5 grey where the density is zero), on the grid's device.
        """
        p = points if isinstance(points, Tensor) else torch.from_numpy(np.asarray(points))
        p = p.to(device=self.values.device, dtype=torch.float64)
        nx, ny, nz = self.shape
        upper = torch.tensor([nx - 1, ny - 1, nz - 1], device=p.device, dtype=torch.float64)
        g = torch.minimum(((p - self.origin.to(p.device)) / self.voxel_size).clamp_min(0.0), upper)
        i0 = torch.minimum(g.floor(), (upper - 1).clamp_min(0)).long()
        f = (g - i0.to(g.dtype)).to(torch.float32)
        flat_values = self.values.reshape(-1, 4)
        base = (i0[:, 0] * ny + i0[:, 1]) * nz + i0[:, 2]
        out = torch.zeros(p.shape[0], 4, device=p.device)
        for dx in (0, 1):
            wx = f[:, 0] if dx else 1 - f[:, 0]
            for dy in (0, 1):
                wy = f[:, 1] if dy else 1 - f[:, 1]
                for dz in (0, 1):
                    wz = f[:, 2] if dz else 1 - f[:, 2]
                    out += (wx * wy * wz)[:, None] * flat_values[base + (dx * ny + dy) * nz + dz]
        density = out[:, 0]
        rgb = out[:, 1:] / density.clamp_min(1e-12)[:, None]
        rgb = torch.where(density[:, None] > 1e-12, rgb, torch.full_like(rgb, 0.5))
        return density, rgb.clamp(0.0, 1.0)


def _box_sizes(limit: int) -> list[int]:
    """Allowed box side lengths (grid points): 1..8, then a ~1.25x geometric progression, ending at ``limit``."""
    sizes, k = list(range(1, 9)), 8.0
    while sizes[-1] < limit:
        k *= 1.25
        sizes.append(max(sizes[-1] + 1, math.ceil(k)))
    return [s for s in sizes if s < limit] + [limit]


def density_grid(
    gaussians: Gaussians,
    *,
    resolution: int = 128,
    padding: float | None = None,
) -> DensityGrid:
    """Evaluate the opacity density and colour sums of ``gaussians`` on a grid over their centres' bounding box.

    All rows are used (select first: see :func:`extract_mesh`). See the module docstring for the formula.

    Args:
        gaussians: a non-empty scene.
        resolution: grid points along the longest side of the padded bounding box (>= 8).
        padding: world-unit margin around the centres' bounding box; default: the 99th percentile over the
            Gaussians of their largest 3-sigma axis-aligned half extent, and at least two voxels.

    Returns:
        A :class:`DensityGrid` on the Gaussians' device.
    """
    n = len(gaussians)
    if n == 0:
        raise MeshError("the scene has no Gaussians to build a density grid from; select a non-empty part")
    if not MIN_RESOLUTION <= resolution <= MAX_RESOLUTION:
        raise MeshError(f"resolution {resolution!r} must be an integer in [{MIN_RESOLUTION}, {MAX_RESOLUTION}]")
    device = gaussians.device
    means = gaussians.means.detach().to(torch.float32)
    scales = gaussians.scales.detach().to(torch.float32)
    rot = quaternion_to_rotation_matrix(gaussians.quats.detach().to(torch.float32))  # (N, 3, 3), columns: axes
    opac = gaussians.opacities.detach().to(torch.float32)
    rgb = (gaussians.sh_dc.detach().to(torch.float32) * SH_C0 + 0.5).clamp(0.0, 1.0)

    def half_extents(s: Tensor) -> Tensor:  # (N, 3): SIGMA_CUTOFF * sqrt(diag(R diag(s^2) R^T))
        return SIGMA_CUTOFF * torch.sqrt(((rot * s[:, None, :]) ** 2).sum(dim=2))

    lo, hi = means.min(dim=0).values.double(), means.max(dim=0).values.double()
    if padding is None:
        reach = half_extents(scales).max(dim=1).values.double()
        padding = float(torch.quantile(reach, 0.99)) if n > 1 else float(reach[0])
        # ... and at least two voxels (pad = 2 h with h = (extent + 2 pad) / (resolution - 1)).
        padding = max(padding, 2 * float((hi - lo).max()) / (resolution - 5))
    extent = (hi - lo) + 2 * padding
    longest = float(extent.max())
    if not math.isfinite(longest) or longest <= 0:
        raise MeshError(
            f"the selected Gaussians span a zero-size box (extent {longest:g}); pass a positive padding or select "
            "more Gaussians"
        )
    h = longest / (resolution - 1)
    dims = [max(2, math.ceil(float(e) / h - 1e-9) + 1) for e in extent]
    center = (lo + hi) / 2
    origin = center - h * (torch.tensor(dims, dtype=torch.float64) - 1) / 2
    origin_dev = origin.to(device)

    # Half-voxel low-pass: splats thinner than the grid would fall between grid points.
    s_eff = torch.sqrt(scales**2 + (0.5 * h) ** 2)
    prec = (rot / s_eff[:, None, :] ** 2) @ rot.transpose(1, 2)  # (N, 3, 3) Sigma^-1 = R diag(1/s^2) R^T
    r = half_extents(s_eff).double()
    g_lo = torch.ceil((means.double() - r - origin_dev) / h).long()
    g_hi = torch.floor((means.double() + r - origin_dev) / h).long()
    dims_t = torch.tensor(dims, device=device)
    k = torch.minimum((g_hi - g_lo + 1).clamp(min=1), dims_t)
    key = torch.stack([_round_up(k[:, a].contiguous(), dims[a]) for a in range(3)], dim=1)
    start = torch.minimum(g_lo.clamp(min=0), dims_t - key)  # shifted so every box lies inside the grid
    start_flat = (start[:, 0] * dims[1] + start[:, 1]) * dims[2] + start[:, 2]
    # Per Gaussian, the offset of its box's first grid point from its centre (the box's grid is separable).
    base = (origin_dev + start.double() * h - means.double()).to(torch.float32)
    log_opac = torch.log(opac)
    col4 = torch.cat([torch.ones_like(opac)[:, None], rgb], dim=1)  # (N, 4): density, then colour sums

    values = torch.zeros(dims[0] * dims[1] * dims[2], 4, device=device, dtype=torch.float32)
    # One bucket per distinct box size; within a bucket, Gaussians in memory order (cache-friendly index_add_).
    packed = (key[:, 0] * (dims[1] + 1) + key[:, 1]) * (dims[2] + 1) + key[:, 2]
    order = torch.argsort(packed * (dims[0] * dims[1] * dims[2]) + start_flat)
    codes, counts = torch.unique_consecutive(packed[order], return_counts=True)
    bounds = [0, *torch.cumsum(counts, 0).tolist()]
    for b, code in enumerate(codes.tolist()):
        kx, rest = divmod(int(code), (dims[1] + 1) * (dims[2] + 1))
        ky, kz = divmod(rest, dims[2] + 1)
        members = order[bounds[b] : bounds[b + 1]]
        ar = [torch.arange(kk, device=device, dtype=torch.float32) * h for kk in (kx, ky, kz)]
        off_flat = (
            (torch.arange(kx, device=device)[:, None, None] * dims[1] + torch.arange(ky, device=device)[None, :, None])
            * dims[2]
            + torch.arange(kz, device=device)[None, None, :]
        ).reshape(-1)
        per_chunk = max(1, _CHUNK // (kx * ky * kz))
        for c in range(0, members.numel(), per_chunk):
            i = members[c : c + per_chunk]
            dx = base[i, 0, None] + ar[0]  # (n, kx)
            dy = base[i, 1, None] + ar[1]  # (n, ky)
            dz = base[i, 2, None] + ar[2]  # (n, kz)
            p = prec[i]
            # -1/2 d^T P d + log(o), split into three 2D tables whose broadcast sum is the full 3D box.
            exy = (log_opac[i, None, None] - 0.5 * p[:, 0, 0, None, None] * dx[:, :, None] ** 2
                   - 0.5 * p[:, 1, 1, None, None] * dy[:, None, :] ** 2
                   - p[:, 0, 1, None, None] * dx[:, :, None] * dy[:, None, :])
            exz = -p[:, 0, 2, None, None] * dx[:, :, None] * dz[:, None, :]
            eyz = (-0.5 * p[:, 2, 2, None, None] * dz[:, None, :] ** 2
                   - p[:, 1, 2, None, None] * dy[:, :, None] * dz[:, None, :])
            w = torch.exp(exy[:, :, :, None] + exz[:, :, None, :] + eyz[:, None, :, :]).reshape(len(i), -1)
            flat = start_flat[i, None] + off_flat[None, :]
            values.index_add_(0, flat.reshape(-1), (w[:, :, None] * col4[i, None, :]).reshape(-1, 4))
    values = values.reshape(dims[0], dims[1], dims[2], 4)
    logger.debug("density grid %s (voxel %.4g) from %d Gaussians in %d box sizes", dims, h, n, len(codes))
    return DensityGrid(values, origin, h)


def _round_up(k: Tensor, limit: int) -> Tensor:
    """Box sizes rounded up to the list of :func:`_box_sizes` (few distinct sizes -> few batched evaluations)."""
    sizes = torch.tensor(_box_sizes(limit), device=k.device)
    return sizes[torch.searchsorted(sizes, k).clamp_max(len(sizes) - 1)]


# ---------------------------------------------------------------------------------------------- extraction
def check_mesh_args(resolution: int, level: float | None, min_opacity: float, target_faces: int | None,
                    padding: float | None, max_components: int | None) -> None:
    """Raise :class:`MeshError` (one line) for an unusable extraction argument, before any work is done."""
    if isinstance(resolution, bool) or not isinstance(resolution, int) or not (
        MIN_RESOLUTION <= resolution <= MAX_RESOLUTION
    ):
        raise MeshError(f"resolution {resolution!r} must be an integer in [{MIN_RESOLUTION}, {MAX_RESOLUTION}]")
    if level is not None and not (math.isfinite(level) and level > 0):
        raise MeshError(f"iso level {level!r} must be a positive number (or None to choose it from the density)")
    if not (math.isfinite(min_opacity) and 0.0 <= min_opacity < 1.0):
        raise MeshError(f"min_opacity {min_opacity!r} must be in [0, 1)")
    if target_faces is not None and (isinstance(target_faces, bool) or not isinstance(target_faces, int)
                                     or target_faces < 4):
        raise MeshError(f"target face count {target_faces!r} must be an integer of at least 4 (a closed mesh)")
    if padding is not None and not (math.isfinite(padding) and padding >= 0):
        raise MeshError(f"padding {padding!r} must be a non-negative number (or None for 3 sigma)")
    if max_components is not None and (isinstance(max_components, bool) or not isinstance(max_components, int)
                                       or max_components < 1):
        raise MeshError(f"max_components {max_components!r} must be a positive integer (or None to keep all)")


def _select(gaussians: Gaussians, roi: ROI | str | None, min_opacity: float) -> Gaussians:
    """The Gaussians inside ``roi`` with opacity >= ``min_opacity``; MeshError when none are."""
    n = len(gaussians)
    if n == 0:
        raise MeshError("the scene has no Gaussians, so there is no surface to extract; load a non-empty scene")
    selected = gaussians
    if roi is not None:
        from gaussedit.scene.roi import parse_roi

        region = parse_roi(roi) if isinstance(roi, str) else roi
        from gaussedit.scene.fingerprint import scene_fingerprint

        mask = region.select_rows(gaussians.means.detach(), lambda: scene_fingerprint(gaussians))
        if not bool(mask.any()):
            raise MeshError(
                f"ROI {region.to_spec()} contains none of the scene's {n} Gaussians; move or enlarge the ROI"
            )
        selected = gaussians.subset(mask)
    finite = torch.isfinite(
        torch.cat([selected.means, selected.log_scales, selected.quats, selected.opacity_logits[:, None]], 1)
    ).all(dim=1) & (selected.quats.norm(dim=1) > 0)
    opac = selected.opacities.detach()
    keep = finite & (opac >= min_opacity)
    if not bool(keep.any()):
        best = float(opac[finite].max()) if bool(finite.any()) else float("nan")
        raise MeshError(
            f"none of the {len(selected)} selected Gaussians has opacity >= {min_opacity:g} (highest {best:.3g}); "
            "lower the minimum opacity (--min-opacity) or select another region"
        )
    dropped = len(selected) - int(keep.sum())
    if dropped:
        logger.info("mesh: ignoring %d of %d Gaussians (opacity < %g or non-finite)", dropped, len(selected),
                    min_opacity)
    return selected.subset(keep)


def _cavities(occupied: np.ndarray, rho: float) -> np.ndarray:
    """Empty voxels inside the object: enclosed ones, and rooms sealed off by holes narrower than ``rho`` voxels.

    Exact cavities are the empty regions not connected to the grid border (``binary_fill_holes``). For a shell
    with small gaps (sparse splats), the inside leaks out through the gaps, so a ball of radius ``rho`` is rolled in
    from the border: the outside is every empty voxel such a ball reaches (``distance_transform_edt`` twice).
    Empty regions it cannot reach are filled when a ball of that radius fits somewhere inside them (a room behind
    narrow holes); regions it cannot reach that are too thin for the ball (crevices of the outer surface) are kept.
    """
    from scipy import ndimage

    cavity = ndimage.binary_fill_holes(occupied) & ~occupied
    if rho <= 0:
        return cavity
    free = ~occupied
    deep = ndimage.distance_transform_edt(free) > rho  # where the ball's centre fits
    labels, _ = ndimage.label(deep)
    faces = [labels[[0, -1]], labels[:, [0, -1]], labels[:, :, [0, -1]]]
    border = np.unique(np.concatenate([f.ravel() for f in faces]))
    outside_centres = np.isin(labels, border[border > 0])
    reached = ndimage.distance_transform_edt(~outside_centres) <= rho
    unreached = free & ~reached
    rooms = deep & ~outside_centres
    if not rooms.any():
        return cavity
    parts, _ = ndimage.label(unreached)
    ids = np.unique(parts[rooms])
    return cavity | np.isin(parts, ids[ids > 0])


def _orient(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Consistent winding, and outward normals for every closed body (positive signed volume)."""
    if not mesh.is_winding_consistent:
        trimesh.repair.fix_winding(mesh)
    trimesh.repair.fix_inversion(mesh, multibody=True)
    return mesh


def _keep_largest(mesh: trimesh.Trimesh, max_components: int | None) -> trimesh.Trimesh:
    if max_components is None:
        return mesh
    parts = mesh.split(only_watertight=False)
    if len(parts) <= max_components:
        return mesh
    parts = sorted(parts, key=lambda m: len(m.faces), reverse=True)
    logger.info("mesh: keeping the %d largest of %d connected components", max_components, len(parts))
    return trimesh.util.concatenate(parts[:max_components])


def _decimate(mesh: trimesh.Trimesh, target_faces: int) -> trimesh.Trimesh:
    """Quadric decimation (fast-simplification, through trimesh) to at most about ``target_faces`` faces.

    fast-simplification stops once the face count reaches the target (or short of it when no collapse is
    allowed), and it does not promise to keep a closed mesh closed: at its default aggression (7) it sometimes
    leaves a non-manifold edge. So each result is re-merged, cleaned of degenerate and duplicate faces and
    re-oriented, and when a closed input came out open, decimation is retried at aggression 5 and then 3 (slower,
    more careful collapses); if all of them open the surface, the last result is kept with a warning.
    """
    if len(mesh.faces) <= target_faces:
        return mesh
    was_closed = mesh.is_watertight
    simple = mesh
    for aggression in (None, 5, 3):
        raw = mesh.simplify_quadric_decimation(face_count=target_faces, aggression=aggression)
        simple = trimesh.Trimesh(vertices=raw.vertices, faces=raw.faces, process=True)
        simple.update_faces(simple.nondegenerate_faces())
        simple.update_faces(simple.unique_faces())
        simple.remove_unreferenced_vertices()
        if len(simple.faces) == 0:
            raise MeshError(f"decimating to {target_faces} faces left nothing; ask for more faces")
        _orient(simple)
        if not was_closed or simple.is_watertight:
            break
        logger.debug("mesh: decimation at aggression %s opened the surface; retrying more carefully", aggression)
    else:
        logger.warning("mesh: decimation to %d faces opened the surface (not watertight); ask for more faces",
                       target_faces)
    logger.info("mesh: decimated %d -> %d faces", len(mesh.faces), len(simple.faces))
    return simple


def extract_mesh(
    gaussians: Gaussians,
    *,
    roi: ROI | str | None = None,
    resolution: int = 128,
    level: float | None = None,
    min_opacity: float = 0.05,
    target_faces: int | None = None,
    padding: float | None = None,
    max_components: int | None = None,
    fill_cavities: bool = True,
    hole_radius: float | None = None,
) -> trimesh.Trimesh:
    """A closed, vertex-coloured triangle mesh of the (edited) Gaussians' surface, in world coordinates.

    See the module docstring for the method and the choice of iso level.

    Args:
        gaussians: the scene (any device; not modified).
        roi: only Gaussians whose centre is inside this ROI (an :class:`~gaussedit.scene.roi.ROI` or a spec string
            such as ``"box:-1,-1,0,1,1,2"``) are meshed; None: all of them.
        resolution: grid points along the longest side of the padded bounding box, in [8, 512].
        level: absolute iso level of the opacity density; None: 0.5 x the median density at the Gaussians'
            centres (the half-maximum contour).
        min_opacity: Gaussians less opaque than this are ignored.
        target_faces: decimate to at most about this many faces (>= 4); None: keep the marching-cubes mesh.
        padding: world-unit margin of the grid around the centres' bounding box; None: the Gaussians' 3-sigma
            extent (99th percentile), at least two voxels.
        max_components: keep only this many largest connected components (drops floaters); None: keep all.
        fill_cavities: fill the object's empty inside before marching cubes (one outer surface for hollow
            shells of splats, rather than an outer and an inner sheet).
        hole_radius: with ``fill_cavities``, gaps in a shell narrower than about this radius (world units) are
            sealed so that its inside is still filled; None: 3 x the median largest standard deviation of the
            Gaussians, kept within 2-8 voxels; 0: fill exactly enclosed regions only.

    Returns:
        A ``trimesh.Trimesh`` with (V, 4) uint8 vertex colours, watertight and outward facing where the surface
        is closed (always, before decimation, since the grid border is capped).

    Raises:
        MeshError: no Gaussians, none inside the ROI, none opaque enough, no surface at the level, bad arguments.
        ConfigError: ``roi`` is a malformed spec string.
    """
    check_mesh_args(resolution, level, min_opacity, target_faces, padding, max_components)
    if hole_radius is not None and not (math.isfinite(hole_radius) and hole_radius >= 0):
        raise MeshError(f"hole radius {hole_radius!r} must be a non-negative number (or None to choose it)")
    selected = _select(gaussians, roi, min_opacity)
    grid = density_grid(selected, resolution=resolution, padding=padding)
    centre_density, _ = grid.sample(selected.means.detach())
    if level is None:
        level = LEVEL_FRACTION * float(centre_density.median())
        if not level > 0:
            raise MeshError("the density at the Gaussians' centres is zero, so no iso level can be chosen; "
                            "pass a level or check the scales")
    volume = np.pad(grid.density.cpu().numpy(), 1)  # one layer of zeros: a closed surface
    peak = float(volume.max())
    if not peak > level:
        raise MeshError(
            f"no surface at iso level {level:.4g}: the density of the {len(selected)} Gaussians peaks at {peak:.4g}; "
            "lower the level or the minimum opacity"
        )
    h = grid.voxel_size
    if fill_cavities:
        if hole_radius is None:
            sigma = float(selected.scales.detach().max(dim=1).values.median())
            rho = min(max(HOLE_RADIUS_SIGMAS * sigma / h, 2.0), 8.0)
        else:
            rho = hole_radius / h
        cavity = _cavities(volume >= level, rho)
        if cavity.any():
            volume[cavity] = 2 * level
            logger.debug("mesh: filled %d enclosed empty voxels (hole radius %.2g voxels)", int(cavity.sum()), rho)

    from skimage.measure import marching_cubes

    try:
        verts, faces, _, _ = marching_cubes(volume, level=level, spacing=(h, h, h), allow_degenerate=False)
    except (ValueError, RuntimeError) as exc:  # skimage: "Surface level must be within volume data range."
        raise MeshError(f"no surface at iso level {level:.4g} ({exc}); lower the level") from None
    if len(faces) == 0:
        raise MeshError(f"no surface at iso level {level:.4g}; lower the level or raise the resolution")
    verts = verts + (grid.origin.numpy() - h)  # padded index 0 is one voxel before the grid's origin
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0:
        raise MeshError(f"the surface at iso level {level:.4g} is degenerate; raise the resolution")
    mesh = _keep_largest(mesh, max_components)
    _orient(mesh)
    if target_faces is not None:
        mesh = _decimate(mesh, target_faces)
    _, rgb = grid.sample(torch.from_numpy(np.asarray(mesh.vertices)))
    colours = np.concatenate(
        [np.round(rgb.cpu().numpy() * 255).astype(np.uint8), np.full((len(mesh.vertices), 1), 255, np.uint8)], axis=1
    )
    mesh.visual = trimesh.visual.ColorVisuals(mesh=mesh, vertex_colors=colours)
    mesh.metadata["gaussedit"] = {
        "level": float(level),
        "voxel_size": float(h),
        "grid_shape": list(grid.shape),
        "n_gaussians": len(selected),
        "min_opacity": float(min_opacity),
    }
    logger.info(
        "mesh: %d vertices, %d faces (watertight: %s) from %d Gaussians, grid %s, iso level %.4g",
        len(mesh.vertices), len(mesh.faces), mesh.is_watertight, len(selected), "x".join(map(str, grid.shape)), level,
    )
    return mesh


# ---------------------------------------------------------------------------------------------- saving
def save_mesh(mesh: trimesh.Trimesh, path: str | os.PathLike[str]) -> None:
    """Write ``mesh`` atomically as ``.glb``, ``.obj`` or ``.ply`` (by suffix), keeping its colours.

    Vertex colours are kept in all three formats. A textured mesh (``trimesh.visual.TextureVisuals`` with an
    image, e.g. from :func:`gaussedit.mesh.raster.textured_mesh`) keeps its texture in ``.glb`` (embedded) and
    ``.obj`` (``NAME.mtl`` and ``NAME.png`` written beside ``NAME.obj``); ``.ply`` cannot hold a texture, so the
    texture is sampled at the vertices' UVs into vertex colours (with a warning).

    Every file goes to a temporary file in the destination folder that replaces its target only once complete
    (:func:`gaussedit.io.atomic.atomic_write`; an OBJ's sidecars are written before the OBJ itself); existing files
    are overwritten (the CLI asks for ``--force``).

    Raises:
        MeshError: another suffix, a missing folder, an empty mesh, or a write failure (one line).
    """
    from gaussedit.io.atomic import atomic_write

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"{os.fspath(p)}: cannot write a mesh as {suffix or 'a file without suffix'!r}; "
                        f"use one of {', '.join(MESH_SUFFIXES)}")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise MeshError(f"{os.fspath(p)}: cannot write: folder {os.fspath(folder)} does not exist")
    if len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise MeshError(f"{os.fspath(p)}: the mesh is empty; nothing to write")
    textured = getattr(mesh.visual, "kind", None) == "texture" and getattr(mesh.visual.material, "image", None)
    files: dict[Path, bytes | str] = {}
    if textured and suffix == ".obj":
        from trimesh.exchange.obj import export_obj

        mesh = mesh.copy()
        mesh.visual.material.name = p.stem  # the image is written as <stem>.png
        text, sidecars = export_obj(mesh, return_texture=True, mtl_name=f"{p.stem}.mtl")
        files = {folder / name: data for name, data in sidecars.items()}
        files[p] = text
    else:
        if textured and suffix == ".ply":
            logger.warning("%s: PLY cannot hold a texture; writing it as vertex colours (use .glb or .obj to keep it)",
                           p)
            mesh = mesh.copy()
            mesh.visual = mesh.visual.to_color()
        files[p] = mesh.export(file_type=suffix[1:])
    try:
        for target, data in files.items():
            with atomic_write(target) as f:
                f.write(data.encode("utf-8") if isinstance(data, str) else data)
    except OSError as exc:
        raise MeshError(f"{os.fspath(p)}: cannot write ({exc.strerror or exc})") from None
    logger.info("wrote %s (%d vertices, %d faces)", p, len(mesh.vertices), len(mesh.faces))


__all__ = ["LEVEL_FRACTION", "MESH_SUFFIXES", "DensityGrid", "density_grid", "extract_mesh", "save_mesh"]
