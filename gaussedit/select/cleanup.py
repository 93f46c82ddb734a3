"""Finishing a lifted selection in 3D: hidden Gaussians take their neighbours' label, floaters are dropped.

Masks decide only the Gaussians the views show (:meth:`~gaussedit.render.mask_lifting.MaskWeights.seen`). The bottom
of a pot on a table, the far side of a cube that no view faces or the inside of an object are never seen, yet belong
to the object. :func:`complete_hidden` gives each of them the label of the nearest seen Gaussian along the scene: a
multi-source shortest-path search (``scipy.sparse.csgraph.dijkstra``) over the k-nearest-neighbour graph
(``scipy.spatial.cKDTree``) from every seen Gaussian, each hidden one taking the label of the seen one it is reached
from first. A step into Gaussian i costs the Mahalanobis distance under i's own covariance (its anisotropy capped at
:data:`MAX_ANISOTROPY`), times ``1 + COLOUR_WEIGHT · |Δrgb|`` (a step into another colour costs more), so a flat
splat is reached far sooner through the neighbours in its own plane than through those the same distance above or
below it. A hidden layer thus takes the label of the surface it continues (the table under the pot from the visible
table, the pot's bottom from its sides) even where another layer lies as close as the neighbours within it. Hidden
Gaussians no seen one reaches stay unselected. What is hidden inside an object is completed with it: clicking a pot
also takes the splats buried under its soil's surface (the soil's visible surface stays out);
``complete_hidden=False`` (``gaussedit select --no-complete``) keeps to what the views show.

:func:`drop_floaters` keeps the selected Gaussians whose 3D piece holds at least ``min_share`` of the selection:
stray splats that a mask's edge or a view's background picked up away from the object go. Two selected Gaussians
touch (are in one piece) when, among each other's k nearest, their centres lie within the sum of their 3σ radii
(three times their longest axes) or within four times the selection's median nearest-neighbour distance.
"""

from __future__ import annotations

import logging

import numpy as np
import torch
from torch import Tensor

from gaussedit.scene.gaussians import Gaussians, sh_dc_to_rgb

logger = logging.getLogger(__name__)

DEFAULT_NEIGHBOURS = 16
"""k of the k-nearest-neighbour graph both steps use."""

MAX_ANISOTROPY = 100.0
"""A Gaussian's shortest axis counts as at least its longest over this, in the Mahalanobis step costs."""

COLOUR_WEIGHT = 8.0
"""A step between Gaussians of different colours costs ``1 + COLOUR_WEIGHT · |Δrgb|`` times more."""

DEFAULT_FLOATER_SHARE = 0.02
"""Components holding less than this share of the selection are floaters."""


def complete_hidden(gaussians: Gaussians, selected: Tensor, decided: Tensor, *,
                    neighbours: int = DEFAULT_NEIGHBOURS) -> Tensor:  # fmt: skip
    """(N,) bool: ``selected`` on the ``decided`` rows; on the rest, the label of the decided row each is reached
    from first (module docstring).

    Args:
        gaussians: the N Gaussians (centres, scales and rotations are used).
        selected: (N,) bool, meaningful where ``decided``.
        decided: (N,) bool, the rows the masks decided (seen by the views).
        neighbours: k of the neighbour graph (>= 1).
    """
    sel = selected.detach().to("cpu", torch.bool).numpy().copy()
    done = decided.detach().to("cpu", torch.bool).numpy().copy()
    sel &= done
    hidden = np.flatnonzero(~done)
    if len(hidden) == 0 or not done.any():
        return torch.from_numpy(sel)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra
    from scipy.spatial import cKDTree

    points = gaussians.means.detach().to("cpu", torch.float64).numpy()
    k = min(neighbours + 1, len(points))
    _, index = cKDTree(points).query(points[hidden], k=k)
    index = index.reshape(len(hidden), k)
    cost = _mahalanobis(gaussians, hidden, index, points) + 1e-9  # a step from a neighbour into the hidden row
    rgb = sh_dc_to_rgb(gaussians.sh_dc.detach()).clamp(0, 1).to("cpu", torch.float64).numpy()
    cost *= 1.0 + COLOUR_WEIGHT * np.linalg.norm(rgb[index] - rgb[hidden][:, None, :], axis=-1)
    into = np.repeat(hidden, k).reshape(len(hidden), k)
    keep = index != into
    graph = coo_matrix((cost[keep], (index[keep], into[keep])), shape=(len(points), len(points))).tocsr()
    sources = np.flatnonzero(done)
    _, _, reached_from = dijkstra(graph, directed=True, indices=sources, return_predecessors=True, min_only=True)
    reached = reached_from[hidden] >= 0
    sel[hidden[reached]] = sel[reached_from[hidden[reached]]]
    logger.debug("completed %d hidden Gaussians (%d left unreached)", int(reached.sum()), int((~reached).sum()))
    return torch.from_numpy(sel)


def _mahalanobis(gaussians: Gaussians, rows: np.ndarray, index: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(R, k): the distance from each of ``rows`` to its neighbours ``index`` in the row's own axes and scales."""
    from gaussedit.render.projection import quat_to_rotmat

    g = gaussians.detach()
    picked = torch.from_numpy(rows)
    rot = quat_to_rotmat(g.quats[picked].to("cpu", torch.float64)).numpy()  # (R, 3, 3), columns: the axes
    scales = g.scales[picked].to("cpu", torch.float64).numpy()
    scales = np.maximum(scales, scales.max(axis=1, keepdims=True) / MAX_ANISOTROPY + 1e-30)
    offsets = points[index] - points[rows][:, None, :]  # (R, k, 3)
    local = np.einsum("rkc,rca->rka", offsets, rot) / scales[:, None, :]
    return np.linalg.norm(local, axis=-1)


def drop_floaters(gaussians: Gaussians, selected: Tensor, *, min_share: float = DEFAULT_FLOATER_SHARE,
                  neighbours: int = DEFAULT_NEIGHBOURS) -> Tensor:  # fmt: skip
    """(N,) bool: ``selected`` without its 3D pieces of less than ``min_share`` of it (module docstring)."""
    sel = selected.detach().to("cpu", torch.bool).numpy().copy()
    rows = np.flatnonzero(sel)
    if len(rows) < 2 or min_share <= 0:
        return torch.from_numpy(sel)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    g = gaussians.detach()
    points = g.means.to("cpu", torch.float64).numpy()[rows]
    reach = 3.0 * g.scales.to("cpu", torch.float64).numpy()[rows].max(axis=1)
    k = min(neighbours + 1, len(points))
    distance, index = cKDTree(points).query(points, k=k)
    spacing = 4.0 * float(np.median(distance[:, 1]))
    near = (distance <= np.maximum(reach[:, None] + reach[index], spacing)) & (index != np.arange(len(points))[:, None])
    source = np.repeat(np.arange(len(points)), k).reshape(len(points), k)[near]
    graph = coo_matrix((np.ones(len(source), np.int8), (source, index[near])), shape=(len(points), len(points)))
    _, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    keep = sizes[labels] >= min_share * len(points)
    sel[rows[~keep]] = False
    if (~keep).any():
        logger.info("dropped %d floating Gaussians in %d small pieces", int((~keep).sum()),
                    int((sizes < min_share * len(points)).sum()))  # fmt: skip
    return torch.from_numpy(sel)


__all__ = ["DEFAULT_FLOATER_SHARE", "DEFAULT_NEIGHBOURS", "complete_hidden", "drop_floaters"]
