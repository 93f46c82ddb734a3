"""The editor's edits as layers over the scene it opened (issue 26), without any web code.

Each finished run adds its ``layer.safetensors`` (:mod:`gaussedit.scene.layer`) to the stack, shown. The scene the
editor shows, saves and runs the next edit on is the base with the shown layers applied in stack order. Layers
made one on top of the other chain exactly (each is applied to the scene it was made on); once one is hidden,
removed or moved, the ones after it are rebased (their removed rows found by their values,
:meth:`~gaussedit.scene.layer.EditLayer.apply`), so hiding an edit keeps the later edits' Gaussians bit for bit.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from gaussedit.errors import GaussEditError
from gaussedit.scene.gaussians import Gaussians

logger = logging.getLogger(__name__)


@dataclass
class UiLayer:
    """One edit in the stack.

    Attributes:
        name: what the page shows (``"run-0001: a red sphere"``).
        path: its layer file (in the run's folder).
        layer: the loaded :class:`~gaussedit.scene.layer.EditLayer`.
        visible: whether the composed scene has it.
    """

    name: str
    path: Path
    layer: object
    visible: bool = True


@dataclass
class LayerStack:
    """The base scene and its edits, in order (module docstring)."""

    base: Gaussians
    layers: list[UiLayer] = field(default_factory=list)
    _composed: Gaussians | None = field(default=None, repr=False)

    def add(self, name: str, path: Path) -> UiLayer:
        """Put the layer file ``path`` on top, shown.

        Raises:
            GaussEditError: the file is not a readable layer (one line).
        """
        from gaussedit.io.layer_file import load_layer

        entry = UiLayer(name, Path(path), load_layer(path))
        self.layers.append(entry)
        self._composed = None
        return entry

    @property
    def any_visible(self) -> bool:
        return any(entry.visible for entry in self.layers)

    def composed(self) -> Gaussians:
        """The base with the shown layers applied in order (cached until the stack changes)."""
        if self._composed is None:
            scene = self.base
            for entry in self.layers:
                if entry.visible:
                    scene = entry.layer.apply(scene, rebase=True, label=entry.name)
            self._composed = scene
        return self._composed

    def _entry(self, index: int) -> UiLayer:
        if not 0 <= index < len(self.layers):
            raise GaussEditError("no layer is chosen; a finished run adds one" if not self.layers else
                                 f"layer {index + 1} does not exist; there are {len(self.layers)}")  # fmt: skip
        return self.layers[index]

    def toggle(self, index: int) -> str:
        """Hide a shown layer or show a hidden one; what was done."""
        entry = self._entry(index)
        entry.visible = not entry.visible
        self._composed = None
        return f"{'showing' if entry.visible else 'hid'} {entry.name}"

    def move(self, index: int, delta: int) -> str:
        """Move a layer ``delta`` places (negative: earlier, applied before the others)."""
        entry = self._entry(index)
        target = index + delta
        if not 0 <= target < len(self.layers):
            raise GaussEditError(f"{entry.name} is already {'first' if delta < 0 else 'last'}")
        self.layers.insert(target, self.layers.pop(index))
        self._composed = None
        return f"moved {entry.name} to place {target + 1}"

    def remove(self, index: int) -> str:
        """Take a layer out of the stack (its run folder keeps the file)."""
        entry = self._entry(index)
        del self.layers[index]
        self._composed = None
        return f"removed {entry.name} (its file stays in its run folder)"

    def labels(self) -> list[str]:
        """One line per layer, in order: ``"1. run-0001: a red sphere"`` and ``(hidden)``."""
        return [f"{i + 1}. {e.name}{'' if e.visible else ' (hidden)'}" for i, e in enumerate(self.layers)]

    def text(self) -> str:
        """The stack for the page (markdown)."""
        if not self.layers:
            return "no layers yet: each finished run adds its edit here"
        shown = sum(e.visible for e in self.layers)
        return f"base scene ({len(self.base)} Gaussians), then {shown} of {len(self.layers)} layers: " + "; ".join(
            self.labels()) + f"; shown scene {len(self.composed())} Gaussians"  # fmt: skip


__all__ = ["LayerStack", "UiLayer"]
