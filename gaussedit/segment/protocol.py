"""The segmenter protocol (entry-point group ``gaussedit.segmenters``): a rendered view and where the user pointed
on it -> a 2D mask of the object pointed at.

Pixel coordinates are those of the view's PNG (what ``gaussedit render`` writes): x to the right, y down, origin at
the image's top-left corner; pixel column i, row j covers [i, i + 1) x [j, j + 1), so its centre is
(i + 0.5, j + 0.5). A click at (x, y) lands on pixel (floor(x), floor(y)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import torch
from torch import Tensor

from gaussedit.errors import ConfigError


@dataclass(frozen=True)
class SegmentPrompt:
    """Positive and negative points and/or a box on one view, in pixels (module docstring).

    Attributes:
        points: (P, 2) float32 (x, y) pixel coordinates; P may be 0 when a box is given.
        labels: (P,) bool: True for a point on the object (positive), False for one off it (negative).
        box: (4,) float32 (x0, y0, x1, y1) with x0 < x1 and y0 < y1, or None: the object lies inside it.
    """

    points: Tensor
    labels: Tensor
    box: Tensor | None = None

    def __post_init__(self) -> None:
        points = torch.as_tensor(self.points, dtype=torch.float32).reshape(-1, 2)
        labels = torch.as_tensor(self.labels, dtype=torch.bool).reshape(-1)
        if len(points) != len(labels):
            raise ConfigError(f"a prompt has {len(points)} points and {len(labels)} labels; give one label each")
        if not all(math.isfinite(v) for v in points.flatten().tolist()):
            raise ConfigError("prompt points must be finite pixel coordinates")
        box = None if self.box is None else torch.as_tensor(self.box, dtype=torch.float32).reshape(-1)
        if box is not None:
            if len(box) != 4 or not all(math.isfinite(v) for v in box.tolist()):
                raise ConfigError("a prompt box is X0,Y0,X1,Y1: four finite pixel coordinates")
            if not (box[0] < box[2] and box[1] < box[3]):
                raise ConfigError(f"the box {tuple(round(v, 2) for v in box.tolist())} is empty; expected X0 < X1 and "
                                  "Y0 < Y1 (pixels, y down)")  # fmt: skip
        if box is None and not bool(labels.any()):
            raise ConfigError("a prompt needs a positive point (X,Y or X,Y,+) or a box to say what to select")
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "box", box)

    @property
    def positives(self) -> Tensor:
        """(P+, 2) float32: the positive points."""
        return self.points[self.labels]

    @property
    def negatives(self) -> Tensor:
        """(P-, 2) float32: the negative points."""
        return self.points[~self.labels]

    def check_inside(self, width: int, height: int, what: str = "the view") -> None:
        """Raise when a point or the box lies outside a ``width`` x ``height`` image.

        Raises:
            ConfigError: naming the point and the image's range.
        """
        for (x, y), label in zip(self.points.tolist(), self.labels.tolist()):
            if not (0.0 <= x < width and 0.0 <= y < height):
                raise ConfigError(f"the click {x:g},{y:g},{'+' if label else '-'} is outside {what} ({width}x{height}: "
                                  f"x in [0, {width}), y in [0, {height}), pixels from the top-left corner)")  # fmt: skip
        if self.box is not None:
            x0, y0, x1, y1 = self.box.tolist()
            if x0 < 0 or y0 < 0 or x1 > width or y1 > height:
                raise ConfigError(f"the box {x0:g},{y0:g},{x1:g},{y1:g} reaches outside {what} ({width}x{height}: "
                                  f"x in [0, {width}], y in [0, {height}])")  # fmt: skip


@runtime_checkable
class Segmenter(Protocol):
    """Turns one view and a :class:`SegmentPrompt` into a mask of the object pointed at (``gaussedit.segmenters``).

    Attributes:
        name: for reports and logs ("region-grow", "sam-onnx:vit-b").
        fingerprint: identifies the segmenter's weights and settings (a selection's metadata records it).
    """

    name: str
    fingerprint: str

    def segment(self, image: Tensor, prompt: SegmentPrompt, *, depth: Tensor | None = None,
                alpha: Tensor | None = None) -> Tensor:  # fmt: skip
        """The object's mask on this view, no gradient.

        Args:
            image: (H, W, 3) float32 in [0, 1], the view as rendered (on its background).
            prompt: points and/or a box inside the image.
            depth: (H, W) float32 expected depth along the camera's z (scene units), or None; may be used.
            alpha: (H, W) float32 in [0, 1], the rendered opacity (0 on the background), or None; may be used.

        Returns:
            (H, W) float32 in [0, 1]: 1 on the object, 0 elsewhere (soft values allowed).
        """
        ...


__all__ = ["SegmentPrompt", "Segmenter"]
