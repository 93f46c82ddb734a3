"""GaussEdit's initialization of the edited Gaussians (issue #4 part 2).

Given a scene split by an ROI into G_in (inside) and G_n (outside) (:func:`gaussedit.scene.roi.split_scene`):

1. **Farthest point sampling** of the centres of G_in down to ``num_points`` (default 50,000; all of them when
   G_in has fewer), with fpsample's QuickFPS (``bucket_fps_kdline_sampling``): 50k out of 500k takes about a
   second on one CPU core (``benchmarks/fps.py``).
2. **Reset** of the sampled Gaussians G_e, as in the paper: random colours (uniform RGB in [0, 1) written as the
   SH DC term, higher-order SH zero), identity rotations, opacity 0.1 (logit ``LOGIT_0_1``), and "unit
   scaling": one common isotropic scale for every Gaussian, chosen relative to the ROI (see
   :class:`InitConfig`). Centres are kept.
3. **G_all = G_n ⊕ G_e**: the untouched Gaussians first, in scene order and bit for bit, then G_e.

``enabled=False`` skips 1-2 (the paper's "w/o initialization" ablation): G_e is G_in unchanged.

Extras (per-Gaussian PLY properties such as normals) of G_e are **copied from the sampled source rows**, like
every other field before the reset, so provenance metadata stays aligned; :attr:`EditInit.source_indices` names
those rows.

Randomness: everything comes from the passed ``torch.Generator``, in this order: the FPS start index
(``torch.randint``), then the colours (``torch.rand``). The same generator state gives the same bytes.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import fpsample
import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.scene.gaussians import LOGIT_0_1, Gaussians, identity_quats, rgb_to_sh_dc
from gaussedit.scene.roi import ROI, RoiSplit
from gaussedit.scene.stats import quantile_box

logger = logging.getLogger(__name__)

SCALE_MODES = ("spacing", "nn", "roi", "absolute")


@dataclass
class InitConfig:
    """How the edited Gaussians are initialised.

    Attributes:
        enabled: False gives the "w/o initialization" ablation (G_e = G_in unchanged).
        num_points: farthest-point samples kept from G_in (all of G_in when it has fewer).
        scale_mode: what "unit scaling" means, i.e. how the reset linear scale (standard deviation, the same on
            all three axes) is chosen, each mode multiplied by ``scale``:

            * ``"spacing"`` (default): one common value for every Gaussian, the mean over the sampled points of
              their nearest-neighbour spacing (``sqrt`` of the mean squared distance to their 3 nearest sampled
              neighbours, as 3DGS initialises from point clouds). Neighbouring Gaussians then overlap by about
              one standard deviation, so the sampled points cover the ROI without holes whatever its size.
            * ``"nn"``: that spacing per Gaussian (the 3DGS initialization), so Gaussians are isotropic but
              sized by their local density.
            * ``"roi"``: one common value, ``scale`` times the ROI's ``radius_scale`` (its half diagonal).
            * ``"absolute"``: one common value of ``scale`` scene units.
        scale: multiplier of the mode (for ``"absolute"``: the scale itself, in scene units).
    """

    enabled: bool = True
    num_points: int = 50_000
    scale_mode: str = "spacing"
    scale: float = 1.0


def validate_init_config(config: InitConfig) -> None:
    """Raise :class:`ConfigError` (one line, naming the field) for an unusable config."""
    if isinstance(config.num_points, bool) or int(config.num_points) != config.num_points or config.num_points < 1:
        raise ConfigError(f"init num_points is {config.num_points!r}; expected a whole number >= 1")
    if config.scale_mode not in SCALE_MODES:
        raise ConfigError(f"init scale_mode is {config.scale_mode!r}; expected one of {', '.join(SCALE_MODES)}")
    if not (isinstance(config.scale, (int, float)) and math.isfinite(config.scale) and config.scale > 0):
        raise ConfigError(f"init scale is {config.scale!r}; expected a positive number")


@dataclass
class EditInit:
    """The initialised scene.

    Attributes:
        edited: G_e, the Gaussians the edit optimises (reset unless initialization is disabled), in FPS order.
        untouched: G_n, the Gaussians outside the ROI, in scene order, bit-identical to the scene's rows.
        combined: G_all = G_n ⊕ G_e (``untouched`` rows first, then ``edited``).
        n_edit: number of Gaussians in G_e.
        source_indices: (n_edit,) int64 scene rows each Gaussian of G_e came from.
    """

    edited: Gaussians
    untouched: Gaussians
    combined: Gaussians
    n_edit: int
    source_indices: Tensor

    @property
    def edit_slice(self) -> slice:
        """The rows of G_e in ``combined``."""
        return slice(len(self.untouched), len(self.combined))

    @property
    def edit_mask(self) -> Tensor:
        """(len(combined),) bool on the scene's device, True for the rows of G_e."""
        mask = torch.zeros(len(self.combined), dtype=torch.bool, device=self.combined.device)
        mask[self.edit_slice] = True
        return mask


