"""The editor page's **Selection** folder: click on the scene to select an object (:mod:`gaussedit.ui.selecting`),
see it highlighted and counted, combine it with the ROI box, undo, save it, and run an edit on it.

Wired by :class:`gaussedit.ui.app.Editor`; the state and the work are :class:`~gaussedit.ui.state.UiSession`'s and
:class:`~gaussedit.ui.selecting.SelectionTool`'s, so this module only turns page events into their calls.
"""

from __future__ import annotations

import logging
from typing import Any

from gaussedit.ui.selecting import SelectionInfo
from gaussedit.ui.server_view import BrowserCamera
from gaussedit.ui.state import REGION_ROI, REGION_SELECTION

logger = logging.getLogger(__name__)

CLICK_MODES = ("adds", "removes")
"""What a plain click does; a shift-click does the other."""


class SelectionPanel:
    """The Selection folder of ``editor``'s page (module docstring)."""

    def __init__(self, editor: Any) -> None:
        self.editor = editor
        session = editor.session
        gui = editor.server.gui
        with gui.add_folder("Selection"):
            self.clicking = gui.add_checkbox(
                "Click selects", False,
                hint="a click on the scene selects the object there (shift-click: the other way); the camera still "
                     "orbits by dragging",
            )  # fmt: skip
            self.mode = gui.add_dropdown("Click", CLICK_MODES, initial_value=CLICK_MODES[0])
            self.count = gui.add_text("Selected", session.selecting.info().text, disabled=True, multiline=True)
            self.message = gui.add_markdown("")  # what the last click or button did, or why not
            self.add_box = gui.add_button("Add the ROI's Gaussians")
            self.keep_box = gui.add_button("Keep only inside the ROI")
            self.undo = gui.add_button("Undo")
            self.clear = gui.add_button("Clear")
            self.run_on_selection = gui.add_checkbox("Run edits the selection", False,
                                                     hint="Run edits the selected Gaussians instead of the ROI")  # fmt: skip
            self.save_name = gui.add_text("Save selection as", "workspace/selection.safetensors")
            self.save_button = gui.add_button("Save selection")
        self.clicking.on_update(lambda _: self._listen())
        self.add_box.on_click(lambda _: self._step(self._add_roi, "Add the ROI's Gaussians"))
        self.keep_box.on_click(lambda _: self._step(self._keep_roi, "Keep only inside the ROI"))
        self.undo.on_click(lambda _: self._step(session.selecting.undo, "Undo"))
        self.clear.on_click(lambda _: self._step(session.selecting.clear, "Clear"))
        self.save_button.on_click(lambda _: editor._action(self._save, self.message, "Save selection"))

    @property
    def region(self) -> str:
        """What Run edits (:data:`~gaussedit.ui.state.REGION_SELECTION` or :data:`~gaussedit.ui.state.REGION_ROI`)."""
        return REGION_SELECTION if self.run_on_selection.value else REGION_ROI

    # ------------------------------------------------------------------ clicks
    def _listen(self) -> None:
        scene = self.editor.server.scene
        scene.remove_click_callback()
        if not self.clicking.value:
            return
        scene.on_click()(lambda event: self._clicked(event, shift=False))
        scene.on_click(modifier="shift")(lambda event: self._clicked(event, shift=True))

    def _clicked(self, event: Any, *, shift: bool) -> None:
        remove = (self.mode.value == CLICK_MODES[1]) != shift
        camera = event.client.camera
        view = BrowserCamera(tuple(float(v) for v in camera.position), tuple(float(v) for v in camera.wxyz),
                             float(camera.fov), int(camera.image_width), int(camera.image_height))  # fmt: skip
        u, v = event.screen_pos
        logger.info("click at (%.3f, %.3f) on a %dx%d view (%s)", u, v, view.width, view.height,
                    "remove" if remove else "add")  # fmt: skip
        self.message.content = f"segmenting the click at ({u:.2f}, {v:.2f}) ..."
        self._step(lambda: self.editor.session.selecting.click(view, (u, v), remove=remove),
                   "Click" + (" (remove)" if remove else ""))  # fmt: skip

    # ------------------------------------------------------------------ buttons
    def _add_roi(self) -> SelectionInfo:
        roi = self.editor.session.roi
        return self.editor.session.selecting.add_roi(self._inside(), roi.spec())

    def _keep_roi(self) -> SelectionInfo:
        roi = self.editor.session.roi
        return self.editor.session.selecting.intersect_roi(self._inside(), roi.spec())

    def _inside(self):
        from gaussedit.scene.roi import parse_roi

        session = self.editor.session
        return parse_roi(session.roi.spec()).contains(session.current.means.detach())

    def _save(self) -> str:
        return self.editor.session.save_selection(str(self.save_name.value), overwrite=bool(self.editor.overwrite.value))

    def _step(self, func: Any, title: str) -> None:
        """Run a selection step; show the count, redraw the highlight, say what happened (or why not)."""
        holder: dict[str, SelectionInfo] = {}

        def run() -> str:
            holder["info"] = func()
            return ""

        self.editor._action(run, self.message, title)
        info = holder.get("info")
        if info is None:
            return
        self.count.value = info.text
        self.message.content = f"{title}: {info.count} selected"
        self.editor.redraw_input()
