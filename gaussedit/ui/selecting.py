"""Selecting by clicking in the editor (issue 25), without any web code: what a click on the 3D view does.

A click at ``screen_pos`` (viser's OpenCV image coordinates in [0, 1]: (0, 0) the top-left corner, (1, 1) the
bottom-right) on a browser's camera becomes a click at pixel ``(u W, v H)`` of that camera rendered at
``size`` pixels on its longest side (:func:`~gaussedit.ui.server_view.view_cameras`). The segmenter masks the
object there, and :func:`~gaussedit.select.lifting.select_from_prompt` carries it to ``carry_views`` orbit views
around the scene (``gaussedit render``'s orbit at the same size: elevation 20°, horizontal field of view 50°,
1.1 times the robust extent away, about the scene's up axis) and lifts the masks, as ``gaussedit select --click``
does with the clicked view as view 0.

Each step (a click that adds or removes a region, the ROI box added or intersected, clear) pushes the new
selection on a stack: :meth:`SelectionTool.undo` pops it. The top of the stack is the selection; it is saved as a
selection file (``gaussedit.io.selection_file``) and given to a run as ``--roi select:FILE``.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from gaussedit.errors import GaussEditError
from gaussedit.scene.gaussians import Gaussians
from gaussedit.ui.server_view import BrowserCamera, view_cameras

logger = logging.getLogger(__name__)

SELECT_SIZE = 384
"""Pixels on the longest side of the views a click is segmented and lifted on."""

CARRY_VIEWS = 4
"""Orbit views the clicked object is carried to and lifted from, besides the clicked view."""

HIGHLIGHT_RGB = (1.0, 0.55, 0.0)
HIGHLIGHT_SHARE = 0.6
"""Selected Gaussians are drawn with their colour mixed this far towards orange."""


@dataclass(frozen=True)
class SelectionStep:
    """One entry of the stack: the (N,) bool selection after the step and what the step was."""

    mask: Tensor
    what: str


@dataclass(frozen=True)
class SelectionInfo:
    """What the page shows about the selection."""

    count: int
    total: int
    steps: int
    last: str

    @property
    def text(self) -> str:
        """``"1234 of 4036 Gaussians (2 steps; last: click +)"``, or ``"none"``."""
        if self.steps == 0:
            return "none: tick Click selects and click on the object"
        noun = "step" if self.steps == 1 else "steps"
        return f"{self.count} of {self.total} Gaussians ({self.steps} {noun}; last: {self.last})"


@dataclass
class SelectionTool:
    """The editor's selection of ``scene``'s Gaussians (module docstring). Thread-safe.

    Attributes:
        scene: the input scene.
        renderer: a gaussedit renderer (``cpu`` where installed).
        segmenter: a ``gaussedit.segmenters`` component.
        up_axis: the scene's up axis (the orbit the click is carried to).
        size, carry_views: :data:`SELECT_SIZE`, :data:`CARRY_VIEWS`.
    """

    scene: Gaussians
    renderer: Any
    segmenter: Any
    up_axis: str = "+z"
    size: int = SELECT_SIZE
    carry_views: int = CARRY_VIEWS
    _stack: list[SelectionStep] = field(default_factory=list, repr=False)
    _lock: threading.RLock = field(default_factory=threading.RLock, repr=False)

    def for_scene(self, scene: Gaussians) -> SelectionTool:
        """A tool with this one's renderer, segmenter and settings on another scene, nothing selected."""
        return SelectionTool(scene, self.renderer, self.segmenter, up_axis=self.up_axis, size=self.size,
                             carry_views=self.carry_views)  # fmt: skip

    @property
    def mask(self) -> Tensor | None:
        """(N,) bool, the current selection; None before the first step."""
        with self._lock:
            return self._stack[-1].mask if self._stack else None

    def info(self) -> SelectionInfo:
        with self._lock:
            top = self._stack[-1] if self._stack else None
            count = 0 if top is None else int(top.mask.sum())
            return SelectionInfo(count, len(self.scene), len(self._stack), "" if top is None else top.what)

    def cameras(self, camera: BrowserCamera):
        """The clicked view (first) and the orbit views, all at the clicked view's size (:data:`SELECT_SIZE` on its
        longest side)."""
        from gaussedit.cameras.camera import Cameras
        from gaussedit.cameras.orbit import orbit_views
        from gaussedit.scene.stats import robust_bounds

        clicked = view_cameras(camera, self.size / max(camera.width, camera.height))
        center, extent = robust_bounds(self.scene)
        orbit = orbit_views(self.carry_views, center=center.float(), radius=float(extent.norm()) * 1.1,
                            elevation_deg=20.0, fov_deg=50.0, width=clicked.width, height=clicked.height,
                            up_axis=self.up_axis)  # fmt: skip
        return Cameras.cat([clicked, orbit.to(clicked.viewmats.device, clicked.viewmats.dtype)])

    def click(self, camera: BrowserCamera, screen_pos: tuple[float, float], *, remove: bool = False) -> SelectionInfo:
        """Segment the object under ``screen_pos`` on ``camera``'s view, lift it, and add it to the selection (or
        take it away, ``remove``).

        Raises:
            GaussEditError: the click is outside the view, on the background, or selects nothing there; one line.
        """
        from gaussedit.segment.protocol import SegmentPrompt
        from gaussedit.select.lifting import select_from_prompt

        u, v = (float(c) for c in screen_pos)
        if not (0.0 <= u < 1.0 and 0.0 <= v < 1.0):
            raise GaussEditError(f"the click at ({u:.3f}, {v:.3f}) is outside the view; click inside it")
        cameras = self.cameras(camera)
        x, y = u * cameras.width, v * cameras.height
        prompt = SegmentPrompt(torch.tensor([[x, y]]), torch.tensor([True]))
        with self._lock:
            region = select_from_prompt(self.renderer, self.segmenter, self.scene, cameras, 0, prompt).mask
            current = self.mask
            if current is None:
                current = torch.zeros(len(self.scene), dtype=torch.bool)
            new = current & ~region if remove else current | region
            what = f"click {'-' if remove else '+'} ({int(region.sum())} Gaussians)"
            logger.info("selection %s: %d selected", what, int(new.sum()))
            return self._push(new, what)

    def add_roi(self, inside: Tensor, label: str) -> SelectionInfo:
        """Add the Gaussians ``inside`` (N,) bool (the ROI box's) to the selection."""
        with self._lock:
            current = self.mask
            new = inside.clone() if current is None else current | inside
            return self._push(new, f"+ {label}")

    def intersect_roi(self, inside: Tensor, label: str) -> SelectionInfo:
        """Keep only the selected Gaussians ``inside`` (N,) bool (the ROI box's).

        Raises:
            GaussEditError: nothing is selected yet.
        """
        with self._lock:
            if self.mask is None:
                raise GaussEditError("nothing is selected yet; click on an object first")
            return self._push(self.mask & inside, f"∩ {label}")

    def clear(self) -> SelectionInfo:
        """An empty selection (a step: Undo brings the last one back)."""
        with self._lock:
            return self._push(torch.zeros(len(self.scene), dtype=torch.bool), "clear")

    def undo(self) -> SelectionInfo:
        """Take back the last step.

        Raises:
            GaussEditError: there is no step to take back.
        """
        with self._lock:
            if not self._stack:
                raise GaussEditError("nothing to undo")
            self._stack.pop()
            return self.info()

    def selection(self):
        """The current selection as a :class:`~gaussedit.scene.selection.Selection` of the scene.

        Raises:
            GaussEditError: nothing is selected.
        """
        from gaussedit.scene.selection import Selection

        with self._lock:
            mask = self.mask
            if mask is None or not bool(mask.any()):
                raise GaussEditError("the selection is empty; click on an object first")
            steps = " | ".join(step.what for step in self._stack)
            return Selection.from_mask(mask, self.scene, description=f"gaussedit ui ({self.segmenter.name}): {steps}")

    def highlight(self, rgb: Tensor) -> Tensor:
        """(N, 3) colours with the selected Gaussians' mixed towards orange (:data:`HIGHLIGHT_SHARE`); ``rgb``
        (N, 3) float in [0, 1] is not modified."""
        mask = self.mask
        if mask is None or not bool(mask.any()):
            return rgb
        out = rgb.clone()
        tint = torch.tensor(HIGHLIGHT_RGB, dtype=rgb.dtype)
        out[mask] = (1 - HIGHLIGHT_SHARE) * rgb[mask] + HIGHLIGHT_SHARE * tint
        return out

    def _push(self, mask: Tensor, what: str) -> SelectionInfo:
        self._stack.append(SelectionStep(mask.detach().to("cpu").bool(), what))
        return self.info()


__all__ = ["CARRY_VIEWS", "SELECT_SIZE", "SelectionInfo", "SelectionStep", "SelectionTool"]