# ---------------------------------------------------------------------------------------------- FPS
def bucket_height(n_points: int) -> int:
    """KD-tree height for fpsample's QuickFPS: 2**h points per bucket, about n/1024 (3 to 9, <= log2 n)."""
    h = min(9, max(3, round(math.log2(max(n_points, 2))) - 10))
    return max(1, min(h, math.floor(math.log2(max(n_points, 2)))))


def farthest_point_sample(
    points: Tensor, k: int, *, start_index: int | None = None, generator: torch.Generator | None = None
) -> Tensor:
    """Indices of ``k`` farthest-point samples of ``points`` (fpsample QuickFPS, exact FPS order).

    Each pick is the point farthest from all earlier picks. The sequence is a deterministic function of
    ``points`` and the start index, which is ``start_index``, else drawn from ``generator``
    (``torch.randint``), else 0. Note that fpsample 1.0.2's bucket sampler interprets the start index in its
    internal KD-tree order, so the first pick is not necessarily ``points[start_index]``; it is still fixed by
    the start index.

    Args:
        points: (N, D) floating point coordinates (any device; sampled on the CPU in float32).
        k: number of samples; ``k >= N`` returns ``arange(N)``.
        start_index: index in [0, N) that seeds the sampling.
        generator: seeded generator to draw the start index from (when ``start_index`` is None).

    Returns:
        (min(k, N),) int64 indices on the device of ``points``, distinct, in FPS order.
    """
    if points.ndim != 2:
        raise ValueError(f"points has shape {tuple(points.shape)}; expected (N, D)")
    n = int(points.shape[0])
    if start_index is not None and generator is not None:
        raise ValueError("pass start_index or generator, not both")
    if k >= n:
        return torch.arange(n, dtype=torch.int64, device=points.device)
    if k <= 0:
        return torch.zeros(0, dtype=torch.int64, device=points.device)
    if start_index is None:
        if generator is None:
            start_index = 0
        else:
            start_index = int(torch.randint(n, (1,), generator=generator, device=generator.device))
    if not 0 <= start_index < n:
        raise ValueError(f"start_index {start_index} is outside [0, {n})")
    pc = np.ascontiguousarray(points.detach().cpu().to(torch.float32).numpy())
    idx = fpsample.bucket_fps_kdline_sampling(pc, int(k), h=bucket_height(n), start_idx=int(start_index))
    return torch.from_numpy(idx.astype(np.int64)).to(points.device)


