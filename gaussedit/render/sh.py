"""Real spherical harmonics of degree 0-3 with gsplat's basis order and signs (Sloan's "efficient SH" form).

The colour of a Gaussian seen along the unit direction ``d`` (camera centre -> Gaussian centre) is
``max(sum_k c_k Y_k(d) + 0.5, 0)`` per channel, with coefficients ``c`` (N, K, 3) ordered DC first.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit.render.errors import RenderInputError

SH_C0 = 0.28209479177387814
SH_C1 = 0.4886025119029199
SH_C2 = (1.0925484305920792, 0.31539156525252005, 0.5462742152960396)
SH_C3 = (0.5900435899266435, 2.890611442640554, 0.4570457994644658, 0.3731763325901154, 1.445305721320277)


def num_sh_bases(degree: int) -> int:
    """(degree + 1)²: the number of SH coefficients per channel up to ``degree``."""
    return (degree + 1) ** 2


def eval_sh_bases(degree: int, dirs: Tensor) -> Tensor:
    """Evaluate the real SH basis functions up to ``degree`` at unit directions.

    Args:
        degree: 0 to 3.
        dirs: (..., 3) unit vectors.

    Returns:
        (..., (degree + 1)²) basis values, gsplat's order (index l² + l + m for order m in [-l, l]).
    """
    if not 0 <= degree <= 3:
        raise RenderInputError(f"SH degree {degree} is not supported; use a degree between 0 and 3")
    x, y, z = dirs.unbind(-1)
    out = [torch.full_like(x, SH_C0)]
    if degree >= 1:
        out += [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    if degree >= 2:
        xx, yy, zz = x * x, y * y, z * z
        out += [
            SH_C2[0] * x * y,
            -SH_C2[0] * y * z,
            SH_C2[1] * (3.0 * zz - 1.0),
            -SH_C2[0] * x * z,
            SH_C2[2] * (xx - yy),
        ]
    if degree >= 3:
        out += [
            -SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * x * y * z,
            -SH_C3[2] * y * (5.0 * zz - 1.0),
            SH_C3[3] * z * (5.0 * zz - 3.0),
            -SH_C3[2] * x * (5.0 * zz - 1.0),
            SH_C3[4] * z * (xx - yy),
            -SH_C3[0] * x * (xx - 3.0 * yy),
        ]
    return torch.stack(out, dim=-1)


def _check_coefficients(degree: int, coeffs: Tensor) -> int:
    """The (degree + 1)² coefficients per channel that ``degree`` needs; :class:`RenderInputError` if ``coeffs``
    (..., K, D) has fewer."""
    if not 0 <= degree <= 3:
        raise RenderInputError(f"SH degree {degree} is not supported; use a degree between 0 and 3")
    k = num_sh_bases(degree)
    if coeffs.shape[-2] < k:
        raise RenderInputError(
            f"SH degree {degree} needs {k} coefficients per channel but colors has {coeffs.shape[-2]}; "
            "pass a lower sh_degree or more coefficients"
        )
    return k


def spherical_harmonics(degree: int, dirs: Tensor, coeffs: Tensor) -> Tensor:
    """Raw SH colour ``sum_k c_k Y_k(normalize(dirs))`` (no +0.5 offset, no clamp).

    Shape:
        dirs: (..., 3) view directions, any length (normalised here).
        coeffs: (..., K, D) coefficients, K >= (degree + 1)²; only the first (degree + 1)² are used.
        Returns (..., D).
    """
    k = _check_coefficients(degree, coeffs)
    bases = eval_sh_bases(degree, F.normalize(dirs, p=2, dim=-1))
    return (bases[..., None] * coeffs[..., :k, :]).sum(dim=-2)


def sh_colors(degree: int, means: Tensor, coeffs: Tensor, viewmats: Tensor) -> Tensor:
    """Per-view colours of SH Gaussians: ``clamp_min(SH(d) + 0.5, 0)`` with ``d`` from each camera centre.

    Shape:
        means: (N, 3) world centres; coeffs: (N, K, D) or (C, N, K, D); viewmats: (C, 4, 4) world-to-camera.
        Returns (C, N, D).
    """
    if coeffs.dim() == 3:
        coeffs = coeffs[None].expand(viewmats.shape[0], -1, -1, -1)
    if degree == 0:  # Y_00 is the constant SH_C0: no view directions; per view, so the gradients keep their bits
        _check_coefficients(0, coeffs)
        return torch.clamp_min(coeffs[..., 0, :] * SH_C0 + 0.5, 0.0)
    campos = torch.linalg.inv(viewmats)[:, :3, 3]  # (C, 3)
    dirs = means[None, :, :] - campos[:, None, :]  # (C, N, 3)
    return torch.clamp_min(spherical_harmonics(degree, dirs, coeffs) + 0.5, 0.0)
