"""The editor's state and actions, without any web code: what the viser app (``gaussedit/ui/app.py``) calls.

:class:`UiSession` holds the scene, the opened folders (:class:`~gaussedit.ui.paths.AllowedRoots`), the ROI
(:class:`~gaussedit.ui.roi_model.RoiModel`) and the current run (:class:`~gaussedit.ui.worker.EditRun`), and
turns each user action into one call: :meth:`UiSession.set_roi` (count and spec string), :meth:`UiSession.run`,
:meth:`UiSession.stop`, :meth:`UiSession.resume`, :meth:`UiSession.poll` (progress and a new preview),
:meth:`UiSession.save`. Everything it hands back for the browser names files relative to the opened folders; user
mistakes raise :class:`~gaussedit.errors.GaussEditError` with a one-line message (the app shows it as status).
Methods are thread-safe (viser calls back from a thread pool).
"""

from __future__ import annotations

import logging
import os
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch

from gaussedit.errors import GaussEditError
from gaussedit.scene.gaussians import Gaussians
from gaussedit.ui import DEFAULT_UP
from gaussedit.ui.layer_stack import LayerStack
from gaussedit.ui.paths import AllowedRoots
from gaussedit.ui.roi_model import RoiModel
from gaussedit.ui.selecting import SelectionTool
from gaussedit.ui.splats import SplatArrays, splat_arrays
from gaussedit.ui.worker import EditJob, EditRun, Progress, next_run_dir

logger = logging.getLogger(__name__)

NO_CONCEPT = "(none)"
"""The concept choice that means no concept file."""

REGION_ROI, REGION_SELECTION = "ROI", "selection"
"""What a run edits: the ROI box or sphere, or the clicked selection."""


@dataclass(frozen=True)
class UiConfig:
    """Settings of ``gaussedit ui`` (its command-line flags).

    Attributes:
        scene: the scene file; None: the built-in procedural demo scene (written into the workspace).
        workspace: the folder runs and saved scenes go to (``runs/run-NNNN``), created when missing.
        allow: further folders the browser may read from and save to (``--allow``).
        host, port: where the server listens; port 0 picks a free port.
        up: the scene's up axis (one of ``gaussedit.cameras.orbit.UP_AXES``, or "auto": from the scene's cameras,
            else estimated from the scene); sets the viewer's up direction and every run's ``--up``.
        roi: the starting ROI spec; None: the demo's cube, or a box around the middle of the scene.
        pipeline, prompt, category, iterations, preview_every, seed: the starting values of the edit form.
        overrides: ``--set KEY=VALUE`` items passed to every run.
        view: the starting 3D view, ``"splats"`` (drawn by the browser) or ``"rendered"`` (on the server).
        segmenter, segmenter_params: what a click on the view segments with (``--segmenter``, ``--segmenter-param
            KEY=VALUE``; :mod:`gaussedit.ui.selecting`).
    """

    scene: Path | None = None
    workspace: Path = Path("gaussedit-ui")
    allow: tuple[Path, ...] = ()
    host: str = "127.0.0.1"
    port: int = 8080
    up: str = DEFAULT_UP
    roi: str | None = None
    pipeline: str = "mock"
    prompt: str = "a red sphere"
    category: str = ""
    iterations: int = 1200
    preview_every: int = 50
    seed: int | None = None
    overrides: tuple[str, ...] = ()
    view: str = "splats"
    segmenter: str = "region-grow"
    segmenter_params: tuple[str, ...] = ()


@dataclass(frozen=True)
class EditForm:
    """The edit fields of the page (browser-facing names for files).

    Attributes:
        prompt: the object description.
        pipeline: a built-in pipeline name or the name of a ``.toml`` file in an opened folder.
        iterations: optimisation steps.
        preview_every: preview (checkpoint) period.
        category: ``prompt.category``.
        concept: name of a concept file in an opened folder, or :data:`NO_CONCEPT` / empty.
        region: what the run edits: :data:`REGION_ROI` (the box or sphere) or :data:`REGION_SELECTION` (the
            clicked selection, saved and given as ``--roi select:FILE``).
    """

    prompt: str
    pipeline: str
    iterations: int
    preview_every: int
    category: str = ""
    concept: str = ""
    region: str = "ROI"


