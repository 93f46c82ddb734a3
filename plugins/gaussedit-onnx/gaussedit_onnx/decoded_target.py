"""VAE-encoder gradients without a differentiable encoder: the decoded-target approximation.

For graphs the torch twin cannot run, ``vae_gradient = "decoded-target"`` encodes with onnxruntime (no gradient)
and takes the gradient back to the image through the *decoder* instead. With z = E(x) the raw posterior mean and
g_z the loss gradient with respect to z, the exact image gradient is J_E(x)ᵀ g_z; for a VAE whose decoder inverts
its encoder with orthogonal Jacobian, J_Eᵀ = J_D, and J_D g_z is the decoder's directional derivative:

    ∂L/∂x ≈ (D(z) − D(z − h · g_z)) / h

With h = 1 (the default ``decoded_target_step``) this is "image minus the decoded target" x − D(z − g_z) (taking
D(z) ≈ x), the usual decoded-target trick; a smaller h approaches the derivative itself. z and g_z live in the
VAE's own latent space, so the latent scaling factor (0.18215 for SD) enters once, by the chain rule, as for the
twin: the two agree exactly on a linear VAE whose decoder is the inverse of its encoder (tested), and approximately
on a real one (``docs/models.md`` discusses the trade-off). The cost is two decoder calls per backward pass.
"""

from __future__ import annotations

from typing import Any, Callable

import torch
from torch import Tensor


class _DecodedTarget(torch.autograd.Function):
    @staticmethod
    def forward(
        ctx: Any, images: Tensor, encode: Callable[[Tensor], Tensor], decode: Callable[[Tensor], Tensor], step: float
    ) -> Tensor:  # type: ignore[override]
        with torch.no_grad():
            mean = encode(images.detach()).to(images.dtype)
        ctx.decode, ctx.step = decode, float(step)
        ctx.save_for_backward(mean)
        return mean

    @staticmethod
    def backward(ctx: Any, grad_mean: Tensor) -> tuple[Tensor | None, None, None, None]:  # type: ignore[override]
        (mean,) = ctx.saved_tensors
        with torch.no_grad():
            decoded = ctx.decode(torch.cat([mean, mean - ctx.step * grad_mean]))
            here, target = decoded.chunk(2)
            grad_images = (here - target) / ctx.step
        return grad_images.to(grad_mean.dtype), None, None, None


class DecodedTargetEncoder:
    """A VAE encoder callable (images -> raw posterior mean) whose backward is the decoder's directional derivative.

    Args:
        encode: (B, 3, H, W) in [-1, 1] -> (B, c, h, w) raw posterior mean, no gradient (onnxruntime).
        decode: (B, c, h, w) raw latents -> (B, 3, H, W) in [-1, 1], no gradient (onnxruntime).
        step: h of the finite difference (1 = the decoded target itself).
    """

    def __init__(
        self, encode: Callable[[Tensor], Tensor], decode: Callable[[Tensor], Tensor], step: float = 1.0
    ) -> None:
        if step <= 0:
            raise ValueError(f"decoded-target step is {step}; it must be positive")
        self.encode, self.decode, self.step = encode, decode, float(step)

    def __call__(self, images: Tensor) -> Tensor:
        return _DecodedTarget.apply(images, self.encode, self.decode, self.step)
