"""The web editor on viser: the scene as splats, the ROI gizmo and fields, the edit form, progress and preview.

:func:`serve` runs it until Ctrl-C; :func:`start` returns a running :class:`Editor` (tests, embedding). The page
is built from viser's own GUI elements; all logic is in :class:`~gaussedit.ui.state.UiSession`. One thread polls
the session (every :data:`POLL_SECONDS`): it recomputes the ROI count after the ROI moved, moves the progress
bar and swaps in a new preview when the run wrote a newer checkpoint (``docs/ui.md``).

viser is imported only here (``pip install gaussedit[ui]``).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from gaussedit.errors import GaussEditError
from gaussedit.ui.fields import FieldRefused, NumberField, format_number
from gaussedit.ui.layer_panel import LayerPanel
from gaussedit.ui.selection_panel import SelectionPanel
from gaussedit.ui.server_view import VIEW_MODES, BrowserCamera, ServerRenderer, server_renderer
from gaussedit.ui.roi_model import ROI_SHAPES, RoiModel, euler_deg_to_wxyz, wireframe_segments, wxyz_to_euler_deg
from gaussedit.ui.splats import SplatArrays, splat_arrays
from gaussedit.ui.state import EditForm, UiConfig, UiSession

logger = logging.getLogger(__name__)

POLL_SECONDS = 0.2
"""How often the editor reads the run's files and refreshes the ROI count."""

FIELD_SETTLE_SECONDS = 0.4
"""How long a ROI field must be still before it is read: typing "500" is not read as "5", then "50"."""

ROI_COLOUR = (255, 170, 0)
STOPPED_STATUS = ("the editor has stopped, and this page is no longer connected: start gaussedit ui again and "
                  "reload the page (a stopped run continues with Resume, or gaussedit edit --resume RUN)")
_AXES = "XYZ"


def require_viser() -> Any:
    """The viser module.

    Raises:
        GaussEditError: viser is not installed (one line: ``pip install gaussedit[ui]``).
    """
    try:
        import viser
    except ImportError:
        raise GaussEditError("the web editor needs viser, which is not installed: pip install gaussedit[ui]") from None
    return viser


def up_vector(up: str) -> np.ndarray:
    """The unit vector of an up-axis name (``+z``, ``-y``, ...)."""
    from gaussedit.cameras.orbit import orbit_basis

    return orbit_basis(up)[0].numpy()


