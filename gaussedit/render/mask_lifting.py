"""Lifting 2D masks to Gaussians: which Gaussians a set of masked views shows, by their alpha-blending weights.

A rendered pixel is ``C_p = Σ_i w_ip c_i`` with ``w_ip = α_ip Π_{j<i} (1 - α_jp)`` the weight of Gaussian i at
pixel p. Given masks ``m_vp`` in [0, 1] on some views, each Gaussian's weight inside the masks and outside them,
summed over the views,

    W_in(i) = Σ_v Σ_p w_ivp m_vp,        W_out(i) = Σ_v Σ_p w_ivp (1 - m_vp),

decides: Gaussian i is selected when ``W_in > threshold · (W_in + W_out)`` and it was seen: its weight summed
over the views is at least ``min_weight`` and at least ``min_visibility`` of its unoccluded footprint
``F(i) = Σ_v o_i · 2π sqrt(det Σ2D_iv)`` (what it would weigh with nothing in front of it, for the views whose
image holds its centre). With ``threshold = 0.5`` this is the assignment FlashSplat (Shen et al. 2024)
proves optimal for a binary mask: its linear program over per-Gaussian labels, minimising the rendered masks'
disagreement with the given ones, is solved in closed form by giving each Gaussian the label with the larger
accumulated weight; GaussianEditor's semantic tracing votes the same weights with a tunable threshold instead.
We take FlashSplat's rule (the majority of a Gaussian's own contribution, not a count of views or pixels, so a
large, faint Gaussian straddling the mask's edge is decided by where its weight falls) and keep the threshold as
the knob: above 0.5 selects more conservatively, below more generously. The visibility floor is ours: a Gaussian
hidden behind the object in every view (the ground under a cube) shows only through the object's gaps, so the
little weight it gets falls inside the object's masks; FlashSplat's assignment would give it to the object. With
the floor (default 0.1) such Gaussians are left out, while thin faces seen edge-on (small weight, but all of
what they could get) stay in.

The footprint's projection is the render's own (its ``conics``, ``means2d`` and ``radii`` meta, as gsplat reports
them; a renderer without them gets :func:`unoccluded_footprint`'s). The weights come from the renderer itself:
a renderer with the ``mask_weights`` capability (:class:`~gaussedit.protocols.Renderer`) sums them itself (every
tile rasterizer; ``cpu`` in one forward-only pass per view, no backward), and any other differentiable renderer
(``gsplat``) gives them exactly through autograd: rendering constant colours (degree-0 SH, 0.5 everywhere, so no
clamp is active) the colour's gradient of ``Σ_p m_p C_p,red + (1 - m_p) C_p,green`` is ``SH_C0 · (W_in, W_out)``
per Gaussian, one forward and one backward per view, no gradient kept for anything else.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError
from gaussedit.protocols import MASK_WEIGHTS, Renderer, renderer_capabilities
from gaussedit.render.sh import SH_C0
from gaussedit.scene.gaussians import Gaussians

logger = logging.getLogger(__name__)

DEFAULT_THRESHOLD = 0.5
"""FlashSplat's optimal binary assignment: selected when most of a Gaussian's weight falls inside the masks."""

DEFAULT_MIN_WEIGHT = 1e-3
"""A Gaussian whose weight over every view sums to less (it is hidden or off-screen) is never selected."""

DEFAULT_MIN_VISIBILITY = 0.1
"""A Gaussian that gets less than this share of its unoccluded footprint's weight (mostly hidden) is never
selected."""


@dataclass(frozen=True)
class MaskWeights:
    """Per-Gaussian alpha-blending weights summed over masked views.

    Attributes:
        inside: (N,) float64, the weight on masked pixels (mask value times weight).
        outside: (N,) float64, the weight on the rest.
        footprint: (N,) float64, the weight each would get with nothing in front of it (module docstring).
    """

    inside: Tensor
    outside: Tensor
    footprint: Tensor

    @property
    def total(self) -> Tensor:
        """(N,) float64, each Gaussian's weight over all the views' pixels."""
        return self.inside + self.outside

    @property
    def visibility(self) -> Tensor:
        """(N,) float64: the share of its unoccluded footprint each Gaussian got (0 where it has none)."""
        return torch.where(self.footprint > 0, self.total / self.footprint.clamp_min(1e-12), torch.zeros_like(self.total))

    def seen(self, min_weight: float = DEFAULT_MIN_WEIGHT, min_visibility: float = DEFAULT_MIN_VISIBILITY) -> Tensor:
        """(N,) bool: the Gaussians the views show enough of to decide them."""
        return (self.total >= min_weight) & (self.visibility >= min_visibility)

    def selected(self, threshold: float = DEFAULT_THRESHOLD, min_weight: float = DEFAULT_MIN_WEIGHT,
                 min_visibility: float = DEFAULT_MIN_VISIBILITY) -> Tensor:  # fmt: skip
        """(N,) bool: ``inside > threshold · total`` among the Gaussians :meth:`seen`."""
        if not 0.0 <= threshold < 1.0:
            raise ConfigError(f"the lifting threshold is {threshold}; expected a share in [0, 1)")
        return self.seen(min_weight, min_visibility) & (self.inside > threshold * self.total)


def check_masks(masks: Tensor, cameras: Cameras) -> Tensor:
    """``masks`` as (C, H, W) float32 in [0, 1] for ``cameras``.

    Raises:
        ConfigError: one mask per camera at the cameras' size is required; values must lie in [0, 1].
    """
    masks = torch.as_tensor(masks)
    expected = (len(cameras), cameras.height, cameras.width)
    if masks.ndim == 4 and masks.shape[-1] == 1:
        masks = masks[..., 0]
    if tuple(masks.shape) != expected:
        raise ConfigError(f"masks have shape {tuple(masks.shape)}; expected one {cameras.width}x{cameras.height} mask "
                          f"per view, {expected} (C, H, W)")  # fmt: skip
    masks = masks.to(torch.float32)
    if not bool(torch.isfinite(masks).all()) or float(masks.min()) < 0.0 or float(masks.max()) > 1.0:
        raise ConfigError("mask values must lie in [0, 1] (0 outside the object, 1 inside)")
    return masks


def mask_weights(renderer: Renderer, gaussians: Gaussians, cameras: Cameras, masks: Tensor) -> MaskWeights:
    """Each Gaussian's weight inside and outside ``masks`` (C, H, W in [0, 1]), summed over the C views.

    A renderer with the ``mask_weights`` capability (every tile rasterizer; ``cpu`` in one forward-only pass)
    gives them directly; any other renderer through a colour gradient of its ``rasterize`` (module docstring).
    One view at a time: memory stays that of one render (and its backward); the scene gets no gradient.
    """
    masks = check_masks(masks, cameras)
    g = gaussians.detach()
    n = len(g)
    direct = MASK_WEIGHTS in renderer_capabilities(renderer)
    inside = torch.zeros(n, dtype=torch.float64)
    outside = torch.zeros(n, dtype=torch.float64)
    footprint = torch.zeros(n, dtype=torch.float64)
    for v in range(len(cameras)):
        viewmat = cameras.viewmats[v : v + 1].to(g.device, g.dtype)
        K = cameras.Ks[v : v + 1].to(g.device, g.dtype)
        if direct:
            weights, meta = renderer.mask_weights(g.means, g.quats, g.scales, g.opacities, viewmat, K,
                                                  cameras.width, cameras.height, masks[v : v + 1].to(g.device))  # fmt: skip
            weights = weights[0].to("cpu", torch.float64)
        else:
            weights, meta = _weights_by_gradient(renderer, g, viewmat, K, cameras.width, cameras.height, masks[v])
        inside += weights[:, 0]
        outside += weights[:, 1]
        if all(isinstance(meta.get(key), Tensor) for key in ("conics", "means2d", "radii")):  # the render's own
            footprint += _footprint(meta["conics"][0].detach(), meta["means2d"][0].detach(),
                                    (meta["radii"][0] > 0).any(-1), g.opacities.detach(), cameras.width,
                                    cameras.height)  # fmt: skip
        else:  # a renderer that does not report its projection
            footprint += unoccluded_footprint(g, cameras[v : v + 1])
    return MaskWeights(inside.clamp_min(0.0), outside.clamp_min(0.0), footprint)


def _weights_by_gradient(renderer: Renderer, g: Gaussians, viewmat: Tensor, K: Tensor, width: int, height: int,
                         mask: Tensor) -> tuple[Tensor, dict]:  # fmt: skip
    """(N, 2) float64 weights inside and outside ``mask`` (H, W) of one view, and the render's meta, from the
    colour gradient of one ``rasterize`` call (constant 0.5 grey, degree-0 SH, so no clamp is active)."""
    colors = torch.zeros(len(g), 1, 3, dtype=g.dtype, device=g.device, requires_grad=True)
    with torch.enable_grad():
        renders, _, meta = renderer.rasterize(g.means, g.quats, g.scales, g.opacities, colors, viewmat, K, width,
                                              height, sh_degree=0)  # fmt: skip
        m = mask.to(renders.device, renders.dtype)
        objective = (renders[0, ..., 0] * m).sum() + (renders[0, ..., 1] * (1.0 - m)).sum()
        (grad,) = torch.autograd.grad(objective, colors)
    return grad[:, 0, :2].detach().to("cpu", torch.float64) / SH_C0, meta


@torch.no_grad()
def unoccluded_footprint(gaussians: Gaussians, cameras: Cameras) -> Tensor:
    """(N,) float64: ``Σ_v min(o, 0.99) · 2π sqrt(det Σ2D_v)`` over the views whose image holds the Gaussian's
    projected centre: the weight it would get with nothing in front of it (the integral of its splat)."""
    from gaussedit.render.projection import project_gaussians

    g = gaussians.detach().to(dtype=torch.float64)
    proj = project_gaussians(g.means, g.quats, g.scales, g.opacities, cameras.viewmats.to(torch.float64).to(g.device),
                             cameras.Ks.to(torch.float64).to(g.device), cameras.width, cameras.height)  # fmt: skip
    return _footprint(proj.conics, proj.means2d, proj.valid, g.opacities, cameras.width, cameras.height)


def _footprint(conics: Tensor, means2d: Tensor, valid: Tensor, opacities: Tensor, width: int, height: int) -> Tensor:
    """(N,) float64 ``Σ_v min(o, 0.99) · 2π / sqrt(det conic_v)`` over the views (leading dims of ``conics`` (..., N,
    3), ``means2d`` (..., N, 2), ``valid`` (..., N)) whose image holds the projected centre."""
    conics, means2d = conics.to(torch.float64), means2d.to(torch.float64)
    a, b, c = conics.unbind(-1)
    det = (a * c - b * b).clamp_min(0.0)
    mx, my = means2d.unbind(-1)
    on_image = valid & (mx >= 0) & (mx < width) & (my >= 0) & (my < height) & (det > 0)
    area = torch.where(on_image, 2 * torch.pi / det.clamp_min(1e-30).sqrt(), torch.zeros_like(det))
    weighted = opacities.to(torch.float64).clamp_max(0.99) * area
    return weighted.reshape(-1, weighted.shape[-1]).sum(dim=0).to("cpu", torch.float64)


def lift_masks(
    renderer: Renderer,
    gaussians: Gaussians,
    cameras: Cameras,
    masks: Tensor,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    min_weight: float = DEFAULT_MIN_WEIGHT,
    min_visibility: float = DEFAULT_MIN_VISIBILITY,
) -> Tensor:
    """(N,) bool: the Gaussians the masks show (module docstring: FlashSplat's majority of weight).

    Raises:
        ConfigError: masks of the wrong count, size or values; a threshold outside [0, 1).
    """
    weights = mask_weights(renderer, gaussians, cameras, masks)
    selected = weights.selected(threshold, min_weight, min_visibility)
    logger.info("lifted %d masks: %d of %d Gaussians selected (threshold %.2f)", len(cameras), int(selected.sum()),
                len(gaussians), threshold)  # fmt: skip
    return selected


__all__ = ["DEFAULT_MIN_VISIBILITY", "DEFAULT_MIN_WEIGHT", "DEFAULT_THRESHOLD", "MaskWeights", "check_masks",
           "lift_masks", "mask_weights", "unoccluded_footprint"]
