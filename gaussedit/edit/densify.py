"""Optional densify/prune of the edited Gaussians G_e (GaussianDreamer / 3DGS style, off by default).

The loop accumulates, per Gaussian of G_e, the norm of the gradient of its 3D centre on every step where it got
one (:class:`DensifyStats`). Every ``every`` iterations inside ``[start, stop)``, :func:`densify_and_prune`:

1. selects Gaussians whose mean gradient norm exceeds ``grad_threshold`` (the highest first, within the
   ``max_gaussians`` budget);
2. clones the small ones (largest scale <= ``split_scale`` x ROI radius scale): an exact copy is appended;
3. splits the large ones: two children drawn inside the parent (centre + R·(s ⊙ z), z ~ N(0, I) from the
   passed generator) with scales divided by 1.6 replace the parent;
4. prunes Gaussians whose opacity is below ``min_opacity`` (keeping at least one).

Adam moments of surviving rows are kept, new rows start from zero moments (as 3DGS does); the step count is
shared. The parameter tensors are replaced in the optimizer in place of the old ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from gaussedit.render.projection import quat_to_rotmat


@dataclass
class DensifyConfig:
    """Optional GaussianDreamer-style densify/prune of G_e (off by default, as in the paper's defaults).

    Every ``every`` iterations in ``[start, stop)``: Gaussians whose mean 3D position-gradient norm since the last
    densification exceeds ``grad_threshold`` are cloned (largest scale <= ``split_scale`` x ROI radius scale) or
    split in two smaller ones (larger); then Gaussians with opacity below ``min_opacity`` are pruned. G_e never
    grows beyond ``max_gaussians``. The statistic is the gradient of the 3D centres (renderer-independent), not
    3DGS's screen-space one, so thresholds are in loss-per-scene-unit.
    """

    __pydantic_config__ = {"extra": "forbid"}

    enabled: bool = False
    start: int = 100
    stop: int = 900
    every: int = 100
    grad_threshold: float = 2e-4
    split_scale: float = 0.02
    min_opacity: float = 0.005
    max_gaussians: int = 200_000


@dataclass
class DensifyStats:
    """Running sums of G_e's centre-gradient norms since the last densification.

    Attributes:
        grad_sum: (N,) float sum of ||∂L/∂μ_i|| over the steps where it was non-zero.
        count: (N,) float number of such steps.
    """

    grad_sum: Tensor
    count: Tensor

    @classmethod
    def zeros(cls, n: int, *, device: torch.device | str = "cpu") -> "DensifyStats":
        return cls(torch.zeros(n, device=device), torch.zeros(n, device=device))

    def update(self, means_grad: Tensor | None) -> None:
        """Add one step's (N, 3) centre gradients (None: nothing to add)."""
        if means_grad is None:
            return
        norm = means_grad.detach().norm(dim=1).to(self.grad_sum.dtype)
        seen = norm > 0
        self.grad_sum += norm
        self.count += seen.to(self.count.dtype)

    def mean(self) -> Tensor:
        """(N,) mean gradient norm over the steps a Gaussian was seen (0 when never)."""
        return self.grad_sum / self.count.clamp_min(1.0)


def is_densify_step(config: DensifyConfig, iteration: int) -> bool:
    """Whether densification runs after 0-based ``iteration`` (the (iteration+1)-th completed step)."""
    done = iteration + 1
    return config.enabled and config.start <= done < config.stop and done % config.every == 0


@dataclass
class DensifyResult:
    """Row bookkeeping of one densification: ``source[j]`` is the old row new row j came from; ``fresh[j]`` is True
    for rows created by cloning/splitting (zero Adam moments)."""

    source: Tensor
    fresh: Tensor
    n_cloned: int
    n_split: int
    n_pruned: int


def plan_densify(
    params: dict[str, Tensor],
    stats: DensifyStats,
    config: DensifyConfig,
    radius_scale: float,
) -> tuple[Tensor, Tensor, Tensor]:
    """Rows to clone, rows to split and the keep mask after pruning (before growth).

    Returns:
        clone (K1,) int64, split (K2,) int64, keep (N,) bool.
    """
    n = params["means"].shape[0]
    grads = stats.mean().to(params["means"].device)
    budget = max(0, config.max_gaussians - n)
    selected = torch.nonzero(grads > config.grad_threshold)[:, 0]
    if len(selected) > budget:  # highest gradients first, ties by row index (stable sort)
        order = torch.sort(grads[selected], descending=True, stable=True).indices
        selected = torch.sort(selected[order[:budget]]).values
    big = params["log_scales"].detach().max(dim=1).values[selected] > math.log(config.split_scale * radius_scale)
    clone, split = selected[~big], selected[big]
    opacity = torch.sigmoid(params["opacity_logits"].detach())
    keep = opacity >= config.min_opacity
    keep[split] = False  # a split parent is replaced by its children
    if not bool(keep.any()) and len(clone) + len(split) == 0:
        keep[torch.argmax(opacity)] = True
    return clone, split, keep


def densify_and_prune(
    params: dict[str, Tensor],
    extras: dict[str, np.ndarray],
    stats: DensifyStats,
    config: DensifyConfig,
    radius_scale: float,
    generator: torch.Generator,
) -> tuple[dict[str, Tensor], dict[str, np.ndarray], DensifyResult]:
    """New G_e tensors after one densify/prune (see the module docstring); no autograd.

    Args:
        params: G_e fields (``means`` (N,3), ``log_scales`` (N,3), ``quats`` (N,4) wxyz, ``opacity_logits`` (N,),
            ``sh_dc`` (N,3), ``sh_rest`` (N,K,3)).
        extras: host per-Gaussian extras, each (N,).
        stats: the accumulated gradient statistics.
        config: thresholds and budget.
        radius_scale: the ROI's size, for the clone/split scale threshold.
        generator: source of the split children's offsets.

    Returns:
        (new params, new extras, bookkeeping) with rows ordered kept, clones, split children.
    """
    clone, split, keep = plan_densify(params, stats, config, radius_scale)
    kept = torch.nonzero(keep)[:, 0]
    source = torch.cat([kept, clone, split, split])
    n_new = len(clone) + 2 * len(split)
    fresh = torch.cat([torch.zeros(len(kept), dtype=torch.bool), torch.ones(n_new, dtype=torch.bool)])
    with torch.no_grad():
        out = {name: t.detach()[source].clone() for name, t in params.items()}
        if len(split):
            first = len(kept) + len(clone)
            rows = slice(first, first + 2 * len(split))
            parent_scales = torch.exp(out["log_scales"][rows])
            rot = quat_to_rotmat(torch.nn.functional.normalize(out["quats"][rows], dim=-1))
            z = torch.randn(parent_scales.shape, generator=generator, dtype=parent_scales.dtype)
            offsets = (rot @ (parent_scales * z.to(parent_scales.device))[:, :, None])[:, :, 0]
            out["means"][rows] += offsets
            out["log_scales"][rows] -= math.log(1.6)
    host_source = source.cpu().numpy()
    new_extras = {k: v[host_source].copy() for k, v in extras.items()}
    result = DensifyResult(source, fresh, len(clone), len(split), int((~keep).sum()) - len(split))
    return out, new_extras, result


def remap_adam_state(old: dict[str, Tensor], result: DensifyResult) -> dict[str, Tensor]:
    """Adam moments for the new rows: surviving rows keep theirs, fresh rows get zeros; ``step`` is kept."""
    out = dict(old)
    for key in ("exp_avg", "exp_avg_sq"):
        if key in old:
            moved = old[key][result.source.to(old[key].device)].clone()
            moved[result.fresh.to(moved.device)] = 0
            out[key] = moved
    return out