# ---------------------------------------------------------------------------------------------- kNN
def knn_distances(points: Tensor, k: int = 3, *, max_pairs: int = 2_000_000) -> Tensor:
    """Exact distances to the ``k`` nearest other points, via a uniform grid (no scipy, no N² memory).

    Points are bucketed into cubic cells; each point's candidates are the points of its 27 neighbouring cells,
    which is exact whenever its k-th distance is at most the cell size. The few points where it is not are
    redone by brute force against all points. The cell size starts from the bounding box volume per point and
    is halved while the candidate pairs exceed ``400 N`` (surfaces, clusters) and halving still thins them.

    Args:
        points: (N, 3) floating coordinates (computed on the CPU in their dtype).
        k: neighbours per point.
        max_pairs: candidate pairs evaluated per chunk (bounds memory at about 100 bytes per pair).

    Returns:
        (N, k) distances in ascending order, in ``points``' dtype on the CPU; ``inf`` where a point has fewer
        than k others.
    """
    p = points.detach().cpu()
    if not p.is_floating_point():
        p = p.to(torch.float32)
    n = int(p.shape[0])
    if n <= 1 or k <= 0:
        return torch.full((n, max(k, 0)), math.inf, dtype=p.dtype)
    if n <= 2048:
        return _knn_brute(p, torch.arange(n), k, max_pairs)
    order, starts, counts, pairs_a, pairs_b, cell = _grid_cells(p)
    ps = p[order]
    best = torch.full((n, k), math.inf, dtype=p.dtype)  # squared distances, rows in sorted order
    a_start, a_count, b_start, b_count = _split_blocks(
        starts[pairs_a], counts[pairs_a], starts[pairs_b], counts[pairs_b], max_pairs
    )
    sizes = a_count * b_count
    bounds = torch.cumsum(sizes, 0)
    lo = 0
    while lo < len(sizes):
        # The longest run of blocks whose point pairs fit in max_pairs (at least one block).
        base = int(bounds[lo - 1]) if lo else 0
        hi = max(lo + 1, int(torch.searchsorted(bounds, base + max_pairs, right=True)))
        best = _merge_pairs(ps, best, a_start[lo:hi], a_count[lo:hi], b_start[lo:hi], b_count[lo:hi], k)
        lo = hi
    dist = best.sqrt()
    unsorted = torch.empty_like(dist)
    unsorted[order] = dist
    # Exactness: neighbours within one cell size are all among the 27 cells' points.
    redo = torch.nonzero(~(unsorted[:, -1] <= cell))[:, 0]
    if len(redo):
        unsorted[redo] = _knn_brute(p, redo, k, max_pairs)
    return unsorted


