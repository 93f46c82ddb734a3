"""Procedural scenes: small, deterministic Gaussian scenes built from code, for the demo and end-to-end tests.

The built-in demo scene is a cube standing on a ground plane (``+z`` up, OpenCV cameras look at it from an
orbit). Every Gaussian is axis-aligned (identity quaternion) and flattened along the surface normal, like the
surface splats a 3DGS capture produces. Nothing here is random: the same arguments give the same bytes.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from gaussedit.scene.gaussians import VALID_SH_REST, Gaussians, identity_quats, rgb_to_sh_dc

DEFAULT_CUBE_RGB = (0.15, 0.35, 0.80)
"""The demo cube's colour (a mid blue, far from the red the demo edits it to)."""

GROUND_RGB = ((0.62, 0.62, 0.60), (0.42, 0.42, 0.40))
"""The two colours of the ground plane's checkerboard."""


@dataclass(frozen=True)
class ProceduralScene:
    """A built scene plus the facts a test or demo needs about it.

    Attributes:
        gaussians: the whole scene (ground rows first, then cube rows).
        roi_spec: an axis-aligned ROI spec string (``box:...``) that holds the whole cube and no ground Gaussian.
        object_min, object_max: (3,) float corners of the cube.
        n_ground, n_object: row counts of the two parts.
    """

    gaussians: Gaussians
    roi_spec: str
    object_min: Tensor
    object_max: Tensor
    n_ground: int
    n_object: int


def _grid(n: int, lo: float, hi: float) -> Tensor:
    """(n,) float64 cell centres of ``n`` equal cells spanning [lo, hi]."""
    step = (hi - lo) / n
    return lo + step * (torch.arange(n, dtype=torch.float64) + 0.5)


def ground_plane(
    *, extent: float = 3.0, spacing: float = 0.1, height: float = 0.0, checker: float = 0.5
) -> tuple[Tensor, Tensor, Tensor]:
    """A square checkerboard ground plane of flat Gaussians at ``z = height``.

    Args:
        extent: half side length; the plane covers [-extent, extent]² in x and y.
        spacing: distance between neighbouring Gaussian centres.
        height: z of the plane.
        checker: side length of one checkerboard square.

    Returns:
        means (N, 3), rgb (N, 3) in [0, 1], scales (N, 3) linear, all float64.
    """
    n = max(1, round(2 * extent / spacing))
    xs = _grid(n, -extent, extent)
    gx, gy = torch.meshgrid(xs, xs, indexing="ij")
    means = torch.stack([gx.reshape(-1), gy.reshape(-1), torch.full((n * n,), height, dtype=torch.float64)], 1)
    parity = (torch.floor(means[:, 0] / checker) + torch.floor(means[:, 1] / checker)).remainder(2).bool()
    colours = torch.tensor(GROUND_RGB, dtype=torch.float64)
    rgb = torch.where(parity[:, None], colours[1], colours[0])
    step = 2 * extent / n
    scales = torch.tensor([0.6 * step, 0.6 * step, 0.05 * step], dtype=torch.float64).expand(n * n, 3).clone()
    return means, rgb, scales


def cube_surface(
    *, center: tuple[float, float, float], size: float, resolution: int, rgb: tuple[float, float, float]
) -> tuple[Tensor, Tensor, Tensor]:
    """Flat Gaussians tiling the six faces of an axis-aligned cube.

    Args:
        center: the cube's centre.
        size: side length.
        resolution: Gaussians per face edge (``resolution²`` per face).
        rgb: the cube's colour in [0, 1].

    Returns:
        means (6·r², 3), rgb (6·r², 3), scales (6·r², 3) linear, float64; each face's Gaussians are thin along
        the face normal.
    """
    h = size / 2
    u = _grid(resolution, -h, h)
    gu, gv = torch.meshgrid(u, u, indexing="ij")
    gu, gv = gu.reshape(-1), gv.reshape(-1)
    step = size / resolution
    c = torch.tensor(center, dtype=torch.float64)
    means, scales = [], []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        for sign in (-1.0, 1.0):
            m = torch.zeros(resolution * resolution, 3, dtype=torch.float64)
            m[:, axis] = sign * h
            m[:, a], m[:, b] = gu, gv
            s = torch.full((len(m), 3), 0.6 * step, dtype=torch.float64)
            s[:, axis] = 0.05 * step
            means.append(m + c)
            scales.append(s)
    means_t = torch.cat(means)
    return means_t, torch.tensor(rgb, dtype=torch.float64).expand(len(means_t), 3).clone(), torch.cat(scales)


