"""The reconstruction loss of texture refinement: 3D Gaussian Splatting's L1 + D-SSIM.

    L_rec = (1 − λ) · L1(I, I_d) + λ · (1 − SSIM(I, I_d)),   λ = 0.2

as 3DGS (Kerbl et al. 2023) defines its D-SSIM term: ``1 − SSIM`` with SSIM averaged over pixels and channels
(an 11 x 11 Gaussian window, σ = 1.5, kornia's :func:`kornia.metrics.ssim`). Note that kornia's own
``kornia.losses.ssim_loss`` is ``(1 − SSIM) / 2``, half of this; we follow 3DGS so λ means what it means there.
"""

from __future__ import annotations

import kornia
import torch
from torch import Tensor

SSIM_WINDOW = 11


def d_ssim(images: Tensor, targets: Tensor) -> Tensor:
    """1 − mean SSIM of (B, H, W, 3) images against targets, in [0, 2] (0 = identical)."""
    a = images.permute(0, 3, 1, 2)
    b = targets.permute(0, 3, 1, 2)
    window = min(SSIM_WINDOW, a.shape[-1], a.shape[-2])
    window -= 1 - window % 2  # odd
    return 1.0 - kornia.metrics.ssim(a, b, window, max_val=1.0, padding="same").mean()


def reconstruction_loss(images: Tensor, targets: Tensor, ssim_weight: float = 0.2) -> Tensor:
    """(1 − λ) L1 + λ (1 − SSIM) of (B, H, W, 3) renders against (B, H, W, 3) targets in [0, 1]; a scalar."""
    l1 = (images - targets).abs().mean()
    if ssim_weight == 0.0:
        return l1
    return (1.0 - ssim_weight) * l1 + ssim_weight * d_ssim(images, targets)


def l1_distance(images: Tensor, targets: Tensor) -> float:
    """Mean absolute difference (a float) of two (B, H, W, 3) image batches."""
    with torch.no_grad():
        return float((images - targets).abs().mean())