def _knn_brute(p: Tensor, queries: Tensor, k: int, max_pairs: int) -> Tensor:
    """(Q, k) exact kNN distances of the rows ``queries`` of ``p`` against all of ``p``, chunked."""
    n = int(p.shape[0])
    kk = min(k, n - 1)
    out = torch.full((len(queries), k), math.inf, dtype=p.dtype)
    step = max(1, max_pairs // n)
    for i in range(0, len(queries), step):
        q = queries[i : i + step]
        d = torch.cdist(p[q], p, compute_mode="donot_use_mm_for_euclid_dist")
        d[torch.arange(len(q)), q] = math.inf
        out[i : i + step, :kk] = d.topk(kk, dim=1, largest=False).values
    return out


def _grid_cells(p: Tensor):
    """Bucket points into cells; return the sorting order, per-cell starts and counts, neighbour cell pairs and
    the cell size."""
    n = int(p.shape[0])
    p64 = p.to(torch.float64)
    lo = p64.min(dim=0).values
    extent = (p64.max(dim=0).values - lo).clamp_min(0)
    longest = float(extent.max())
    if longest == 0:  # all points coincide
        longest = 1.0
    # Start from the spacing of n points filling the box's non-degenerate axes (planes and lines included),
    # then halve while points on thinner sets (surfaces, clusters) make too many candidate pairs.
    # The 1-99% quantile box ignores a few far outliers.
    q_lo, q_hi = quantile_box(p64, 0.01, max_points=100_000)
    robust = (q_hi - q_lo).to(p64.device)
    spread = robust[robust > 1e-6 * longest]
    if len(spread) == 0:
        spread = extent[extent > 1e-6 * longest]
    cell = 2.0 * (float(torch.prod(spread)) / n) ** (1 / max(len(spread), 1))
    cell = max(cell, 1e-6 * longest)  # keeps cell keys (about (longest / cell)^3) inside int64
    offsets = torch.tensor([(i, j, l) for i in (-1, 0, 1) for j in (-1, 0, 1) for l in (-1, 0, 1)])
    previous = None
    for _ in range(12):
        coords = torch.floor((p64 - lo) / cell).to(torch.int64) + 1  # +1 keeps neighbour coords >= 0
        dims = coords.max(dim=0).values + 2
        key = (coords[:, 0] * dims[1] + coords[:, 1]) * dims[2] + coords[:, 2]
        key_sorted, order = torch.sort(key, stable=True)
        cells, counts = torch.unique_consecutive(key_sorted, return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        cell_coords = coords[order][starts]
        pairs_a, pairs_b = [], []
        for off in offsets:
            nb = cell_coords + off
            nb_key = (nb[:, 0] * dims[1] + nb[:, 1]) * dims[2] + nb[:, 2]
            pos = torch.searchsorted(cells, nb_key).clamp_max(len(cells) - 1)
            found = cells[pos] == nb_key
            pairs_a.append(torch.nonzero(found)[:, 0])
            pairs_b.append(pos[found])
        pairs_a, pairs_b = torch.cat(pairs_a), torch.cat(pairs_b)
        total = int((counts[pairs_a] * counts[pairs_b]).sum())
        if previous is not None and total > previous[0] / 2:
            # Halving no longer thins the pairs (coincident points): keep the larger cells, which miss fewer
            # neighbours.
            _, order, starts, counts, pairs_a, pairs_b, cell = previous
            break
        if total <= 400 * n or longest / cell > 1e5:
            break
        previous = (total, order, starts, counts, pairs_a, pairs_b, cell)
        cell /= 2
    # Group cell pairs by query cell so a query's candidates tend to land in one chunk.
    perm = torch.argsort(pairs_a, stable=True)
    return order, starts, counts, pairs_a[perm], pairs_b[perm], cell


def _split_blocks(
    a_start: Tensor, a_count: Tensor, b_start: Tensor, b_count: Tensor, max_pairs: int
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """Split the query rows of cell pairs with more than ``max_pairs`` point pairs (dense clusters) into blocks
    of at most ``max_pairs`` pairs, so no chunk exceeds the memory bound."""
    big = a_count * b_count > max_pairs
    if not big.any():
        return a_start, a_count, b_start, b_count
    rows = torch.where(big, (max_pairs // b_count).clamp_min(1), a_count)
    blocks = (a_count + rows - 1) // rows
    rep = torch.repeat_interleave(torch.arange(len(blocks)), blocks)
    j = torch.arange(int(blocks.sum())) - (torch.cumsum(blocks, 0) - blocks)[rep]
    first = j * rows[rep]
    return a_start[rep] + first, torch.minimum(rows[rep], a_count[rep] - first), b_start[rep], b_count[rep]


def _merge_pairs(
    ps: Tensor, best: Tensor, a_start: Tensor, a_count: Tensor, b_start: Tensor, b_count: Tensor, k: int
) -> Tensor:
    """Fold all point pairs of the blocks (rows ``a_start + [0, a_count)`` against ``b_start + [0, b_count)``
    of the sorted points ``ps``) into the running (N, k) best squared distances."""
    n = best.shape[0]
    sizes = a_count * b_count
    total = int(sizes.sum())
    pair = torch.repeat_interleave(torch.arange(len(sizes)), sizes)
    local = torch.arange(total) - (torch.cumsum(sizes, 0) - sizes)[pair]
    cb = b_count[pair]
    qi = a_start[pair] + torch.div(local, cb, rounding_mode="floor")
    ri = b_start[pair] + local % cb
    keep = qi != ri
    qi, ri = qi[keep], ri[keep]
    d2 = ((ps[qi] - ps[ri]) ** 2).sum(dim=1)
    touched = torch.nonzero(torch.bincount(qi, minlength=n))[:, 0]
    qi = torch.cat([qi, touched.repeat_interleave(k)])
    d2 = torch.cat([d2, best[touched].reshape(-1)])
    best = best.clone()
    best[touched] = _smallest_per_group(qi, d2, n, k)[touched]
    return best


def _smallest_per_group(group: Tensor, values: Tensor, n_groups: int, k: int) -> Tensor:
    """(n_groups, k) the k smallest ``values`` of each group, ascending, ``inf`` where a group has fewer.

    k passes of a scatter-min (linear time, no sort); each pass removes exactly one entry per group, so equal
    values (coincident neighbours) are counted separately.
    """
    out = torch.full((n_groups, k), math.inf, dtype=values.dtype)
    positions = torch.arange(len(values))
    alive = values.clone()
    for j in range(k):
        low = torch.full((n_groups,), math.inf, dtype=values.dtype).scatter_reduce(0, group, alive, "amin")
        out[:, j] = low
        hit = (alive == low[group]) & torch.isfinite(alive)
        first = torch.full((n_groups,), len(values), dtype=torch.int64)
        first = first.scatter_reduce(0, group[hit], positions[hit], "amin")
        chosen = first[first < len(values)]
        alive[chosen] = math.inf
    return out


def nn_spacing(points: Tensor) -> Tensor:
    """(N,) 3DGS-style local spacing: ``sqrt`` of the mean squared distance to the 3 nearest other points
    (fewer when N <= 3; ``nan`` for a single point). Computed on the CPU in ``points``' dtype."""
    d = knn_distances(points, 3)
    finite = torch.isfinite(d)
    d2 = torch.where(finite, d * d, torch.zeros_like(d))
    return (d2.sum(dim=1) / finite.sum(dim=1)).sqrt()


# ---------------------------------------------------------------------------------------------- init
def reset_scales(means: Tensor, roi: ROI, config: InitConfig) -> Tensor:
    """(N, 3) log-scales of the reset Gaussians (isotropic; see :class:`InitConfig`), means' dtype/device.

    Scales are clamped below at ``1e-6 * roi.radius_scale`` so coincident points keep finite log-scales.
    """
    n = int(means.shape[0])
    floor = 1e-6 * roi.radius_scale
    if config.scale_mode == "absolute":
        value = torch.full((n,), float(config.scale), dtype=torch.float64)
    elif config.scale_mode == "roi":
        value = torch.full((n,), float(config.scale) * roi.radius_scale, dtype=torch.float64)
    else:
        if n < 2:
            logger.warning("only %d Gaussian in the ROI; using the ROI size for its scale", n)
            spacing = torch.full((n,), roi.radius_scale, dtype=torch.float64)
        else:
            spacing = nn_spacing(means).to(torch.float64)
        if config.scale_mode == "spacing":
            spacing = torch.full_like(spacing, float(spacing.mean()) if n else 0.0)
        value = float(config.scale) * spacing
    log_scale = torch.log(value.clamp_min(floor))
    return log_scale[:, None].expand(n, 3).to(device=means.device, dtype=means.dtype).contiguous()


def reset_gaussians(gaussians: Gaussians, roi: ROI, config: InitConfig, generator: torch.Generator) -> Gaussians:
    """The paper's reset: same centres and extras; random colours (uniform RGB -> SH DC, higher SH zero),
    identity rotations, opacity logit(0.1), isotropic log-scales from :func:`reset_scales`."""
    n, device, dtype = len(gaussians), gaussians.device, gaussians.dtype
    rgb = torch.rand(n, 3, generator=generator, dtype=dtype, device=generator.device).to(device)
    return Gaussians(
        means=gaussians.means.detach().clone(),
        log_scales=reset_scales(gaussians.means.detach(), roi, config),
        quats=identity_quats(n, device=device, dtype=dtype),
        opacity_logits=torch.full((n,), LOGIT_0_1, device=device, dtype=dtype),
        sh_dc=rgb_to_sh_dc(rgb),
        sh_rest=torch.zeros_like(gaussians.sh_rest),
        extras={k: v.copy() for k, v in gaussians.extras.items()},
    )


def initialize_edit(split: RoiSplit, config: InitConfig, generator: torch.Generator) -> EditInit:
    """GaussEdit's initialization: FPS of G_in, reset, and G_all = G_n ⊕ G_e (see the module docstring).

    Args:
        split: the scene split by the ROI.
        config: the initialization settings (validated here).
        generator: the only source of randomness (FPS start, colours).

    Raises:
        ConfigError: for an invalid config.
    """
    validate_init_config(config)
    inside_rows = split.inside_indices
    if not config.enabled:
        edited = split.inside.copy()
        source = inside_rows
        logger.info("initialization disabled: editing the %d Gaussians of the ROI as they are", len(edited))
    else:
        picks = farthest_point_sample(split.inside.means, int(config.num_points), generator=generator)
        edited = reset_gaussians(split.inside.subset(picks), split.roi, config, generator)
        source = inside_rows[picks.to(inside_rows.device)]
        scale = float(edited.log_scales.exp().mean()) if len(edited) else float("nan")
        logger.info(
            "initialization: %d of %d Gaussians in the ROI kept by FPS and reset (mean scale %.4g, mode %s)",
            len(edited), split.n_inside, scale, config.scale_mode,
        )  # fmt: skip
    combined = Gaussians.concat([split.outside, edited])
    return EditInit(edited, split.outside, combined, len(edited), source)
