"""The editor page's **Layers** folder: every finished run's edit as a layer over the opened scene
(:mod:`gaussedit.ui.layer_stack`): hide or show it, move it, remove it (undo an edit, keeping the later ones), save
its file. Wired by :class:`gaussedit.ui.app.Editor`; the work is :meth:`gaussedit.ui.state.UiSession.layer_action`'s.
"""

from __future__ import annotations

from typing import Any

NO_LAYER = "(no layers yet)"


class LayerPanel:
    """The Layers folder of ``editor``'s page (module docstring)."""

    def __init__(self, editor: Any) -> None:
        self.editor = editor
        gui = editor.server.gui
        with gui.add_folder("Layers"):
            self.stack = gui.add_markdown(editor.session.layers.text())
            self.choice = gui.add_dropdown("Layer", (NO_LAYER,), initial_value=NO_LAYER)
            self.message = gui.add_markdown("")
            self.toggle = gui.add_button("Hide / show")
            self.up = gui.add_button("Move up")
            self.down = gui.add_button("Move down")
            self.remove = gui.add_button("Remove")
            self.save_name = gui.add_text("Save layer as", "workspace/layer.safetensors")
            self.save = gui.add_button("Save layer")
        for button, action in ((self.toggle, "toggle"), (self.up, "up"), (self.down, "down"), (self.remove, "remove"),
                               (self.save, "save")):  # fmt: skip
            button.on_click(lambda _, action=action: self._act(action))

    def _index(self) -> int:
        labels = self.editor.session.layers.labels()
        value = str(self.choice.value)
        return labels.index(value) if value in labels else -1

    def _act(self, action: str) -> None:
        session = self.editor.session
        index = self._index()

        def run() -> str:
            return session.layer_action(action, index, name=str(self.save_name.value),
                                        overwrite=bool(self.editor.overwrite.value))  # fmt: skip

        chosen = session.layers.layers[index].name if 0 <= index < len(session.layers.layers) else None
        self.editor._action(run, self.message, f"Layer: {action}")
        self.refresh(keep=chosen)
        if action != "save":
            self.editor.scene_changed()

    def refresh(self, keep: str | None = None) -> None:
        """Show the stack as it is now; keep the chosen layer chosen (by name) when it is still there."""
        stack = self.editor.session.layers
        labels = stack.labels() or [NO_LAYER]
        self.stack.content = stack.text()
        self.choice.options = labels
        by_name = {e.name: label for e, label in zip(stack.layers, stack.labels())}
        self.choice.value = by_name.get(keep or "", labels[-1])