class Editor:
    """A running editor: the viser server, its page, and the polling thread.

    Args:
        session: the editor's state.
        server: a started ``viser.ViserServer``.
    """

    def __init__(self, session: UiSession, server: Any) -> None:
        self.session = session
        self.server = server
        self._stop = threading.Event()
        self._sync = threading.local()  # set while the app writes fields itself (their callbacks then do nothing)
        self._roi_dirty = threading.Event()
        self._number_fields: dict[int, NumberField] = {}
        self._fields_changed_at: float | None = None  # when a ROI field was last typed into, until it is read
        self._last_state = "idle"
        self._splats: Any = None
        self._cameras: dict[int, tuple[BrowserCamera, float]] = {}  # client id -> (newest camera, its arrival)
        self._drawn: dict[int, tuple[BrowserCamera, float, int]] = {}  # client id -> what its image shows
        self._scene_generation = 0  # bumped whenever the splats change: the server view renders again
        self._render_wake = threading.Event()
        self._server_renderer: ServerRenderer | None = None
        self._roi_node: Any = None
        self._roi_shape_node: Any = None
        self._roi_shape = ""
        self._build_scene()
        self._build_gui()
        self._thread = threading.Thread(target=self._poll_loop, name="gaussedit-ui-poll", daemon=True)
        self._thread.start()
        self._render_thread = threading.Thread(target=self._render_loop, name="gaussedit-ui-render", daemon=True)
        self._render_thread.start()
        server.on_client_connect(self._on_client)

    @property
    def url(self) -> str:
        """``http://HOST:PORT`` of the page."""
        return f"http://{_url_host(self.server.get_host())}:{self.server.get_port()}"

    # ------------------------------------------------------------------ scene
    def _build_scene(self) -> None:
        s = self.session
        up = s.config.up
        self.server.scene.set_up_direction(up)  # the one place the up axis is used: switch to a detected one here
        means = s.scene.means.detach().double().cpu().numpy()
        center = np.median(means, axis=0)
        lo, hi = np.quantile(means, [0.05, 0.95], axis=0)
        extent = float(np.linalg.norm(hi - lo)) or 1.0
        u = up_vector(up)
        side = np.roll(np.abs(u), 1)  # an axis orthogonal to up
        side2 = np.cross(u, side)
        direction = 0.75 * side + 0.45 * side2 + 0.55 * u
        direction /= np.linalg.norm(direction)
        self.server.initial_camera.look_at = tuple(center)
        self.server.initial_camera.position = tuple(center + 1.1 * extent * direction)
        self.server.initial_camera.up = tuple(u)
        self._show_splats(splat_arrays(s.scene))
        self._place_roi(s.roi, rebuild=True)

    def _show_splats(self, arrays: SplatArrays) -> None:
        """Draw ``arrays``: the first time as the one splat node of the scene, then by replacing that node's
        buffer in one message (``set_gaussians``). A preview never adds a node, so it is drawn in the same frame
        as the input (a replacement node was at times drawn turned, or not at all, by viser's client)."""
        if self._splats is None:
            self._splats = self.server.scene.add_gaussian_splats(
                "/scene/splats", centers=arrays.centers, covariances=arrays.covariances, rgbs=arrays.rgbs,
                opacities=arrays.opacities, visible=self._splats_visible(),
            )  # fmt: skip
        else:
            self._splats.set_gaussians(arrays.centers, arrays.covariances, arrays.rgbs, arrays.opacities)
        self._scene_generation += 1
        self._render_wake.set()

    def redraw_input(self) -> None:
        """The selection changed: draw the scene again with it highlighted (a run's preview, while it is shown,
        stays as it is)."""
        if not self.session.showing_preview:
            self._show_splats(splat_arrays(self.session.shown_scene))

    def scene_changed(self) -> None:
        """The shown layers changed: draw the scene they give, its count and the emptied selection."""
        self._show_splats(splat_arrays(self.session.shown_scene))
        self.preview.value = self.session.result_label
        self.selection_panel.count.value = self.session.selecting.info().text
        self._roi_dirty.set()

    def _scene_visible(self) -> bool:
        toggle = getattr(self, "show_scene", None)  # not there yet while the scene is first shown
        return True if toggle is None else bool(toggle.value)

    def _server_rendered(self) -> bool:
        view = getattr(self, "view", None)
        return (self.session.config.view == "rendered") if view is None else view.value == VIEW_MODES[1]

    def _splats_visible(self) -> bool:
        return self._scene_visible() and not self._server_rendered()

    def _on_view_settings(self) -> None:
        """Show scene or View changed: the splats in the browser, or the server's images, or neither."""
        if self._splats is not None:
            self._splats.visible = self._splats_visible()
        self._drawn.clear()  # every page gets a fresh image (or none)
        if not self._server_rendered():
            self.server_view_text.value = "off"
        if not (self._server_rendered() and self._scene_visible()):
            for client in list(self.server.get_clients().values()):
                with contextlib.suppress(Exception):
                    client.scene.set_background_image(None)
        self._render_wake.set()

    # ------------------------------------------------------------------ server-rendered view
    def _on_client(self, client: Any) -> None:
        client.camera.on_update(lambda camera: self._camera_moved(client.client_id, camera))

    def _camera_moved(self, client_id: int, camera: Any) -> None:
        with contextlib.suppress(Exception):  # a camera message before the first full one
            view = BrowserCamera(tuple(float(v) for v in camera.position), tuple(float(v) for v in camera.wxyz),
                                 float(camera.fov), int(camera.image_width), int(camera.image_height))  # fmt: skip
            if view.width > 0 and view.height > 0:
                self._cameras[client_id] = (view, time.monotonic())
                self._render_wake.set()

    def _render_loop(self) -> None:
        while not self._stop.is_set():
            self._render_wake.wait(0.1)
            self._render_wake.clear()
            if not (self._server_rendered() and self._scene_visible()):
                continue
            try:
                self._render_pending()
            except Exception:  # keep the page alive: log, and try again at the next camera
                logger.exception("server-rendered view failed")

    def _render_pending(self) -> None:
        """One image for each page whose camera moved (at the adaptive scale) or stood still long enough since a
        reduced frame, or whose scene changed (at full size)."""
        if self._server_renderer is None:
            self._server_renderer = server_renderer()
        renderer = self._server_renderer
        clients = self.server.get_clients()
        for client_id, (camera, arrived) in list(self._cameras.items()):
            client = clients.get(client_id)
            if client is None:
                self._cameras.pop(client_id, None)
                continue
            drawn = self._drawn.get(client_id)
            generation = self._scene_generation
            still = time.monotonic() - arrived >= renderer.still_seconds
            if drawn is not None and drawn[0] == camera and drawn[2] == generation and (
                drawn[1] >= renderer.scale.maximum or not still
            ):
                continue  # up to date, or a reduced frame of a camera that may move on (the loop comes back)
            image = renderer.frame(self.session.shown_scene, camera, moving=not still, camera_time=arrived)
            client.scene.set_background_image(image, format="jpeg", jpeg_quality=85)
            self._drawn[client_id] = (camera, renderer.stats.scale, generation)
            self.server_view_text.value = renderer.stats.text()

    def _place_roi(self, roi: RoiModel, *, rebuild: bool = False) -> None:
        """Move the gizmo and its shape to ``roi`` (rebuilt when the shape changed)."""
        scene = self.server.scene
        if rebuild or roi.shape != self._roi_shape or self._roi_node is None:
            for node in (self._roi_shape_node, self._roi_node):
                if node is not None:
                    with contextlib.suppress(Exception):
                        node.remove()
            # Splats are drawn over other objects, so the gizmo reaches well outside the ROI to stay visible.
            size = max(roi.half_extents) if roi.shape == "box" else roi.radius
            self._roi_node = scene.add_transform_controls(
                "/roi", scale=max(0.3, 3.0 * size), position=roi.center, wxyz=roi.wxyz,
                disable_rotations=roi.shape == "sphere", depth_test=False,
            )  # fmt: skip
            self._roi_node.on_update(self._on_gizmo)
            self._roi_shape_node = None
            self._roi_shape = roi.shape
        else:
            self._roi_node.position = roi.center
            self._roi_node.wxyz = roi.wxyz if roi.shape == "box" else (1.0, 0.0, 0.0, 0.0)
        if self._roi_shape_node is not None:
            with contextlib.suppress(Exception):
                self._roi_shape_node.remove()
        self._roi_shape_node = scene.add_line_segments(
            "/roi/shape", wireframe_segments(roi), ROI_COLOUR, thickness=2.0, thickness_units="screen"
        )

    def _on_gizmo(self, event: Any) -> None:
        node = event.target
        roi = self.session.roi
        wxyz = tuple(float(v) for v in node.wxyz) if roi.shape == "box" else roi.wxyz
        self._update_roi(replace(roi, center=tuple(round(float(v), 4) for v in node.position), wxyz=wxyz),
                         move_gizmo=False)  # fmt: skip

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        from gaussedit.io import SUPPORTED_WRITE

        gui, s, cfg = self.server.gui, self.session, self.session.config
        gui.configure_theme(control_width="large")
        gui.add_markdown(f"**gaussedit** · scene `{s.scene_name}` · {len(s.scene)} Gaussians")

        with gui.add_folder("Region (ROI)"):
            self.shape = gui.add_dropdown("Shape", ROI_SHAPES, initial_value=s.roi.shape)
            self.center = [self._number(NumberField(f"Center {a}"), s.roi.center[i]) for i, a in enumerate(_AXES)]
            self.size = [self._number(NumberField(f"Half size {a}", minimum=0.0, above_minimum=True),
                                      s.roi.half_extents[i]) for i, a in enumerate(_AXES)]  # fmt: skip
            angles = wxyz_to_euler_deg(s.roi.wxyz)
            self.angles = [self._number(NumberField(f"Rotate {a} (deg)", minimum=-180.0, maximum=180.0), angles[i])
                           for i, a in enumerate(_AXES)]  # fmt: skip
            self.radius = self._number(NumberField("Radius", minimum=0.0, above_minimum=True), s.roi.radius)
            self.roi_message = gui.add_markdown("")  # a refused value, right under the fields typed into
            self.show_scene = gui.add_checkbox("Show scene", True, hint="hide the splats to see the whole gizmo")
            start_view = VIEW_MODES[1] if cfg.view == "rendered" else VIEW_MODES[0]
            self.view = gui.add_dropdown("View", VIEW_MODES, initial_value=start_view,
                                         hint="rendered on the server: for a browser without a fast GPU")  # fmt: skip
            self.server_view_text = gui.add_text("Server view", "off", disabled=True)
            self.inside = gui.add_text("Inside", "", disabled=True)
            self.spec = gui.add_text("ROI spec", "", disabled=True, hint="copy into gaussedit edit --roi")
        self.shape.on_update(self._on_shape)
        self.show_scene.on_update(lambda _: self._on_view_settings())
        self.view.on_update(lambda _: self._on_view_settings())
        for field in (*self.center, *self.size, *self.angles, self.radius):
            field.on_update(self._on_roi_fields)
        self._show_shape_fields(s.roi.shape)
        self.selection_panel = SelectionPanel(self)

        with gui.add_folder("Edit"):
            self.prompt = gui.add_text("Prompt", cfg.prompt)
            self.category = gui.add_text("Category", cfg.category, hint="prompt.category, e.g. horse")
            concepts = s.concept_files()
            self.concept = gui.add_dropdown("Concept file", concepts, initial_value=concepts[0])
            pipelines = s.pipelines()
            if cfg.pipeline not in pipelines:  # --config FILE deeper than the listing goes
                pipelines.append(cfg.pipeline)
            start = cfg.pipeline
            self.pipeline = gui.add_dropdown("Pipeline", pipelines, initial_value=start)
            self.iterations = self._number(NumberField("Iterations", integer=True, minimum=1), cfg.iterations)
            self.preview_every = self._number(NumberField("Preview every", integer=True, minimum=1),
                                              cfg.preview_every)  # fmt: skip
            # What Run, Stop, Resume or Rescan did, or why not: right above Run, which a click scrolls to the bottom
            self.run_message = gui.add_markdown("")
            self.run_button = gui.add_button("Run")
            self.stop_button = gui.add_button("Stop", disabled=True)
            self.resume_button = gui.add_button("Resume", disabled=True)
            self.rescan_button = gui.add_button("Rescan folders")
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.progress_text = gui.add_text("Progress", "0 of 0", disabled=True)
            self.status = gui.add_text("Status", "", disabled=True, multiline=True)  # wraps a long failure
            self.preview = gui.add_text("Preview", s.result_label, disabled=True)
        self.run_button.on_click(lambda _: self._action(self._run, self.run_message, "Run"))
        self.stop_button.on_click(lambda _: self._action(self.session.stop, self.run_message, "Stop"))
        self.resume_button.on_click(lambda _: self._action(self._resume, self.run_message, "Resume"))
        self.rescan_button.on_click(lambda _: self._action(self._rescan, self.run_message, "Rescan folders"))

        with gui.add_folder("Save"):
            self.save_name = gui.add_text("Save as", "workspace/edited.ply", hint="a name inside an opened folder")
            self.save_format = gui.add_dropdown("Format", SUPPORTED_WRITE, initial_value=SUPPORTED_WRITE[0])
            self.overwrite = gui.add_checkbox("Overwrite", False)
            self.save_message = gui.add_markdown("")
            self.save_button = gui.add_button("Save")
            folders = ", ".join(r.label for r in s.roots.roots)
            gui.add_markdown(f"Opened folders: {folders}")
        self.save_button.on_click(lambda _: self._action(self._save, self.save_message, "Save"))
        self.layer_panel = LayerPanel(self)
        self._roi_dirty.set()

    def _number(self, field: NumberField, value: float) -> Any:
        """A text input for a number (``fields.py`` says why not viser's number input), remembering its rules."""
        handle = self.server.gui.add_text(field.label, format_number(value))
        self._number_fields[id(handle)] = field
        return handle

    def _read(self, handle: Any) -> float | int:
        """The value typed into a number field.

        Raises:
            FieldRefused: the text is not a value the field takes (the message names the field).
        """
        return self._number_fields[id(handle)].parse(str(handle.value))

    @staticmethod
    def _say(element: Any, text: str, *, error: bool = False) -> None:
        """Show a one-line result under its button (markdown wraps a long line instead of cutting it)."""
        element.content = f"**error:** {_markdown_text(text)}" if error else _markdown_text(text)

    def _notify(self, title: str, body: str) -> None:
        """A notification in every open page's corner, beside the one under the button."""
        for client in list(self.server.get_clients().values()):
            with contextlib.suppress(Exception):  # a page that just closed
                client.add_notification(title, body, color="red", auto_close_seconds=8.0)

    # ------------------------------------------------------------------ ROI fields
    def _syncing(self) -> bool:
        return getattr(self._sync, "active", False)

    @contextlib.contextmanager
    def _writing_fields(self):
        self._sync.active = True
        try:
            yield
        finally:
            self._sync.active = False

    def _show_shape_fields(self, shape: str) -> None:
        for field in (*self.size, *self.angles):
            field.visible = shape == "box"
        self.radius.visible = shape == "sphere"

    def _on_shape(self, event: Any) -> None:
        if self._syncing():
            return
        roi = self.session.roi.with_shape(self.shape.value)
        self._show_shape_fields(roi.shape)
        self._update_roi(roi)

    def _on_roi_fields(self, event: Any) -> None:
        """A ROI field changed: the page sends every key typed, so the fields are read once they have been still
        for :data:`FIELD_SETTLE_SECONDS` (in the poll loop), not at each prefix ("5", "50" on the way to "500")."""
        if not self._syncing():
            self._fields_changed_at = time.monotonic()

    def _apply_roi_fields(self) -> None:
        """The ROI follows the fields when every shown field reads as a value it takes; else the refusal is shown
        under the fields and the ROI stays where it was."""
        roi = self.session.roi
        try:
            center = tuple(float(self._read(f)) for f in self.center)
            if roi.shape == "box":
                half = tuple(float(self._read(f)) for f in self.size)
                wxyz = euler_deg_to_wxyz(*(float(self._read(f)) for f in self.angles))
                roi = replace(roi, center=center, half_extents=half, wxyz=wxyz)
            else:
                roi = replace(roi, center=center, radius=float(self._read(self.radius)))
        except FieldRefused as exc:
            self._say(self.roi_message, str(exc), error=True)
            return
        self._say(self.roi_message, "")
        self._update_roi(roi, from_fields=True)

    def _update_roi(self, roi: RoiModel, *, move_gizmo: bool = True, from_fields: bool = False) -> None:
        """Take a new ROI from the gizmo, the shape or the fields: mirror it everywhere (never into the fields
        it came from, which keep the text as typed); the count follows in the poll loop."""
        self.session.roi = roi  # the count and spec are computed (and checked) in the poll loop
        if not from_fields:
            with self._writing_fields():
                for i, f in enumerate(self.center):
                    f.value = format_number(roi.center[i])
                if roi.shape == "box":
                    for i, f in enumerate(self.size):
                        f.value = format_number(roi.half_extents[i])
                    if not move_gizmo:
                        for f, a in zip(self.angles, wxyz_to_euler_deg(roi.wxyz)):
                            f.value = format_number(a)
                else:
                    self.radius.value = format_number(roi.radius)
                self._say(self.roi_message, "")
        if move_gizmo or roi.shape != self._roi_shape:
            self._place_roi(roi)
        self._roi_dirty.set()

    def _refresh_roi_info(self) -> None:
        try:
            info = self.session.roi_info()
        except GaussEditError as exc:
            self.inside.value = "-"
            self.spec.value = self.session.redact(" ".join(str(exc).split()))
            return
        self.inside.value = info.text
        self.spec.value = info.spec

    # ------------------------------------------------------------------ actions
    def _action(self, func: Any, where: Any, title: str) -> None:
        """Run a button's action; its one-line result goes under the button, an error also to a notification."""
        try:
            result = func()
        except GaussEditError as exc:
            message = self.session.redact(" ".join(str(exc).split()))
        except Exception as exc:  # a bug: keep the server alive, log the traceback
            logger.exception("ui action failed")
            message = f"{type(exc).__name__}: {self.session.redact(str(exc))}"
        else:
            self._say(where, result if isinstance(result, str) else "")
            return
        self._say(where, message, error=True)
        self._notify(f"{title}: refused" if title != "Save" else "Save failed", message)

    def _form(self) -> EditForm:
        return EditForm(
            prompt=str(self.prompt.value), pipeline=str(self.pipeline.value), iterations=int(self._read(self.iterations)),
            preview_every=int(self._read(self.preview_every)), category=str(self.category.value),
            concept=str(self.concept.value), region=self.selection_panel.region,
        )  # fmt: skip

    def _run(self) -> str:
        name = self.session.run(self._form())
        self.run_button.disabled = True
        self.stop_button.disabled = False
        self.resume_button.disabled = True
        return f"started {name}"

    def _resume(self) -> str:
        name = self.session.resume(int(self._read(self.iterations)))
        self.run_button.disabled = True
        self.stop_button.disabled = False
        self.resume_button.disabled = True
        return f"resumed {name}"

    def _save(self) -> str:
        written = self.session.save(str(self.save_name.value), str(self.save_format.value),
                                    overwrite=bool(self.overwrite.value))  # fmt: skip
        return f"saved {written} ({self.session.result_label})"

    def _rescan(self) -> str:
        pipelines, concepts = self.session.pipelines(), self.session.concept_files()
        self.pipeline.options = pipelines
        self.concept.options = concepts
        return f"{len(pipelines)} pipelines, {len(concepts) - 1} concept files"

    # ------------------------------------------------------------------ polling
    def _poll_loop(self) -> None:
        while not self._stop.wait(POLL_SECONDS):
            try:
                self._poll_once()
            except Exception:  # keep polling: one bad read must not freeze the page
                logger.exception("ui poll failed")

    def _poll_once(self) -> None:
        changed = self._fields_changed_at
        if changed is not None and time.monotonic() - changed >= FIELD_SETTLE_SECONDS:
            self._fields_changed_at = None
            self._apply_roi_fields()
        if self._roi_dirty.is_set():
            self._roi_dirty.clear()
            self._refresh_roi_info()
        result = self.session.poll()
        if result.preview is not None:
            self._show_splats(result.preview)
            self.preview.value = result.preview_label
        if result.layers_changed:  # a finished run's edit joined the layers; the selection was of the old scene
            self.layer_panel.refresh()
            self.selection_panel.count.value = self.session.selecting.info().text
            self._roi_dirty.set()
        self.status.value = result.status
        if result.progress is not None:
            p = result.progress
            self.progress.value = round(100.0 * p.fraction, 1)
            self.progress_text.value = f"{p.total if p.done else p.step} of {p.total}"
        if result.state == "failed" and self._last_state != "failed":  # where the user looks, not only in Status
            self._notify("Run failed", result.status)
        self._last_state = result.state
        if result.state != "idle":
            busy = result.state in ("running", "stopping")
            self.run_button.disabled = busy
            self.stop_button.disabled = not busy
            run = self.session.current_run
            self.resume_button.disabled = busy or run is None or run.progress().checkpoint is None

    def close(self) -> None:
        """Stop polling, stop a running edit (it checkpoints), tell the open pages, stop the server."""
        self._stop.set()
        self._render_wake.set()
        self._thread.join(timeout=5)
        self._render_thread.join(timeout=10)
        self.session.close()
        with contextlib.suppress(Exception):  # the pages keep this last state; viser dims them once disconnected
            self.status.value = STOPPED_STATUS
            for button in (self.run_button, self.stop_button, self.resume_button, self.rescan_button, self.save_button):
                button.disabled = True
            for client in list(self.server.get_clients().values()):
                client.add_notification("gaussedit ui stopped", STOPPED_STATUS, color="red", with_close_button=True)
            self.server.flush()
            time.sleep(0.2)  # the messages on their way before the sockets close
        with contextlib.redirect_stdout(sys.stderr):  # viser prints "Server stopped" on stdout
            self.server.stop()


