"""``region-grow``: a deterministic colour-and-depth region grower, the built-in segmenter (no weights).

From each positive point it grows the 4-connected region of pixels reachable through small steps:

1. Colours are compared in CIELAB (``skimage.color.rgb2lab``; ΔE is the Euclidean distance, CIE 1976). The
   clicked colour is the median over the opaque pixels of a (2r + 1)² window around the click (r =
   ``seed_radius``).
2. Two neighbouring pixels are joined when both are opaque (alpha >= ``min_alpha``; the background never is),
   their ΔE is at most ``step_tolerance``, and, with a depth, their depths differ by at most ``depth_step``
   times the nearer one (a depth edge separates an object from what is behind it even in the same colour).
3. A pixel takes part only when its ΔE from the clicked colour is at most ``colour_tolerance`` (a slow gradient
   cannot carry the region into another colour) and it lies inside the box, when one is given.
4. The region is the connected component (``scipy.sparse.csgraph``) of the click. With a box and no positive
   point, the box's centre pixel is the click.
5. Negative points grow regions the same way. Where one meets a positive region, the positive region is split by
   a marker watershed (``skimage.segmentation.watershed`` on the Lab and depth gradient, the positive points
   against the negative ones) and keeps the positive side.
6. The region's edge: a pixel next to it (inside the box, not a negative point's region) whose colour lies nearer
   the region's neighbouring pixels than the outside's (a splat's edge blended with the background, more than half
   covered) joins it, once, unless it lies across a depth edge (off the region's depth by more than a step and
   nearer the outside's).
7. Holes of at most ``hole_area`` pixels inside the region (specks between splats) are filled.

Same inputs, same mask: nothing is random.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict, dataclass

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.registry import BuildContext, ComponentSpec
from gaussedit.segment.protocol import SegmentPrompt

logger = logging.getLogger(__name__)


@dataclass
class RegionGrowConfig:
    """Parameters of ``region-grow`` (the module docstring says how each is used).

    Attributes:
        colour_tolerance: the largest ΔE (CIELAB) of a region pixel from the clicked colour (> 0).
        step_tolerance: the largest ΔE between two joined neighbouring pixels (> 0).
        depth_step: the largest depth jump between joined neighbours, as a share of the nearer depth (> 0).
        seed_radius: the clicked colour is the median over a (2r + 1)² window (>= 0).
        min_alpha: pixels less opaque than this are background (in [0, 1]).
        hole_area: holes of at most this many pixels inside a region are filled (>= 0; 0 fills none).
    """

    colour_tolerance: float = 30.0
    step_tolerance: float = 10.0
    depth_step: float = 0.05
    seed_radius: int = 2
    min_alpha: float = 0.5
    hole_area: int = 64

    def __post_init__(self) -> None:
        for key in ("colour_tolerance", "step_tolerance", "depth_step"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"region-grow {key} is {getattr(self, key)!r}; expected a positive number")
        if self.seed_radius < 0 or self.hole_area < 0:
            raise ConfigError("region-grow seed_radius and hole_area must be >= 0")
        if not 0.0 <= self.min_alpha <= 1.0:
            raise ConfigError(f"region-grow min_alpha is {self.min_alpha!r}; expected a value in [0, 1]")


class RegionGrowSegmenter:
    """The colour-and-depth region grower (module docstring); a :class:`~gaussedit.segment.protocol.Segmenter`."""

    def __init__(self, config: RegionGrowConfig | None = None) -> None:
        self.config = config if config is not None else RegionGrowConfig()
        self.name = "region-grow"
        settings = json.dumps(asdict(self.config), sort_keys=True)
        self.fingerprint = hashlib.sha256(f"region-grow/1:{settings}".encode()).hexdigest()[:16]

    def segment(self, image: Tensor, prompt: SegmentPrompt, *, depth: Tensor | None = None,
                alpha: Tensor | None = None) -> Tensor:  # fmt: skip
        """(H, W) float32 mask in {0, 1} of the regions grown from ``prompt`` (module docstring)."""
        from skimage.color import rgb2lab

        rgb = _as_array(image, "image", 3)
        h, w = rgb.shape[:2]
        prompt.check_inside(w, h)
        opaque = np.ones((h, w), bool) if alpha is None else _as_array(alpha, "alpha", None, (h, w)) >= self.config.min_alpha
        z = None if depth is None else _as_array(depth, "depth", None, (h, w)).astype(np.float64)
        lab = rgb2lab(np.clip(rgb, 0.0, 1.0).astype(np.float64))
        joins = self._joins(lab, z, opaque)
        inside = np.ones((h, w), bool)
        if prompt.box is not None:
            x0, y0, x1, y1 = prompt.box.tolist()
            inside[:] = False
            inside[int(np.floor(y0)) : int(np.ceil(y1)), int(np.floor(x0)) : int(np.ceil(x1))] = True
        positives = [tuple(p) for p in _pixels(prompt.positives)]
        if not positives:  # a box alone: its centre is the click
            x0, y0, x1, y1 = prompt.box.tolist()
            positives = [(min(int((x0 + x1) / 2), w - 1), min(int((y0 + y1) / 2), h - 1))]
        negatives = [tuple(p) for p in _pixels(prompt.negatives)]
        region = np.zeros((h, w), bool)
        for x, y in positives:
            region |= self._grow(lab, joins, opaque & inside, x, y)
        blocked = np.zeros((h, w), bool)
        for x, y in negatives:
            blocked |= self._grow(lab, joins, opaque, x, y)
        if negatives and (region & blocked).any():
            region = _split(lab, z, region | blocked, positives, negatives) & region
        region = _claim_edge(region, lab, z, opaque, inside & ~blocked, self.config.depth_step)
        region = _fill_holes(region, self.config.hole_area)
        return torch.from_numpy(region.astype(np.float32))

    def _joins(self, lab: np.ndarray, z: np.ndarray | None, opaque: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(right, down): (H, W-1) and (H-1, W) bool, whether each pixel joins its right and lower neighbour."""
        cfg = self.config
        out = []
        for a, b in ((np.s_[:, :-1], np.s_[:, 1:]), (np.s_[:-1, :], np.s_[1:, :])):
            ok = opaque[a] & opaque[b] & (np.linalg.norm(lab[a] - lab[b], axis=-1) <= cfg.step_tolerance)
            if z is not None:
                near = np.minimum(z[a], z[b])
                ok &= (near > 0) & (np.abs(z[a] - z[b]) <= cfg.depth_step * np.maximum(near, 1e-12))
            out.append(ok)
        return out[0], out[1]

    def _grow(self, lab: np.ndarray, joins: tuple[np.ndarray, np.ndarray], allowed: np.ndarray, x: int,
              y: int) -> np.ndarray:  # fmt: skip
        """(H, W) bool: the component of pixel (x, y) among the allowed pixels near its colour (empty when the
        click is on the background or outside the box)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        cfg = self.config
        h, w = allowed.shape
        if not allowed[y, x]:
            return np.zeros((h, w), bool)
        r = cfg.seed_radius
        window = np.s_[max(0, y - r) : y + r + 1, max(0, x - r) : x + r + 1]
        colours = lab[window][allowed[window]]
        reference = np.median(colours, axis=0)
        near = allowed & (np.linalg.norm(lab - reference, axis=-1) <= cfg.colour_tolerance)
        near[y, x] = True
        index = np.arange(h * w).reshape(h, w)
        right, down = joins
        right = right & near[:, :-1] & near[:, 1:]
        down = down & near[:-1, :] & near[1:, :]
        rows = np.concatenate([index[:, :-1][right], index[:-1, :][down]])
        cols = np.concatenate([index[:, 1:][right], index[1:, :][down]])
        graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(h * w, h * w))
        _, labels = connected_components(graph, directed=False)
        labels = labels.reshape(h, w)
        return (labels == labels[y, x]) & near


def _as_array(value: Tensor, what: str, channels: int | None, size: tuple[int, int] | None = None) -> np.ndarray:
    array = torch.as_tensor(value).detach().to("cpu", torch.float32).numpy()
    if channels is None and array.ndim == 3 and array.shape[-1] == 1:
        array = array[..., 0]
    shape_ok = array.ndim == 3 and array.shape[-1] == channels if channels else array.ndim == 2
    if not shape_ok or (size is not None and array.shape[:2] != size):
        expected = f"(H, W, {channels})" if channels else f"(H, W) = {size}"
        raise ConfigError(f"region-grow: {what} has shape {array.shape}; expected {expected}")
    if not np.isfinite(array).all():
        raise ConfigError(f"region-grow: {what} has non-finite values")
    return array


def _pixels(points: Tensor) -> np.ndarray:
    """(P, 2) int pixel (column, row) of each point (x, y): floor, as the module docstring of the protocol says."""
    return np.floor(points.numpy()).astype(np.int64).reshape(-1, 2)


def _split(lab: np.ndarray, z: np.ndarray | None, area: np.ndarray, positives, negatives) -> np.ndarray:
    """(H, W) bool: the part of ``area`` a marker watershed gives the positive points, against the negative ones."""
    from skimage.filters import sobel
    from skimage.segmentation import watershed

    gradient = sum(sobel(lab[..., c]) for c in range(3))
    if z is not None:
        scale = float(np.median(z[area])) if area.any() else 1.0
        gradient = gradient + 100.0 * sobel(z / max(scale, 1e-12))
    markers = np.zeros(area.shape, np.int32)
    for x, y in negatives:
        markers[y, x] = 2
    for x, y in positives:
        markers[y, x] = 1
    return watershed(gradient, markers, mask=area) == 1


def _claim_edge(region: np.ndarray, lab: np.ndarray, z: np.ndarray | None, opaque: np.ndarray,
                allowed: np.ndarray, depth_step: float) -> np.ndarray:  # fmt: skip
    """``region`` with the (allowed, not background) pixels of its outer ring that are nearer in colour (and depth,
    when given) to their 3 x 3 neighbours inside it than to those outside it."""
    if not region.any():
        return region
    from scipy import ndimage

    ring = ndimage.binary_dilation(region, structure=np.ones((3, 3), bool)) & ~region & opaque & allowed
    outside = ~(region | ring)

    def neighbour_mean(values: np.ndarray, where: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        count = ndimage.uniform_filter(where.astype(np.float64), size=3, mode="constant")
        total = np.stack([ndimage.uniform_filter(values[..., c] * where, size=3, mode="constant")
                          for c in range(values.shape[-1])], -1)  # fmt: skip
        return total / np.maximum(count, 1e-12)[..., None], count

    def distances(values: np.ndarray, out: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        inner, _ = neighbour_mean(values, region)
        outer, has_outer = neighbour_mean(values, out)
        to_inner = np.linalg.norm(values - inner, axis=-1)
        to_outer = np.where(has_outer > 0, np.linalg.norm(values - outer, axis=-1), np.inf)
        return to_inner, to_outer, inner

    to_inner, to_outer, _ = distances(lab, outside)  # the background's colour counts: an edge blends with it
    claimed = to_inner <= to_outer
    if z is not None:  # not across a depth edge: off the region's depth by more than a step, and nearer the outside's
        to_inner, to_outer, inner = distances(z[..., None], outside & opaque & (z > 0))
        claimed &= (to_inner <= depth_step * inner[..., 0]) | (to_inner <= to_outer)
    return region | (ring & claimed)


def _fill_holes(region: np.ndarray, hole_area: int) -> np.ndarray:
    """``region`` with its enclosed background components of at most ``hole_area`` pixels filled."""
    if hole_area <= 0 or not region.any():
        return region
    from scipy import ndimage

    holes, count = ndimage.label(~region)
    if count == 0:
        return region
    sizes = np.bincount(holes.ravel())
    border = np.unique(np.concatenate([holes[0], holes[-1], holes[:, 0], holes[:, -1]]))
    small = sizes <= hole_area
    small[0] = False
    small[border] = False
    return region | small[holes]


def _build(config: RegionGrowConfig, context: BuildContext) -> RegionGrowSegmenter:
    return RegionGrowSegmenter(config)


SPEC = ComponentSpec(
    kind="segmenter",
    description="deterministic colour-and-depth region grower from clicks or a box (no weights)",
    config=RegionGrowConfig,
    build=_build,
)

__all__ = ["SPEC", "RegionGrowConfig", "RegionGrowSegmenter"]
