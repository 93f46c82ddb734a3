"""An edit as a request: what ``gaussedit edit`` (or a batch job, or a script) asks for, and the run that answers
it.

The command line only parses its arguments into an :class:`EditRequest`; :func:`run_request` does the rest, in
this order, so that every input is checked before the heavy work it guards:

1. **concept** (image prompts): learn the concept token V* from the reference image(s) with Custom Diffusion on
   the pipeline's primary model, cached by content (:func:`concept_stage`); it becomes ``[concept] path``;
2. **scene**: read the scene (a file or a training-output folder), decide its up axis and preview cameras
   (:func:`~gaussedit.edit.scene_setup.prepare_edit_scene`);
3. **config**: the pipeline with the request's values and overrides, validated;
4. **plan**: refuse an edit that cannot fit in the free memory (``plan_only``: return the plan instead);
5. **run**: :func:`~gaussedit.edit.engine.run_edit`: ROI, initialization, ``[stages] order``, outputs.

A resumed request (``resume``) runs the stored pipeline; only ``iterations``, ``out`` and ``hooks.*`` overrides
may come with it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from gaussedit.config import toml_value
from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)

DEFAULT_CONCEPT_STEPS = 250
"""Custom Diffusion steps of an image prompt's concept (``--concept-steps``)."""


@dataclass
class EditRequest:
    """One edit as asked for; field names follow ``gaussedit edit``'s flags (in the refusals' wording).

    Attributes:
        scene: SCENE: a scene file or a 3DGS training-output folder (optional with ``resume``).
        pipeline: ``--config``: a pipeline TOML file or built-in name.
        out: ``--out``: the run folder (new or empty unless ``force``).
        roi, prompt, seed, iterations: ``--roi``, ``--prompt``, ``--seed``, ``--iterations`` (None: the pipeline's).
        up: ``--up``: the world up axis, or None / "auto" to detect it.
        overrides: ``--set KEY.PATH=VALUE`` items, in order.
        image, category, concept_steps: an image prompt: reference image or folder, its category word, and the
            learning steps.
        resume: ``--resume``: a run folder or checkpoint file to continue.
        force: ``--force``: write into a non-empty ``out``.
        plan_only: ``--plan``: return the memory and time plan, run nothing.
        progress: show progress bars on a terminal.
        concept_root: where learned concepts are cached (None: the user cache; a batch uses its own folder).
        recipe: ``--recipe``: a layer file whose recipe is rerun (:mod:`gaussedit.edit.recipe`); SCENE is then
            optional (default: the recorded scene).
        layer_only: ``--layer-only``: write ``layer.safetensors`` and not ``edited.ply``.
    """

    scene: str | None = None
    pipeline: str | None = None
    out: str | None = None
    roi: str | None = None
    prompt: str | None = None
    seed: int | None = None
    iterations: int | None = None
    up: str | None = None
    overrides: list[str] = field(default_factory=list)
    image: str | None = None
    category: str | None = None
    concept_steps: int = DEFAULT_CONCEPT_STEPS
    resume: str | None = None
    force: bool = False
    plan_only: bool = False
    progress: bool = True
    concept_root: Path | None = None
    recipe: str | None = None
    layer_only: bool = False

    _FLAGS = {"--config": "pipeline", "--roi": "roi", "--prompt": "prompt", "--seed": "seed",
              "--iterations": "iterations", "--set": "overrides", "--image": "image", "--category": "category",
              "--resume": "resume", "--up": "up", "--force": "force"}  # fmt: skip
    """Flag -> the field it sets (for the refusals of flags that do not go together)."""

    def _given(self, *flags: str) -> list[str]:
        """The ``flags`` whose fields are set (not None, empty or False), in the order given."""
        return [flag for flag in flags if getattr(self, self._FLAGS[flag])]

    def check(self) -> None:
        """Refuse a request whose parts do not go together (one line naming the flags).

        Raises:
            GaussEditError: resume with something other than SCENE, ``--iterations``, ``--out`` and ``--set hooks.*``;
                a fresh edit without SCENE, ``--config`` or (unless ``plan_only``) ``--out``; ``--image`` without
                ``--category`` or back.
        """
        if self.recipe:
            conflicting = self._given("--config", "--roi", "--prompt", "--seed", "--iterations", "--set", "--image",
                                      "--category", "--resume", "--up")  # fmt: skip
            if conflicting:
                raise GaussEditError(f"--recipe reruns the edit its layer records; drop {', '.join(conflicting)} (only "
                                     "SCENE, --out, --force and --layer-only may be given)")  # fmt: skip
            if not self.out and not self.plan_only:
                raise GaussEditError("missing --out: usage is gaussedit edit --recipe LAYER [SCENE] --out DIR")
            return
        if self.resume:
            not_hooks = [item for item in self.overrides if not item.strip().startswith("hooks.")]
            conflicting = [*self._given("--config", "--roi", "--prompt", "--seed"), *(["--set"] if not_hooks else []),
                           *self._given("--force", "--image", "--category", "--up")]  # fmt: skip
            if conflicting:
                raise GaussEditError(
                    f"--resume continues a run with its stored pipeline; drop {', '.join(conflicting)} "
                    "(only SCENE, --iterations, --out and --set hooks.* may be given)"
                )
            return
        needed = (("SCENE", self.scene), ("--config", self.pipeline)) + (() if self.plan_only else (("--out", self.out),))
        missing = [flag for flag, value in needed if not value]
        if missing:
            raise GaussEditError(
                f"missing {', '.join(missing)}: usage is gaussedit edit SCENE --config PIPELINE --roi SPEC "
                "--prompt TEXT --out DIR (or gaussedit edit --resume DIR)"
            )
        if bool(self.image) != bool(self.category):
            raise GaussEditError("--image and --category go together: pass both (e.g. --image ref.png --category horse)")


