"""``gaussedit edit`` (edit a scene with a pipeline) and ``gaussedit demo`` (the built-in demo edit).

Exit codes: 0 done; 1 a plugin (hook or component) raised (one line naming it; report.json has status "failed",
the checkpoint resumes; docs/hooks.md); 2 user error (one line on stderr, nothing written); 130 interrupted by
Ctrl-C (a checkpoint is written and the line says how to continue with ``--resume``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from gaussedit.errors import GaussEditError
from gaussedit.scene.up_axis import UP_CHOICES

logger = logging.getLogger(__name__)

EXIT_INTERRUPTED = 130
DEMO_OUT = "demo-output"
DEMO_PROMPT = "a red sphere"
DEMO_ITERATIONS = 1200
DEMO_REFINE = 100


def register(sub: argparse._SubParsersAction) -> None:
    _register_edit(sub)
    _register_demo(sub)


def _register_edit(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "edit",
        help="edit the Gaussians inside a region of a scene towards a prompt",
        description="Edit a scene with GaussEdit's adaptive global-local SDS loop. PIPELINE is a TOML file or a "
        "built-in pipeline name (e.g. 'mock': CPU renderer + mock guidance). SPEC is box:XMIN,YMIN,ZMIN,XMAX,YMAX,"
        "ZMAX, sphere:CX,CY,CZ,R or obb:CX,CY,CZ,HX,HY,HZ,QW,QX,QY,QZ in scene coordinates. Writes DIR/edited.ply, "
        "before.png, after.png, turntable.mp4 (before | after), report.json and checkpoints/. See docs/editing.md.",
    )
    p.add_argument("scene", nargs="?", help="input scene (.ply, .compressed.ply, .splat, .spz, .sog) or 3DGS "
                   "training-output folder (its newest point_cloud/iteration_N); optional with --resume")
    p.add_argument("--config", "-c", metavar="PIPELINE", help="pipeline TOML file or built-in pipeline name")
    p.add_argument("--roi", metavar="SPEC", help="region to edit (overrides the pipeline's roi)")
    p.add_argument("--prompt", "-p", metavar="TEXT", help='object description, e.g. "a red sphere" (prompt.object)')
    p.add_argument("--seed", type=int, help="random seed (overrides the pipeline's seed)")
    p.add_argument("--iterations", "-n", type=int, help="optimisation steps (overrides edit.iterations)")
    p.add_argument("--up", choices=UP_CHOICES, help="world up axis of the training views, previews and turntable "
                   "(default auto: the pipeline's up_axis if set, else the scene's cameras, else estimated)")
    p.add_argument("--out", "-o", metavar="DIR", help="output folder (must be new or empty unless --force)")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="override any pipeline key, e.g. --set edit.lr.means=0.002 (repeatable); with --resume only hooks.* keys, "
        "e.g. --set hooks.NAME.enabled=false",
    )  # fmt: skip
    p.add_argument(
        "--image", metavar="PATH",
        help="image prompt: learn a concept token from this reference image (or folder of images) with the "
        "pipeline's model, cached, then edit with it; needs --category, the prompt names it as prompt.concept_token",
    )  # fmt: skip
    p.add_argument("--category", metavar="WORD", help='category word of the image prompt, e.g. "horse"')
    p.add_argument("--concept-steps", type=int, default=250, metavar="N", help="learning steps for --image (250)")
    p.add_argument(
        "--resume", metavar="DIR",
        help="continue the run in DIR from its newest good checkpoint (a damaged newer one is renamed *.damaged, "
        "with a warning), or from exactly the checkpoint FILE given",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="write into a non-empty --out folder")
    p.add_argument(
        "--plan", action="store_true",
        help="print the expected peak memory and time (per iteration and in all) from the models' shapes and a "
        "one-second calibration, without loading any model or writing anything; exit 2 if it cannot fit",
    )  # fmt: skip
    p.set_defaults(func=run_edit_command)


def _register_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="edit the built-in demo scene (a cube on a ground plane -> 'a red sphere') with mock guidance",
        description="Build a procedural scene (a cube on a checkerboard ground plane), edit the cube into "
        f"'{DEMO_PROMPT}' with the built-in 'mock' pipeline (CPU renderer, mock guidance, no downloads), and write "
        "input.ply, edited.ply, before.png, after.png, turntable.mp4, report.json and checkpoints/ to --out. It runs "
        f"all three stages: initialization, the SDS loop, then {DEMO_REFINE} texture-refinement steps (see docs/refine.md).",
    )
    p.add_argument("--out", "-o", default=DEMO_OUT, metavar="DIR", help=f"output folder (default {DEMO_OUT})")
    p.add_argument(
        "--iterations", "-n", type=int, default=DEMO_ITERATIONS,
        help=f"optimisation steps (default {DEMO_ITERATIONS}; the timestep range narrows half-way)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--prompt", "-p", default=DEMO_PROMPT, metavar="TEXT", help=f"default {DEMO_PROMPT!r}")
    p.add_argument("--force", action="store_true", help="write into a non-empty --out folder")
    p.set_defaults(func=run_demo_command)


def _interrupted(command: str, exc: BaseException) -> int:
    from gaussedit.edit import EditInterrupted

    message = exc.message if isinstance(exc, EditInterrupted) else "interrupted"
    print(f"gaussedit {command}: {message}", file=sys.stderr)
    return EXIT_INTERRUPTED


def run_edit_command(args: argparse.Namespace) -> int:
    from gaussedit.edit import EditInterrupted, load_edit_config, run_edit
    from gaussedit.edit.scene_setup import prepare_edit_scene

    quiet = bool(getattr(args, "quiet", False))
    if args.resume:
        not_hooks = [item for item in args.overrides if not item.strip().startswith("hooks.")]
        conflicting = [
            flag for flag, value in (("--config", args.config), ("--roi", args.roi), ("--prompt", args.prompt),
                                     ("--seed", args.seed), ("--set", not_hooks), ("--force", args.force),
                                     ("--image", args.image), ("--category", args.category), ("--up", args.up))
            if value
        ]  # fmt: skip
        if conflicting:
            raise GaussEditError(
                f"--resume continues a run with its stored pipeline; drop {', '.join(conflicting)} "
                "(only SCENE, --iterations, --out and --set hooks.* may be given)"
            )
        config = None
        if args.iterations is not None or args.overrides:
            config = _resume_config(Path(args.resume), args.iterations, args.overrides)
        try:
            result = run_edit(
                args.scene, config, out_dir=args.out, resume=args.resume, progress=not quiet,
                scene_path=args.scene,
            )  # fmt: skip
        except EditInterrupted as exc:
            return _interrupted("edit", exc)
    else:
        needed = (("SCENE", args.scene), ("--config", args.config)) + (() if args.plan else (("--out", args.out),))
        missing = [flag for flag, value in needed if not value]
        if missing:
            raise GaussEditError(
                f"missing {', '.join(missing)}: usage is gaussedit edit SCENE --config PIPELINE --roi SPEC "
                "--prompt TEXT --out DIR (or gaussedit edit --resume DIR)"
            )
        overrides = list(args.overrides)
        if args.image or args.category:
            overrides += _image_prompt(args, quiet)
        scene = prepare_edit_scene(args.scene, args.config, overrides, args.up)  # up axis, cameras (edit/up_axis.py)
        config = load_edit_config(
            args.config, overrides + scene.overrides, roi=args.roi, prompt=args.prompt, seed=args.seed,
            iterations=args.iterations,
        )  # fmt: skip
        if args.plan:
            return _print_plan(config, scene.gaussians)
        _check_plan(config, scene.gaussians)
        try:
            result = run_edit(
                scene.gaussians, config, out_dir=args.out, progress=not quiet, force=args.force,
                pipeline_label=args.config, scene_path=scene.file,
            )  # fmt: skip
        except EditInterrupted as exc:
            return _interrupted("edit", exc)
    _log_done(result)
    return 0


def _plan(config, gaussians, calibrate: bool):
    from gaussedit.edit.plan import edit_plan
    from gaussedit.registry import Registry

    return edit_plan(config, Registry(), scene_count=len(gaussians), sh_degree=gaussians.sh_degree,
                     calibrate=calibrate)  # fmt: skip


def _print_plan(config, gaussians) -> int:
    """``--plan``: the table on stdout; exit 0 when it fits, else one line on stderr and exit 2."""
    plan = _plan(config, gaussians, calibrate=True)
    print("\n".join(plan.lines()))
    if plan.fits:
        return 0
    if plan.can_fit:
        print("gaussedit edit: the expected peak is above the free memory; the run will lower its UNet chunks and "
              "checkpoint the twin to fit, or set: " + "; ".join(plan.options()[:3]), file=sys.stderr)  # fmt: skip
        return 0
    print(f"gaussedit edit: this edit cannot fit in {plan.available_bytes / 2**30:.1f} GiB; set: "
          + "; ".join(plan.options()[:3]), file=sys.stderr)  # fmt: skip
    return 2


def _check_plan(config, gaussians) -> None:
    """Refuse, before any model is loaded, an edit that cannot fit in the memory this machine has free."""
    from gaussedit.edit.plan import check_fits

    check_fits(_plan(config, gaussians, calibrate=False))


def _image_prompt(args: argparse.Namespace, quiet: bool) -> list[str]:
    """``--set`` overrides that use the concept learned (or cached) from ``--image`` for ``--category``."""
    from gaussedit.concepts.cache import learn_cached
    from gaussedit.concepts.learn import LearnConfig
    from gaussedit.edit.concept_setup import primary_model

    if not (args.image and args.category):
        raise GaussEditError("--image and --category go together: pass both (e.g. --image ref.png --category horse)")
    model = primary_model(args.config, args.overrides)
    path = learn_cached(model, args.image, args.category, LearnConfig(steps=args.concept_steps), progress=not quiet)
    return [f"concept.path={str(path)!r}", f"prompt.category={args.category!r}"]


def _resume_config(run_dir: Path, iterations: int | None, hook_overrides: list[str] = ()):
    """The stored config of a run with ``edit.iterations`` replaced (to extend or finish a run) and ``--set
    hooks.*`` applied (hooks observe a run without changing its result, so they may differ on resume)."""
    from gaussedit.config import apply_overrides
    from gaussedit.edit import edit_config_from_dict
    from gaussedit.run.checkpoint import resume_checkpoint

    _, data = resume_checkpoint(run_dir)  # the checkpoint run_edit will pick (a damaged newest one is set aside)
    stored = dict(data.state["config"])
    if iterations is not None:
        stored["edit"] = dict(stored["edit"], iterations=iterations)
    stored = apply_overrides(stored, hook_overrides)
    return edit_config_from_dict(stored, "--resume")


def _log_done(result) -> None:
    if result.out_dir is None:
        return
    out = result.out_dir
    names = [n for n in ("edited.ply", "before.png", "after.png", "turntable.mp4") if (out / n).is_file()]
    logger.info("wrote %s and %s", ", ".join(str(out / n) for n in names), out / "report.json")


def demo_config(iterations: int, seed: int, prompt: str, roi: str):
    """The demo's pipeline: built-in ``mock`` with the timestep milestone at half the iterations and all three stages
    (``DEMO_REFINE`` texture-refinement steps after the SDS loop)."""
    from gaussedit.edit import load_edit_config

    if iterations < 1:
        raise GaussEditError(f"--iterations must be at least 1, got {iterations}")
    milestone = max(1, iterations // 2)
    return load_edit_config(
        "mock",
        [f"edit.timesteps.milestones=[{milestone}]", "edit.checkpoint_every=100", f"refine.iterations={DEMO_REFINE}"],
        roi=roi,
        prompt=prompt,
        seed=seed,
        iterations=iterations,
    )


def run_demo_command(args: argparse.Namespace) -> int:
    from gaussedit.edit import EditEngine, EditInterrupted, check_out_dir
    from gaussedit.io import save_scene
    from gaussedit.run.folder import clean_out_dir
    from gaussedit.scene.procedural import cube_on_ground

    t0 = time.perf_counter()
    out = Path(args.out)
    demo = cube_on_ground()
    config = demo_config(args.iterations, args.seed, args.prompt, demo.roi_spec)
    check_out_dir(out, force=args.force)
    input_path = out / "input.ply"
    engine = EditEngine(
        demo.gaussians, config, out_dir=out, scene_path=input_path, pipeline_label="built-in pipeline 'mock' (demo)",
        progress=not getattr(args, "quiet", False),
    )  # fmt: skip
    if args.force:
        clean_out_dir(out)
    out.mkdir(parents=True, exist_ok=True)
    save_scene(demo.gaussians, input_path)
    logger.info(
        "demo: %d Gaussians (cube %d, ground %d), ROI %s, prompt %r, %d iterations",
        len(demo.gaussians), demo.n_object, demo.n_ground, demo.roi_spec, args.prompt, args.iterations,
    )  # fmt: skip
    try:
        result = engine.run()
    except EditInterrupted as exc:
        return _interrupted("demo", exc)
    logger.info("demo finished in %.1f s; outputs in %s", time.perf_counter() - t0, result.out_dir)
    _log_done(result)
    return 0