@dataclass(frozen=True)
class RoiInfo:
    """What the page shows about the ROI: the spec string and how many Gaussians are inside."""

    spec: str
    inside: int
    total: int

    @property
    def text(self) -> str:
        """``"1536 of 4036 Gaussians"``."""
        return f"{self.inside} of {self.total} Gaussians"


@dataclass
class PollResult:
    """What changed since the last :meth:`UiSession.poll`.

    Attributes:
        state: "idle" (no run yet) or the run's state (running, stopping, stopped, done, failed).
        progress: the run's progress, or None before any run.
        status: one line for the status field.
        preview: new splats to show (None: unchanged).
        preview_label: what the shown splats are ("input scene", "step 20 of 30", "final (step 30)").
        layers_changed: a finished run added its layer (the page's layer list is out of date).
    """

    state: str
    progress: Progress | None
    status: str
    preview: SplatArrays | None = None
    preview_label: str = ""
    layers_changed: bool = False


@dataclass
class _RunView:
    """The current run and what of it is shown."""

    run: EditRun
    roi_spec: str
    outside: Gaussians
    outside_arrays: SplatArrays
    shown_step: int = -1
    shown_final: bool = False
    error: str = ""
    prompt: str = ""
    layer_added: bool = False


@dataclass
class UiSession:
    """The editor's state. Build it with :meth:`UiSession.open`."""

    config: UiConfig
    scene: Gaussians
    scene_path: Path
    roots: AllowedRoots
    workspace: Path
    roi: RoiModel
    builtins: list[str]
    selecting: SelectionTool = field(repr=False, default=None)  # type: ignore[assignment]
    layers: LayerStack = field(repr=False, default=None)  # type: ignore[assignment]
    _means: torch.Tensor = field(repr=False, default=None)  # type: ignore[assignment]
    _lock: threading.RLock = field(default_factory=threading.RLock, repr=False)
    _view: _RunView | None = field(default=None, repr=False)
    _result: Gaussians | None = field(default=None, repr=False)
    _result_label: str = "input scene"

    @classmethod
    def open(cls, config: UiConfig) -> UiSession:
        """Load the scene (or write the demo scene into the workspace), open the folders, place the ROI.

        Raises:
            GaussEditError: an unknown or invalid pipeline or ``--set``, a missing or malformed scene, a missing
                ``--allow`` folder, a bad ``--roi``.
        """
        from gaussedit.config.pipeline import builtin_pipelines, is_pipeline_file
        from gaussedit.edit.config import load_edit_config
        from gaussedit.io import load_scene, save_scene
        from gaussedit.scene.roi import parse_roi

        load_edit_config(config.pipeline, list(config.overrides))  # --config and --set checked before anything
        renderer, segmenter = _selection_components(config)  # --segmenter and its parameters too
        pipeline_file = Path(config.pipeline).expanduser().resolve() if is_pipeline_file(config.pipeline) else None
        workspace = Path(config.workspace).expanduser()
        workspace.mkdir(parents=True, exist_ok=True)
        demo_roi = None
        if config.scene is None:
            from gaussedit.scene.procedural import cube_on_ground

            demo = cube_on_ground()
            scene_path = workspace / "demo-scene.ply"
            save_scene(demo.gaussians, scene_path)  # atomic; the same bytes every time
            # read back: a run reads the file, so a selection of these rows has the file's fingerprint
            scene, demo_roi = load_scene(scene_path), demo.roi_spec
        else:
            scene_path = Path(config.scene).expanduser()
            scene = load_scene(scene_path)
        if len(scene) == 0:
            raise GaussEditError(f"{os.fspath(scene_path)!r} has no Gaussians; open a non-empty scene")
        roots = [("workspace", workspace, True)]
        if config.scene is not None:
            roots.append(("scene", scene_path.resolve().parent, True))
        roots += [(Path(a).expanduser().resolve().name or "folder", a, True) for a in config.allow]
        if pipeline_file is not None:  # --config FILE: its folder is opened (read-only) so the form can name it
            roots.append((pipeline_file.parent.name or "pipelines", pipeline_file.parent, False))
        spec = config.roi or demo_roi
        parsed = parse_roi(spec) if spec else None
        if parsed is not None and parsed.kind == "select":
            raise GaussEditError("the editor places a box or a sphere; use a selection file with gaussedit edit "
                                 f"--roi {spec} (or pass a box:, sphere: or obb: --roi here)")  # fmt: skip
        roi = RoiModel.from_roi(parsed) if parsed is not None else RoiModel.around(scene)
        from gaussedit.io.scene_source import detect_scene_up

        up = detect_scene_up(scene_path if config.scene is not None else None, scene, override=config.up)
        logger.info("up axis %s", up.describe())
        config = replace(config, up=up.axis)  # resolved once: the viewer and every run use the same axis
        allowed = AllowedRoots(roots)
        if pipeline_file is not None:
            config = replace(config, pipeline=allowed.name_of(pipeline_file))  # the form's name of the file
        session = cls(config, scene, scene_path.resolve(), allowed, workspace.resolve(), roi,
                      builtin_pipelines())  # fmt: skip
        session._means = scene.means.detach().to(torch.float64).cpu()
        session.selecting = SelectionTool(scene, renderer, segmenter, up_axis=config.up)
        session.layers = LayerStack(scene)
        return session

    # ------------------------------------------------------------------ names
    @property
    def scene_name(self) -> str:
        """The scene's browser-facing name."""
        return self.roots.name_of(self.scene_path)

    def redact(self, text: str) -> str:
        """``text`` with every opened folder's absolute path replaced by its label (messages for the browser)."""
        for root in sorted(self.roots.roots, key=lambda r: len(str(r.path)), reverse=True):
            text = text.replace(str(root.path), root.label)
        return text

    def pipelines(self) -> list[str]:
        """The pipeline choices: the built-in names, then the ``.toml`` files in the opened folders."""
        return [*self.builtins, *self.roots.list_files([".toml"])]

    def concept_files(self) -> list[str]:
        """The concept choices: :data:`NO_CONCEPT`, then the ``.safetensors`` files in the opened folders
        (checkpoint folders are deeper than the listing goes)."""
        return [NO_CONCEPT, *self.roots.list_files([".safetensors"])]

    # ------------------------------------------------------------------ ROI
    def set_roi(self, roi: RoiModel) -> RoiInfo:
        """Make ``roi`` the current ROI; its spec string and the count of scene Gaussians inside.

        Raises:
            GaussEditError: the ROI is degenerate (e.g. a box of size zero); the current ROI is kept.
        """
        with self._lock:
            info = self._info(roi)
            self.roi = roi
            return info

    def roi_info(self) -> RoiInfo:
        """The current ROI's spec string and count."""
        with self._lock:
            return self._info(self.roi)

    def _info(self, roi: RoiModel) -> RoiInfo:
        spec = roi.spec()
        return RoiInfo(spec, roi.count_inside(self._means), len(self.scene))

    # ------------------------------------------------------------------ selection
    def _selection_file(self) -> Path:
        """The current selection saved in ``WORKSPACE/selections/`` under a name from its contents (the same
        selection, the same file); what a run on the selection gets as ``--roi select:FILE``.

        Raises:
            GaussEditError: nothing is selected.
        """
        import hashlib

        from gaussedit.io.selection_file import save_selection

        selection = self.selecting.selection()
        digest = hashlib.sha256(selection.mask.numpy().tobytes()).hexdigest()[:12]
        path = self.workspace / "selections" / f"selection-{digest}.safetensors"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            save_selection(selection, path)
        return path

    def save_selection(self, name: str, *, overwrite: bool = False) -> str:
        """Write the current selection as ``name`` (a ``.safetensors`` file inside an opened folder); the name
        written and the count.

        Raises:
            GaussEditError: nothing selected, a name outside the opened folders, an existing file without
                ``overwrite``.
        """
        from gaussedit.io.selection_file import save_selection

        path = self._target_file(name, ".safetensors", "a selection file", overwrite)
        selection = self.selecting.selection()
        save_selection(selection, path)
        return f"saved {self.roots.name_of(path)} ({selection.count} of {selection.total} Gaussians)"

    def _target_file(self, name: str, suffix: str, what: str, overwrite: bool, *, scene: bool = False) -> Path:
        """The file a Save button writes: ``name`` inside an opened folder, ``suffix`` added when it has none (and
        required unless ``scene``); never the input scene.

        Raises:
            GaussEditError: a name outside the opened folders, another suffix, the input scene, an existing file
                without ``overwrite``.
        """
        text = name.strip()
        if text and not Path(text.replace("\\", "/")).suffix:
            text = f"{text}{suffix}"
        if not scene and not text.lower().endswith(suffix):
            raise GaussEditError(f"{text!r}: {what} is {suffix}; name it NAME{suffix}")
        path = self.roots.resolve(text, must_exist=False, for_write=True)
        if path == self.scene_path:
            raise GaussEditError(f"{text!r} is the input scene; save under another name")
        if path.exists() and not overwrite:
            raise GaussEditError(f"{text!r} exists; tick Overwrite or choose another name")
        return path

    @property
    def showing_preview(self) -> bool:
        """Whether the view shows a run's preview (its newest checkpoint or final scene) rather than
        :attr:`current`."""
        with self._lock:
            return self._result is not None

    @property
    def shown_scene(self) -> Gaussians:
        """What the 3D view draws: :attr:`result`, with the selection highlighted while no run's preview is shown."""
        with self._lock:
            if self._result is not None or self.selecting.mask is None:
                return self.result
            from gaussedit.scene.gaussians import rgb_to_sh_dc, sh_dc_to_rgb

            current = self.current
            rgb = self.selecting.highlight(sh_dc_to_rgb(current.sh_dc).clamp(0, 1))
            return replace(current, sh_dc=rgb_to_sh_dc(rgb).to(current.sh_dc.dtype))

    # ------------------------------------------------------------------ layers
    @property
    def current(self) -> Gaussians:
        """The scene the editor works on: the input with the shown layers applied (:mod:`gaussedit.ui.layer_stack`);
        what a run edits, the ROI counts and a click selects."""
        with self._lock:
            return self.layers.composed()

    def layer_action(self, action: str, index: int, *, name: str = "", overwrite: bool = False) -> str:
        """``toggle``, ``up``, ``down``, ``remove`` or ``save`` the layer at ``index`` (0-based); what was done.

        Raises:
            GaussEditError: a run is going (its scene would change under it), no such layer, a bad save name.
        """
        with self._lock:
            if self._view is not None and self._view.run.running:
                raise GaussEditError("a run is still going; change the layers once it has stopped")
            stack = self.layers
            if action == "save":
                return self._save_layer(index, name, overwrite)
            done = {"toggle": lambda: stack.toggle(index), "up": lambda: stack.move(index, -1),
                    "down": lambda: stack.move(index, 1), "remove": lambda: stack.remove(index)}[action]()  # fmt: skip
            self._composition_changed()
            return done

    def _save_layer(self, index: int, name: str, overwrite: bool) -> str:
        import shutil

        entry = self.layers._entry(index)
        path = self._target_file(name, ".safetensors", "a layer file", overwrite)
        shutil.copyfile(entry.path, path)
        return f"saved {entry.name} as {self.roots.name_of(path)}"

    def _composition_changed(self) -> None:
        """The shown layers changed: the scene, its counts and the selection follow (the selection is cleared: its
        rows are another scene's)."""
        current = self.layers.composed()
        self._means = current.means.detach().to(torch.float64).cpu()
        self.selecting = self.selecting.for_scene(current)
        self._result = None
        shown = sum(e.visible for e in self.layers.layers)
        self._result_label = f"{shown} of {len(self.layers.layers)} layers" if self.layers.layers else "input scene"

    def _run_scene_file(self) -> Path:
        """The file a run edits: the input, or the shown layers' scene written into ``WORKSPACE/layers/``."""
        if not self.layers.any_visible:
            return self.scene_path
        from gaussedit.io import save_scene
        from gaussedit.scene.fingerprint import scene_fingerprint

        current = self.layers.composed()
        path = self.workspace / "layers" / f"scene-{scene_fingerprint(current)[:12]}.ply"
        if not path.is_file():
            path.parent.mkdir(parents=True, exist_ok=True)
            save_scene(current, path)
        return path

    # ------------------------------------------------------------------ runs
    def job(self, form: EditForm) -> EditJob:
        """The edit job of the form and the current ROI or selection (names resolved inside the opened folders).

        Raises:
            GaussEditError: an empty prompt, no Gaussian inside the ROI, nothing selected, an unknown pipeline, a
                name outside.
        """
        with self._lock:
            if form.region == REGION_SELECTION:
                spec = f"select:{os.fspath(self._selection_file())}"
            elif form.region == REGION_ROI:
                info = self._info(self.roi)
                if info.inside == 0:
                    raise GaussEditError(f"the ROI {info.spec} holds none of the scene's Gaussians; move or enlarge it")
                spec = info.spec
            else:
                raise GaussEditError(f"edit region {form.region!r}: choose {REGION_ROI!r} or {REGION_SELECTION!r}")
            pipeline = form.pipeline.strip()
            if pipeline not in self.builtins:
                path = self.roots.resolve(pipeline)
                if path.suffix.lower() != ".toml":
                    raise GaussEditError(f"{pipeline!r} is not a pipeline; pick a built-in one or a .toml file")
                pipeline = os.fspath(path)
            concept = None
            if form.concept.strip() and form.concept != NO_CONCEPT:
                concept = self.roots.resolve(form.concept.strip())
            return EditJob(
                scene=self._run_scene_file(), pipeline=pipeline, roi=spec, prompt=form.prompt.strip(),
                iterations=int(form.iterations), preview_every=int(form.preview_every), category=form.category,
                concept=concept, seed=self.config.seed, overrides=tuple(self.config.overrides), up=self.config.up,
            )  # fmt: skip

    def run(self, form: EditForm) -> str:
        """Start a new run of the form in ``WORKSPACE/runs/run-NNNN``; its name.

        Raises:
            GaussEditError: a run is still going, or the form is invalid (see :meth:`job`).
        """
        from gaussedit.scene.roi import parse_roi, split_scene

        with self._lock:
            if self._view is not None and self._view.run.running:
                raise GaussEditError("a run is still going; stop it first")
            job = self.job(form)
            split = split_scene(self.current, parse_roi(job.roi))
            run = EditRun(next_run_dir(self.workspace / "runs"), job.iterations)
            run.start(job)
            self._view = _RunView(run, job.roi, split.outside, splat_arrays(split.outside), prompt=job.prompt)
            return self.roots.name_of(run.run_dir)

    def stop(self) -> None:
        """Stop the running edit like Ctrl-C (it writes a checkpoint, Resume continues).

        Raises:
            GaussEditError: nothing is running.
        """
        with self._lock:
            if self._view is None or not self._view.run.running:
                raise GaussEditError("no run is going")
            self._view.run.stop()

    def resume(self, iterations: int | None = None) -> str:
        """Continue the last run from its newest checkpoint (``iterations``: a new total); its name.

        Raises:
            GaussEditError: no run yet, it is still going, or it has no checkpoint.
        """
        with self._lock:
            if self._view is None:
                raise GaussEditError("no run to resume yet; press Run first")
            view = self._view
            if view.run.running:
                raise GaussEditError("the run is still going")
            if view.run.state() == "done" and iterations in (None, view.run.total):
                raise GaussEditError(
                    f"{view.run.run_dir.name} already finished its {view.run.total} iterations; raise Iterations to "
                    "continue it further, or press Run for a new run"
                )
            view.run.resume(iterations)
            view.shown_final = False
            view.error = ""
            return self.roots.name_of(view.run.run_dir)

    @property
    def current_run(self) -> EditRun | None:
        """The last run started (None before any)."""
        return None if self._view is None else self._view.run

    def poll(self) -> PollResult:
        """Read the current run's files: progress, state, and a new preview when a newer checkpoint (or the
        final ``edited.ply``) is there. Cheap when nothing changed."""
        with self._lock:
            view = self._view
            if view is None:
                return PollResult("idle", None, "ready: place the ROI, fill in the prompt, press Run")
            run = view.run
            state = run.state()
            progress = run.progress()
            preview = None
            if progress.done and state == "done" and not view.shown_final:
                preview = self._load_final(view)
            elif progress.checkpoint is not None and progress.step > view.shown_step and not view.shown_final:
                preview = self._load_checkpoint(view, progress)
            status = self._status(view, state, progress)
            added = preview is not None and view.layer_added
            return PollResult(state, progress, status, preview, self._result_label, layers_changed=added)

    def _load_checkpoint(self, view: _RunView, progress: Progress) -> SplatArrays | None:
        from gaussedit.run.checkpoint import load_checkpoint

        try:
            data = load_checkpoint(progress.checkpoint)  # type: ignore[arg-type]
        except (GaussEditError, OSError) as exc:  # pruned or being replaced: the next poll sees the newer one
            logger.debug("preview: %s", exc)
            return None
        edited = data.edited.with_sh_degree(self.scene.sh_degree).to(dtype=self.scene.dtype)  # the base's, as all
        self._result = Gaussians.concat([view.outside, edited])
        view.shown_step = progress.step
        self._result_label = f"step {progress.step} of {progress.total}"
        return SplatArrays.concat([view.outside_arrays, splat_arrays(edited)])

    def _load_final(self, view: _RunView) -> SplatArrays | None:
        from gaussedit.io import load_scene

        try:
            edited = load_scene(view.run.run_dir / "edited.ply")
        except (GaussEditError, OSError) as exc:
            logger.debug("final preview: %s", exc)
            return None
        view.shown_final = True
        view.shown_step = view.run.total
        layer_file = view.run.run_dir / "layer.safetensors"
        if layer_file.is_file():
            try:
                self.layers.add(f"{view.run.run_dir.name}: {view.prompt}", layer_file)
                self._composition_changed()
                view.layer_added = True
            except GaussEditError as exc:  # a layer that does not read: show the run's scene as it is
                logger.warning("%s: %s", layer_file, exc)
        if not view.layer_added:
            self._result = edited
        self._result_label = f"final (step {view.run.total})"
        return splat_arrays(self.result)

    def _status(self, view: _RunView, state: str, progress: Progress) -> str:
        name = view.run.run_dir.name
        if state == "running" and progress.step <= view.run.launch_step:  # no new checkpoint yet: say why
            doing = view.run.activity() or "starting Python and loading torch"
            verb = f"resuming from step {progress.step}" if view.run.launch_step else "starting"
            return f"{name}: {verb} ({view.run.seconds_since_launch:.0f} s): {self.redact(doing)}"
        if state == "running":
            return f"{name}: running, step {progress.step} of {progress.total}"
        if state == "stopping":
            return f"{name}: stopping after this iteration (writing a checkpoint)"
        if state == "done":
            return f"{name}: done, {progress.total} iterations; outputs in {self.roots.name_of(view.run.run_dir)}"
        if state == "stopped":
            return (f"{name}: stopped at step {progress.step} of {progress.total}; the checkpoint is kept, "
                    "Resume continues")
        message = self.redact(view.run.last_message()) or f"exit code {view.run.returncode}"
        return f"{name}: failed: {message}"

    # ------------------------------------------------------------------ save
    @property
    def result(self) -> Gaussians:
        """What Save writes: the newest preview of the run (the final scene once done), else the input scene."""
        with self._lock:
            return self.current if self._result is None else self._result

    @property
    def result_label(self) -> str:
        with self._lock:
            return self._result_label

    def save(self, name: str, fmt: str, *, overwrite: bool = False) -> str:
        """Write :attr:`result` as ``name`` (inside an opened folder) in format ``fmt``; the name written.

        A name without a suffix gets ``.FMT``. The input scene is never overwritten.

        Raises:
            GaussEditError: an unknown format, a name outside the opened folders, an existing file without
                ``overwrite``, the input scene.
        """
        from gaussedit.io import SUPPORTED_WRITE, save_scene

        if fmt not in SUPPORTED_WRITE:
            raise GaussEditError(f"cannot write format {fmt!r}; supported: {', '.join(SUPPORTED_WRITE)}")
        path = self._target_file(name, f".{fmt}", "", overwrite, scene=True)
        with self._lock:
            scene = self.current if self._result is None else self._result
        save_scene(scene, path, format=fmt)
        written = self.roots.name_of(path)
        logger.info("saved %s (%d Gaussians, %s)", path, len(scene), fmt)
        return written

    # ------------------------------------------------------------------ shutdown
    def close(self, timeout: float = 60.0) -> None:
        """Stop a running edit (it checkpoints; ``gaussedit edit --resume RUN`` continues it) and wait for it."""
        with self._lock:
            run = None if self._view is None else self._view.run
        if run is None or not run.running:
            return
        run.stop()
        if run.wait(timeout) is None:
            logger.warning("run %s did not stop within %.0f s; ending it", run.run_dir, timeout)
            run.kill()
        else:
            logger.info("run %s stopped; continue it with: gaussedit edit --resume %s", run.run_dir, run.run_dir)


def _selection_components(config: UiConfig) -> tuple[object, object]:
    """(renderer, segmenter) of the click-selection tool: the fastest CPU renderer and the configured segmenter (a
    bad ``--segmenter`` or parameter fails here, before anything is logged or served)."""
    from gaussedit.registry import Registry
    from gaussedit.select.segmenters import build_segmenter

    registry = Registry()
    renderer = registry.create("renderer", "cpu" if "cpu" in registry.names("renderer") else "torch", {})
    return renderer, build_segmenter(registry, config.segmenter, config.segmenter_params)