def concept_stage(
    pipeline: str, overrides: Sequence[str], image: str | Path, category: str, *, steps: int = DEFAULT_CONCEPT_STEPS,
    root: Path | None = None, progress: bool = False,
) -> list[str]:
    """The concept stage of an image prompt, before initialization: learn (or find in the cache) the concept of
    ``image`` for ``category`` on the pipeline's primary model (Custom Diffusion,
    :func:`gaussedit.concepts.cache.learn_cached`), and return the ``--set`` overrides that make the pipeline use it
    (``concept.path`` and ``prompt.category``).
    """  # fmt: skip
    from gaussedit.concepts.cache import learn_cached
    from gaussedit.concepts.learn import LearnConfig
    from gaussedit.edit.concept_setup import primary_model

    model = primary_model(pipeline, list(overrides))
    options: dict[str, Any] = {"progress": progress} | ({"root": root} if root is not None else {})
    path = learn_cached(model, image, category, LearnConfig(steps=steps), **options)
    return [f"concept.path={toml_value(str(path))}", f"prompt.category={toml_value(category)}"]


@dataclass
class PreparedEdit:
    """A fresh request after its concept, scene and config stages: what :func:`run_request` runs.

    Attributes:
        config: the validated pipeline.
        gaussians: the scene.
        scene_file: the scene's file (a training-output folder's ``point_cloud.ply``).
    """

    config: Any
    gaussians: Any
    scene_file: Path


def prepare_request(request: EditRequest) -> PreparedEdit:
    """Stages 1-3 of a fresh request (see the module docstring)."""
    from gaussedit.edit.config import load_edit_config
    from gaussedit.edit.scene_setup import prepare_edit_scene

    request.check()
    overrides = list(request.overrides)
    if request.image:
        overrides += concept_stage(request.pipeline, request.overrides, request.image, request.category,
                                   steps=request.concept_steps, root=request.concept_root,
                                   progress=request.progress)  # fmt: skip
    scene = prepare_edit_scene(request.scene, request.pipeline, overrides, request.up)
    config = load_edit_config(
        request.pipeline, overrides + scene.overrides, roi=request.roi, prompt=request.prompt, seed=request.seed,
        iterations=request.iterations,
    )  # fmt: skip
    return PreparedEdit(config, scene.gaussians, scene.file)


def edit_plan_for(prepared: PreparedEdit, *, calibrate: bool) -> Any:
    """The :class:`~gaussedit.edit.plan.EditPlan` of a prepared edit (``calibrate``: time a second of work)."""
    from gaussedit.edit.plan import edit_plan
    from gaussedit.registry import Registry

    g = prepared.gaussians
    return edit_plan(prepared.config, Registry(), scene_count=len(g), sh_degree=g.sh_degree, calibrate=calibrate)


def resume_config(run_dir: Path, iterations: int | None, hook_overrides: Sequence[str] = ()) -> Any:
    """The stored config of a run with ``edit.iterations`` replaced (to extend or finish a run) and ``--set
    hooks.*`` applied (hooks observe a run without changing its result, so they may differ on resume)."""
    from gaussedit.config import apply_overrides
    from gaussedit.edit.config import edit_config_from_dict
    from gaussedit.run.checkpoint import resume_checkpoint

    _, data = resume_checkpoint(run_dir)  # the checkpoint run_edit will pick (a damaged newest one is set aside)
    stored = dict(data.state["config"])
    if iterations is not None:
        stored["edit"] = dict(stored["edit"], iterations=iterations)
    stored = apply_overrides(stored, list(hook_overrides))
    return edit_config_from_dict(stored, "--resume")


def run_request(request: EditRequest, *, registry: Any = None) -> Any:
    """Answer ``request``: the :class:`~gaussedit.edit.outputs.EditResult` of its run, or, with ``plan_only``, its
    :class:`~gaussedit.edit.plan.EditPlan`.

    Raises:
        GaussEditError: any user error, before anything is written.
        EditInterrupted: on Ctrl-C, after writing a checkpoint.
    """
    from gaussedit.edit.engine import run_edit
    from gaussedit.edit.plan import check_fits
    from gaussedit.run.folder import check_out_dir

    request.check()
    if request.out and not request.plan_only:  # the output folder first: before any file is read
        check_out_dir(Path(request.out), force=request.force, resuming=bool(request.resume))
    if request.recipe:
        from gaussedit.edit.recipe import recipe_run

        rerun = recipe_run(request.recipe, request.scene, request.out)
        return run_edit(rerun.scene, rerun.config, out_dir=request.out, progress=request.progress, force=request.force,
                        pipeline_label=str(rerun.layer.recipe.get("pipeline") or request.recipe), scene_path=rerun.scene,
                        registry=registry, layer_only=request.layer_only, recipe_models=rerun.models)  # fmt: skip
    if request.resume:
        config = None
        if request.iterations is not None or request.overrides:
            config = resume_config(Path(request.resume), request.iterations, request.overrides)
        return run_edit(request.scene, config, out_dir=request.out, resume=request.resume, progress=request.progress,
                        scene_path=request.scene, registry=registry, layer_only=request.layer_only)  # fmt: skip
    prepared = prepare_request(request)
    if request.plan_only:
        return edit_plan_for(prepared, calibrate=True)
    check_fits(edit_plan_for(prepared, calibrate=False))  # before any model is loaded
    return run_edit(
        prepared.gaussians, prepared.config, out_dir=request.out, progress=request.progress, force=request.force,
        pipeline_label=request.pipeline, scene_path=prepared.scene_file, registry=registry,
        layer_only=request.layer_only,
    )  # fmt: skip
