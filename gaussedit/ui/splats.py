"""Gaussians -> the arrays viser's splat renderer takes (``server.scene.add_gaussian_splats``).

viser wants, per Gaussian, the centre, the 3x3 covariance (the second moment ``R diag(s²) Rᵀ``), an RGB colour in
[0, 1] and an opacity in [0, 1]. From gaussedit's conventions (``gaussedit/scene/gaussians.py``): ``R`` from the
normalised wxyz quaternion, ``s = exp(log_scales)``, the colour is the view-independent degree-0 SH term
``SH_C0 * sh_dc + 0.5`` (clamped), the opacity ``sigmoid(opacity_logits)``. Higher SH bands are not shown.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from gaussedit.cameras.rotations import quaternion_to_rotation_matrix
from gaussedit.scene.gaussians import Gaussians, sh_dc_to_rgb


@dataclass(frozen=True)
class SplatArrays:
    """The arguments of ``add_gaussian_splats``, float32 numpy arrays.

    Attributes:
        centers: (N, 3).
        covariances: (N, 3, 3), symmetric positive semi-definite.
        rgbs: (N, 3) in [0, 1].
        opacities: (N, 1) in [0, 1].
    """

    centers: np.ndarray
    covariances: np.ndarray
    rgbs: np.ndarray
    opacities: np.ndarray

    def __len__(self) -> int:
        return int(self.centers.shape[0])

    @staticmethod
    def concat(parts: list[SplatArrays]) -> SplatArrays:
        """The parts one after another (a preview: G_n's arrays, computed once, then the new G_e's)."""
        return SplatArrays(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                             ("centers", "covariances", "rgbs", "opacities")))  # fmt: skip


@torch.no_grad()
def splat_arrays(gaussians: Gaussians) -> SplatArrays:
    """The viser arrays of ``gaussians`` (any device or dtype; computed in float32 on the CPU)."""
    g = gaussians.detach().to("cpu", torch.float32)
    n = len(g)
    if n == 0:
        z = np.zeros
        return SplatArrays(z((0, 3), np.float32), z((0, 3, 3), np.float32), z((0, 3), np.float32),
                           z((0, 1), np.float32))  # fmt: skip
    quats = g.quats
    quats = torch.where(quats.norm(dim=1, keepdim=True) > 0, quats, torch.tensor([1.0, 0, 0, 0]))
    rot = quaternion_to_rotation_matrix(quats)
    var = torch.exp(2 * g.log_scales)
    cov = (rot * var[:, None, :]) @ rot.transpose(1, 2)
    rgb = sh_dc_to_rgb(g.sh_dc).clamp(0, 1)
    opacity = torch.sigmoid(g.opacity_logits).reshape(n, 1)
    return SplatArrays(
        np.ascontiguousarray(g.means.numpy(), dtype=np.float32),
        np.ascontiguousarray(cov.numpy(), dtype=np.float32),
        np.ascontiguousarray(rgb.numpy(), dtype=np.float32),
        np.ascontiguousarray(opacity.numpy(), dtype=np.float32),
    )