def _markdown_text(text: str) -> str:
    """``text`` shown literally in a markdown element: inline markup characters escaped, and a first character
    that would start a heading, list or quote."""
    escaped = "".join(f"\\{c}" if c in "\\`*_[]<>|~" else c for c in text)
    return f"\\{escaped}" if escaped[:1] in ("#", "-", "+", ">", "=") else escaped


def _url_host(host: str) -> str:
    if host in ("0.0.0.0", "::", ""):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def start(config: UiConfig) -> Editor:
    """Open the session and start the server; the running :class:`Editor`.

    Raises:
        GaussEditError: viser missing, or a bad scene, folder or ROI.
    """
    viser = require_viser()
    if not (0 <= config.port <= 65535):
        raise GaussEditError(f"--port {config.port} is not a port number (0-65535; 0 picks a free one)")
    session = UiSession.open(config)
    with contextlib.redirect_stdout(sys.stderr):  # viser's banner goes to stdout; ours is the URL alone
        # No label: the panel's header then says "Connected", or "Connecting..." once the server is gone.
        server = viser.ViserServer(host=config.host, port=config.port, verbose=False)
    try:
        return Editor(session, server)
    except BaseException:
        with contextlib.redirect_stdout(sys.stderr):
            server.stop()
        raise


def serve(config: UiConfig, *, out: Any = None) -> int:
    """Run the editor until Ctrl-C: print its URL (one line on ``out``, default stdout), then serve.

    Returns:
        0 after Ctrl-C (a running edit is stopped with a checkpoint first).
    """
    editor = start(config)
    if config.host not in ("127.0.0.1", "localhost", "::1"):
        logger.warning("listening on %s: anyone who can reach this address can use the editor (it has no login)",
                       config.host)  # fmt: skip
    stream = sys.stdout if out is None else out
    stop = threading.Event()
    previous = _stop_on_sigint(stop)
    try:  # the page is served from here on: a Ctrl-C may come as soon as the URL is out
        print(editor.url, file=stream, flush=True)
        logger.info("gaussedit ui: open %s in a browser; Ctrl-C stops", editor.url)
        while not stop.wait(0.25):
            pass
        logger.info("stopping the editor")
    except KeyboardInterrupt:
        logger.info("stopping the editor")
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
        editor.close()
    return 0


def _stop_on_sigint(stop: threading.Event) -> Any:
    """Make Ctrl-C (SIGINT) set ``stop`` in the main thread; the previous handler, or None off the main thread.

    A handler that only sets an event cannot be swallowed on its way (a KeyboardInterrupt raised inside a logging
    call or a library's ``except BaseException`` can be), and it is installed whatever the process inherited: a
    parent that ignored or blocked SIGINT (a background job of a script, some test runners' workers) would
    otherwise leave the editor deaf to it.
    """
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
    return previous


__all__ = ["POLL_SECONDS", "Editor", "require_viser", "serve", "start", "up_vector"]

