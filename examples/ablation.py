"""The paper's Table 3 ablations on one scene: full, w/o initialization, local-only, w/o regularization,
w/o refinement, each measured with CLIP directional similarity and DINO similarity.

With the defaults everything is a mock (the built-in cube-on-ground scene, the ``mock-janus`` guidance with the
``mock-multiview`` category-guided regulariser, SDEdit targets from the same mock, and the ``mock-encoders``
metrics), so it runs anywhere in a few minutes; pass ``--pipeline`` and ``--encoders`` files to use real models.

Each row is one edit in ``OUT/<row>/``. Rows are resumable: a row whose ``report.json`` exists is read back, a row
with checkpoints continues from its newest one, so an interrupted run picks up where it stopped. Same seed, same
table.

    .venv/bin/python examples/ablation.py [--out ablation-output] [--iterations 300] [--refine 60] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ROWS = {
    "full": [],
    "w/o initialization": ["init.enabled=false"],
    "local-only": ["edit.p_local=1.0"],
    "w/o regularization": ["regularizer=false"],
    "w/o refinement": ["refine.iterations=0"],
}
"""Table 3's rows: the pipeline overrides that switch one stage off (docs/editing.md, "ablation switches")."""

PROMPT = "a green V* sphere"
ORIGINAL_PROMPT = "a blue cube"


def refiner_override(model: str) -> str:
    return (
        "refiner={name = 'sdedit', model = '" + model + "', cfg_scale = 1.0, strength = 0.5, steps = 20, "
        "model_params = {renderer = 'cpu', resolution = [64, 64]}}"
    )


def run_row(name: str, overrides: list[str], args: argparse.Namespace, scene, roi: str) -> dict:
    from gaussedit.edit import load_edit_config, run_edit
    from gaussedit.run.folder import list_checkpoints

    out = Path(args.out) / name.replace("/", "").replace(" ", "-")
    report_file = out / "report.json"
    if report_file.is_file():
        return json.loads(report_file.read_text())
    base = [
        f"refine.iterations={args.refine}",
        "edit.preview.views=4",
        f"edit.timesteps.milestones=[{args.iterations // 2}]",
    ]
    if args.pipeline is None:
        base.append(refiner_override("mock-janus"))
    config = load_edit_config(
        args.pipeline or "mock-janus", base + overrides, roi=roi, prompt=PROMPT, seed=args.seed,
        iterations=args.iterations,
    )  # fmt: skip
    if out.is_dir() and list_checkpoints(out):
        result = run_edit(None, config, resume=out)
    else:
        result = run_edit(scene, config, out_dir=out, force=True, scene_path=Path(args.out) / "scene.ply")
    return result.report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="ablation-output", help="folder of the rows' runs (resumable)")
    parser.add_argument("--iterations", type=int, default=300, help="SDS iterations per row")
    parser.add_argument("--refine", type=int, default=60, help="refinement steps (0 in the w/o refinement row)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--views", type=int, default=8, help="evaluation views")
    parser.add_argument("--pipeline", help="a pipeline file with your models (default: mock-janus + SDEdit)")
    parser.add_argument("--encoders", help="an encoders file (default: the built-in mock-encoders)")
    args = parser.parse_args()

    from gaussedit.evaluation import evaluate_scenes
    from gaussedit.io import load_scene, save_scene
    from gaussedit.scene.procedural import cube_on_ground

    demo = cube_on_ground()
    Path(args.out).mkdir(parents=True, exist_ok=True)
    scene_file = Path(args.out) / "scene.ply"
    if not scene_file.is_file():
        save_scene(demo.gaussians, scene_file)
    original = load_scene(scene_file)
    from gaussedit.scene.roi import parse_roi

    roi = parse_roi(demo.roi_spec)
    table = []
    for name, overrides in ROWS.items():
        report = run_row(name, overrides, args, original, demo.roi_spec)
        edited = load_scene(Path(args.out) / name.replace("/", "").replace(" ", "-") / "edited.ply")
        figures = evaluate_scenes(
            original, edited, prompt_original=ORIGINAL_PROMPT, prompt_edit=PROMPT.replace("V* ", ""),
            views=args.views, encoders=args.encoders, center=roi.center.float(), radius=3.2 * roi.radius_scale,
        )  # fmt: skip
        table.append((name, figures, report))

    print(f"Table 3 ablations ({args.iterations} SDS iterations, {args.refine} refinement steps, seed {args.seed})")
    print(f"{'row':<22} {'CLIP dir. x100':>15} {'DINO sim.':>10} {'janus views':>12}")
    for name, figures, report in table:
        clip = figures["clip_directional"]["mean"]
        dino = figures["dino"]["mean"]
        janus = (report.get("evaluation") or {}).get("janus", {}).get("mean_views_with_marker")
        clip_text = "undefined" if clip is None else f"{100 * clip:.2f}"
        janus_text = "-" if janus is None else f"{janus:.2f}"
        print(f"{name:<22} {clip_text:>15} {dino:>10.4f} {janus_text:>12}")


if __name__ == "__main__":
    main()