def cube_on_ground(
    *,
    cube_size: float = 1.0,
    cube_rgb: tuple[float, float, float] = DEFAULT_CUBE_RGB,
    gap: float = 0.05,
    face_resolution: int = 16,
    ground_extent: float = 2.5,
    ground_spacing: float = 0.1,
    opacity: float = 0.95,
    sh_degree: int = 0,
    roi_margin: float = 0.05,
    dtype: torch.dtype = torch.float32,
) -> ProceduralScene:
    """The built-in demo scene: a cube of side ``cube_size`` standing ``gap`` above a checkerboard ground (z = 0).

    Args:
        cube_size: side length of the cube (scene units).
        cube_rgb: cube colour in [0, 1].
        gap: distance between the ground and the cube's bottom face; the ROI's bottom sits in the middle of it
            so that no ground Gaussian is inside the ROI.
        face_resolution: Gaussians per cube face edge.
        ground_extent: the ground covers [-extent, extent]² around the origin.
        ground_spacing: distance between ground Gaussians.
        opacity: opacity of every Gaussian.
        sh_degree: SH degree of the scene (higher coefficients zero).
        roi_margin: how far the ROI box reaches beyond the cube's sides and top.
        dtype: floating dtype of the tensors.

    Returns:
        A :class:`ProceduralScene` with ground rows first, then cube rows.
    """
    if cube_size <= 0 or gap <= 0 or face_resolution < 1:
        raise ValueError("cube_size and gap must be positive and face_resolution at least 1")
    h = cube_size / 2
    center = (0.0, 0.0, gap + h)
    g_means, g_rgb, g_scales = ground_plane(extent=ground_extent, spacing=ground_spacing)
    c_means, c_rgb, c_scales = cube_surface(center=center, size=cube_size, resolution=face_resolution, rgb=cube_rgb)
    means = torch.cat([g_means, c_means]).to(dtype)
    rgb = torch.cat([g_rgb, c_rgb]).to(dtype)
    scales = torch.cat([g_scales, c_scales]).to(dtype)
    n = len(means)
    gaussians = Gaussians(
        means=means.contiguous(),
        log_scales=torch.log(scales).contiguous(),
        quats=identity_quats(n, dtype=dtype),
        opacity_logits=torch.logit(torch.full((n,), opacity, dtype=torch.float64)).to(dtype),
        sh_dc=rgb_to_sh_dc(rgb).contiguous(),
        sh_rest=torch.zeros(n, VALID_SH_REST[sh_degree], 3, dtype=dtype),
    )
    lo = torch.tensor([-h, -h, gap], dtype=torch.float64)
    hi = torch.tensor([h, h, gap + cube_size], dtype=torch.float64)
    roi_lo = [-h - roi_margin, -h - roi_margin, gap / 2]
    roi_hi = [h + roi_margin, h + roi_margin, gap + cube_size + roi_margin]
    spec = "box:" + ",".join(f"{v:.6g}" for v in roi_lo + roi_hi)
    return ProceduralScene(
        gaussians=gaussians.validate(),
        roi_spec=spec,
        object_min=lo.to(dtype),
        object_max=hi.to(dtype),
        n_ground=len(g_means),
        n_object=len(c_means),
    )
