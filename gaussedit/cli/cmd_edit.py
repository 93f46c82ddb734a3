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

from gaussedit.edit.request import DEFAULT_CONCEPT_STEPS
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
        "layer.safetensors (the edit as a layer: gaussedit layers), before.png, after.png, turntable.mp4 (before | "
        "after), report.json and checkpoints/. See docs/editing.md.",
    )
    p.add_argument("scene", nargs="?", help="input scene (.ply, .compressed.ply, .splat, .spz, .sog) or 3DGS "
                   "training-output folder (its newest point_cloud/iteration_N); optional with --resume")
    p.add_argument("--config", "-c", metavar="PIPELINE", help="pipeline TOML file or built-in pipeline name")
    p.add_argument("--roi", metavar="SPEC", help="region to edit (overrides the pipeline's roi): box:..., "
                   "sphere:..., obb:... or select:FILE (gaussedit select)")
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
    p.add_argument("--concept-steps", type=int, default=DEFAULT_CONCEPT_STEPS, metavar="N",
                   help=f"learning steps for --image ({DEFAULT_CONCEPT_STEPS})")
    p.add_argument(
        "--resume", metavar="DIR",
        help="continue the run in DIR from its newest good checkpoint (a damaged newer one is renamed *.damaged, "
        "with a warning), or from exactly the checkpoint FILE given",
    )  # fmt: skip
    p.add_argument("--recipe", metavar="LAYER", help="rerun the edit a layer file records (its pipeline, prompts, "
                   "seed, region and models; SCENE defaults to the recorded scene): the same edited.ply bytes")
    p.add_argument("--layer-only", action="store_true",
                   help="write the edit as layer.safetensors only, not the whole edited.ply (gaussedit layers apply)")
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
    """Parse the flags into an :class:`~gaussedit.edit.request.EditRequest` and hand it over."""
    from gaussedit.edit import EditInterrupted
    from gaussedit.edit.request import EditRequest, run_request

    request = EditRequest(
        scene=args.scene, pipeline=args.config, out=args.out, roi=args.roi, prompt=args.prompt, seed=args.seed,
        iterations=args.iterations, up=args.up, overrides=list(args.overrides), image=args.image,
        category=args.category, concept_steps=args.concept_steps, resume=args.resume, force=args.force,
        plan_only=args.plan, progress=not getattr(args, "quiet", False), recipe=args.recipe,
        layer_only=args.layer_only,
    )  # fmt: skip
    try:
        answer = run_request(request)
    except EditInterrupted as exc:
        return _interrupted("edit", exc)
    if request.plan_only:
        return _print_plan(answer)
    _log_done(answer)
    return 0


def _print_plan(plan) -> int:
    """``--plan``: the table on stdout; exit 0 when it fits, else one line on stderr and exit 2."""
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
