"""Benchmark of the edit loop: iterations per second and where the time goes.

Two workloads:

* default (issue #4): renders at 128x128, B = 4 views per step, 20k Gaussians in G_e (a cube's surface) over a
  ground plane G_n, the ``mock`` pipeline (CPU renderer, SDS with the 3D mock at its 64x64 model resolution),
  p_local = 0.5. As a baseline measured in the same run, a bare loop doing exactly the same work (same draws,
  renders, SDS calls and Adam steps, from a fresh engine) without the engine's bookkeeping gives the engine's
  overhead as a ratio.
* ``--paper`` (issue #14): the paper's own workload: the shared ``plant.splat`` (113,648 Gaussians) with the ROI
  ``box:-0.15,0.1,-0.15,0.15,0.5,0.15`` (36,578 edited, 77,070 untouched), or, when the shared files are absent,
  a procedural cube on a ground of the same size; the ``mock`` pipeline (up axis as ``gaussedit edit`` detects
  it) at 512x512, B = 4, p_local = 0.5. Each render path of :mod:`gaussedit.edit.rendering` runs in a fresh
  process of its own (``--paths separate,fused``: the path before issue 14, then the default one), from the same
  seed, so that both do the same iterations; it prints it/s, the 1200-iteration time, the split of the loop
  (views, context, render, guidance, backward, optimizer, other), the mean time of a local and of a global step
  and the it/s they give at the pipeline's 50/50 mix, the peak resident set (VmHWM) of each process,
  the speed ratio of the paths, and whether both ended with the same parameter bytes. ``--baseline-tree DIR``
  adds a first column: the same loop run from another source tree (its ``gaussedit`` and ``gaussedit_cpu``
  and its own copy of this script, on the first path of ``--paths``; e.g. the last commit's), so that a change
  of the kernels or the engine is measured against today's code in the same run.

After a warm-up (numba caches, target building) each times ``--iterations`` steps of the engine. The split:

* views: the local/global draw and camera sampling;
* context: the renders of G_n alone that the mock uses as background (global steps; on the fused path only the
  compositing of G_n from the main render's projection);
* render: the step's forward render; backward: the backward pass (the renderer's backward dominates it);
* guidance: the SDS call (the mock renders its target object from the B cameras); optimizer: Adam on G_e.

Children run with ``OMP_WAIT_POLICY=PASSIVE`` unless it is set (as ``benchmarks/render.py``). Prints figures;
asserts nothing.

    .venv/bin/python benchmarks/edit.py [--iterations 30] [--warmup 5] [--quick]
    .venv/bin/python benchmarks/edit.py --paper [--iterations 20] [--warmup 3] [--paths separate,fused] [--repeat 1]
        [--baseline-tree DIR] [--renderer cpu]   # DIR: other sources (e.g. git archive HEAD | tar -x -C DIR)
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

PAPER_SCENE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "splat" / "plant.splat"
PAPER_ROI = "box:-0.15,0.1,-0.15,0.15,0.5,0.15"
PAPER_SIZE, PAPER_BATCH = 512, 4
PHASES = ("views", "context", "render", "guidance", "backward", "optimizer")


def build_engine(size: int, batch: int, n_edit: int, iterations: int):
    from gaussedit.edit import EditEngine, load_edit_config
    from gaussedit.scene.procedural import cube_on_ground

    face = max(2, round((n_edit / 6) ** 0.5))
    scene = cube_on_ground(face_resolution=face)
    config = load_edit_config(
        "mock",
        [
            f"edit.resolution=[{size}, {size}]", f"view_sampler.width={size}", f"view_sampler.height={size}",
            f"edit.batch_size={batch}", "edit.log_every=0", "init.num_points=1000000",
        ],  # fmt: skip
        roi=scene.roi_spec,
        prompt="a red sphere",
        iterations=iterations,
    )
    return EditEngine(scene.gaussians, config)


def build_paper_engine(iterations: int, path: str, renderer: str = "cpu"):
    """The issue-14 workload (see the module docstring), on render path ``path`` with the edit loop's renderer
    ``renderer``; returns (engine, scene label)."""
    from gaussedit.edit import EditEngine, load_edit_config
    from gaussedit.scene.procedural import cube_on_ground

    size = PAPER_SIZE
    overrides = [
        f"edit.resolution=[{size}, {size}]", f"view_sampler.width={size}", f"view_sampler.height={size}",
        f"edit.batch_size={PAPER_BATCH}", "edit.log_every=0", "edit.p_local=0.5", f"renderer.name={renderer}",
    ]  # fmt: skip
    if PAPER_SCENE.is_file():
        from gaussedit.edit.scene_setup import prepare_edit_scene

        prepared = prepare_edit_scene(PAPER_SCENE, "mock", overrides)  # the up axis gaussedit edit would use
        gaussians, roi, label = prepared.gaussians, PAPER_ROI, f"{PAPER_SCENE.name} (shared)"
        overrides = overrides + prepared.overrides
    else:  # the same size: a 278² ground (77,284 untouched) and a cube of 6 x 78² (36,504 edited)
        scene = cube_on_ground(face_resolution=78, ground_spacing=5.0 / 278)
        gaussians, roi, label = scene.gaussians, scene.roi_spec, "procedural cube on ground (plant.splat absent)"
    config = load_edit_config("mock", overrides, roi=roi, prompt="a red sphere", iterations=iterations)
    engine = EditEngine(gaussians, config)
    engine.ctx.renders.path = path
    return engine, label


def time_engine(engine, warmup: int, iterations: int) -> tuple[float, dict[str, float]]:
    for i in range(warmup):
        engine.optimize.iteration(i)
    engine.ctx.timer.seconds.clear()
    t0 = time.perf_counter()
    for i in range(warmup, warmup + iterations):
        engine.optimize.iteration(i)
    return time.perf_counter() - t0, dict(engine.ctx.timer.seconds)


def time_bare_loop(engine, warmup: int, iterations: int) -> float:
    """The same work as the engine's loop (same draws, cameras, renders, SDS calls and Adam groups) written as a
    bare loop without the engine's bookkeeping, on a fresh engine's pieces."""
    from gaussedit.edit.schedule import plan_step
    from gaussedit.edit.views import step_cameras
    from gaussedit.run.streams import iteration_generator

    opt = engine.ctx.optimizer
    t0 = 0.0
    for i in range(warmup + iterations):
        if i == warmup:
            t0 = time.perf_counter()
        g = iteration_generator(engine.ctx.config.seed, i)
        plan = plan_step(engine.ctx.config.edit, i, g, has_regularizer=False)
        cams = step_cameras(engine.ctx, plan.mode, g)
        images, scene = engine.ctx.renders.step(plan.mode, cams, plan.mode == "global", engine.ctx.edit_render_inputs(),
                                                engine.ctx.untouched_act)  # fmt: skip
        context = engine.ctx.context_for(plan.mode, cams, None, scene)
        prompt = engine.ctx.prompts.local if plan.mode == "local" else engine.ctx.prompts.global_
        loss = engine.ctx.guidance(images, prompt, cams, timestep_range=plan.timestep_range, generator=g,
                                   context=context)["loss_sds"]  # fmt: skip
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return time.perf_counter() - t0


def _peak_rss_mb() -> float | None:
    """This process's resident-set high-water mark (VmHWM) in MB, or None off Linux."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def paper_child(path: str, warmup: int, iterations: int, renderer: str = "cpu") -> dict:
    """One render path on the paper workload, in this (fresh) process, set up as the command line sets up its
    own (allocator tuning where the tree has it); returns the figures as a dict."""
    import torch

    import gaussedit

    tuned = False
    # (a --baseline-tree from before the tuning has no allocator.py, and its command line did not tune; the
    # editable install's import finder would still find ours, so the tree's own folder is what is checked)
    if (Path(gaussedit.__file__).parent / "allocator.py").is_file():
        from gaussedit.allocator import tune_allocator

        tuned = tune_allocator()

    engine, label = build_paper_engine(warmup + iterations, path, renderer)
    for i in range(warmup):
        engine.optimize.iteration(i)
    engine.ctx.timer.seconds.clear()
    per_mode: dict[str, list[float]] = {"local": [], "global": []}
    for i in range(warmup, warmup + iterations):
        t0 = time.perf_counter()
        engine.optimize.iteration(i)
        per_mode[engine.ctx.loss_curve["mode"][-1]].append(time.perf_counter() - t0)
    total = sum(map(sum, per_mode.values()))
    seconds = dict(engine.ctx.timer.seconds)
    modes = engine.ctx.loss_curve["mode"][warmup:]
    digest = hashlib.sha256()
    for name in sorted(engine.ctx.params):
        digest.update(engine.ctx.params[name].detach().contiguous().numpy().tobytes())
    return {
        "path": path,
        "scene": label,
        "n_edit": engine.ctx.n_edit,
        "n_untouched": len(engine.ctx.untouched),
        "up_axis": engine.ctx.up_axis,
        "threads": torch.get_num_threads(),
        "iterations": iterations,
        "global_steps": modes.count("global"),
        "seconds": total,
        "phases": {k: seconds.get(f"loop_{k}", 0.0) for k in PHASES},
        "mode_seconds": {k: sum(v) / len(v) if v else None for k, v in per_mode.items()},
        "peak_rss_mb": _peak_rss_mb(),
        "allocator_tuned": tuned,
        "params_sha256": digest.hexdigest(),
    }


def _ms(seconds: float | None) -> str:
    return "n/a" if seconds is None else f"{1000 * seconds:.0f} ms"


def _mix_rate(mode_seconds: dict[str, float | None]) -> float | None:
    """it/s of a run with as many local as global steps (the pipeline's p_local 0.5), from the mean step times."""
    local, global_ = mode_seconds["local"], mode_seconds["global"]
    return None if local is None or global_ is None else 2.0 / (local + global_)


def run_paper(args: argparse.Namespace) -> None:
    env = dict(os.environ)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    runs = {p.strip(): (p.strip(), env) for p in args.paths.split(",") if p.strip()}  # column -> (path, env)
    if args.baseline_tree:  # another source tree (e.g. `git archive HEAD | tar -x -C DIR`), first column
        tree = Path(args.baseline_tree).resolve()
        tree_env = env | {"PYTHONPATH": os.pathsep.join([str(tree), str(tree / "plugins" / "gaussedit-cpu")])}
        script = {"GAUSSEDIT_BENCH_SCRIPT": str(tree / "benchmarks" / "edit.py")}
        first_path = next(iter(runs.values()))[0] if runs else "fused"  # the same render path as the next column
        runs = {"baseline tree": (first_path, tree_env | script)} | runs
    paths = list(runs)
    best: dict[str, dict] = {}
    for _ in range(args.repeat):
        for column, (path, child_env) in runs.items():  # alternating: a load change on shared cores hits all
            script = child_env.get("GAUSSEDIT_BENCH_SCRIPT", __file__)  # the baseline tree runs its own script
            cmd = [sys.executable, script, "--paper-child", path, "--warmup", str(args.warmup),
                   "--iterations", str(args.iterations), "--renderer", args.renderer]  # fmt: skip
            out = subprocess.run(cmd, env=child_env, check=True, capture_output=True, text=True).stdout
            result = json.loads(out.strip().splitlines()[-1])
            if column not in best or result["seconds"] < best[column]["seconds"]:
                best[column] = result
    first = best[paths[0]]
    print(
        f"paper workload: {first['scene']}, ROI {PAPER_ROI if 'shared' in first['scene'] else '(the cube)'}: "
        f"{first['n_edit']} Gaussians in G_e, {first['n_untouched']} in G_n; mock pipeline, "
        f"{PAPER_SIZE}x{PAPER_SIZE}, B={PAPER_BATCH}, p_local 0.5, renderer {args.renderer}, up {first['up_axis']}, "
        f"torch threads {first['threads']}, OMP_WAIT_POLICY={env['OMP_WAIT_POLICY']}"
    )
    print(f"{args.iterations} timed iterations after {args.warmup} warm-up ones ({first['global_steps']} global), "
          f"best of {args.repeat} per path, each path in its own process")  # fmt: skip
    header = f"{'':<26}" + "".join(f"{p:>22}" for p in paths)
    print(header)

    def row(name: str, cells: list[str]) -> None:
        print(f"{name:<26}" + "".join(f"{c:>22}" for c in cells))

    rate = {p: best[p]["iterations"] / best[p]["seconds"] for p in paths}
    row("it/s (timed window)", [f"{rate[p]:.2f}" for p in paths])
    for mode in ("local", "global"):
        row(f"  one {mode} step", [_ms(best[p]["mode_seconds"][mode]) for p in paths])
    mix = {p: _mix_rate(best[p]["mode_seconds"]) for p in paths}
    row("it/s at p_local 0.5", [f"{mix[p]:.2f}" if mix[p] else "n/a" for p in paths])
    row("1200 iterations", [f"{1200 / (mix[p] or rate[p]) / 60:.1f} min" for p in paths])
    for phase in PHASES:
        cells = []
        for p in paths:
            s, total = best[p]["phases"][phase], best[p]["seconds"]
            cells.append(f"{1000 * s / best[p]['iterations']:.0f} ms ({100 * s / total:.0f}%)")
        row(f"  {phase} (ms/it)", cells)
    other = {p: best[p]["seconds"] - sum(best[p]["phases"].values()) for p in paths}
    row("  other (ms/it)", [f"{1000 * other[p] / best[p]['iterations']:.0f} ms" for p in paths])
    row("allocator tuned", ["yes" if best[p].get("allocator_tuned") else "no" for p in paths])
    row("peak RSS (VmHWM)", [f"{best[p]['peak_rss_mb']:.0f} MB" if best[p]["peak_rss_mb"] else "n/a" for p in paths])
    if len(paths) > 1:
        new = paths[-1]
        ratios = ", ".join(f"{new} / {p}: {rate[new] / rate[p]:.2f}x" for p in paths[:-1])
        if all(mix.values()):
            ratios += " (at p_local 0.5: " + ", ".join(f"{mix[new] / mix[p]:.2f}x" for p in paths[:-1]) + ")"
        print(f"speed {ratios}")
        same = ", ".join(
            f"{new} = {p}: {'yes' if best[p]['params_sha256'] == best[new]['params_sha256'] else 'NO'}"
            for p in paths[:-1]
        )
        print(f"same parameter bytes after the timed iterations: {same}")
    if args.baseline_tree:
        print(f"baseline tree: {Path(args.baseline_tree).resolve()} (its own gaussedit and gaussedit_cpu sources)")


def run_default(args: argparse.Namespace) -> None:
    import torch

    from gaussedit.allocator import tune_allocator

    tune_allocator()  # as the command line does
    engine = build_engine(args.size, args.batch, args.gaussians, args.warmup + args.iterations)
    print(
        f"edit loop: {engine.ctx.n_edit} Gaussians in G_e, {len(engine.ctx.untouched)} in G_n, {args.size}x{args.size}, "
        f"B={args.batch}, renderer {engine.ctx.config.renderer.name}, guidance sds/{engine.ctx.config.guidance.params['model']}"
        f", torch threads {torch.get_num_threads()}, render path {engine.ctx.renders.path}"
    )
    total, s = time_engine(engine, args.warmup, args.iterations)
    rendering = s.get("loop_render", 0) + s.get("loop_backward", 0) + s.get("loop_context", 0)
    guidance = s.get("loop_guidance", 0)
    optimizer = s.get("loop_optimizer", 0)
    other = total - rendering - guidance - optimizer
    print(f"engine: {args.iterations / total:.2f} it/s ({1000 * total / args.iterations:.1f} ms per iteration)")
    print(f"{'phase':<40}{'ms/it':>10}{'share':>9}")
    rows = [
        ("rendering (fwd + bwd + G_n context)", rendering),
        ("  forward renders", s.get("loop_render", 0)),
        ("  backward (renderer bwd, SDS resize)", s.get("loop_backward", 0)),
        ("  G_n context renders (global steps)", s.get("loop_context", 0)),
        ("guidance (SDS + mock target renders)", guidance),
        ("optimizer (Adam)", optimizer),
        ("everything else", other),
        ("  camera sampling, local/global draw", s.get("loop_views", 0)),
    ]
    for name, seconds in rows:
        print(f"{name:<40}{1000 * seconds / args.iterations:>10.2f}{100 * seconds / total:>8.1f}%")
    bare = time_bare_loop(build_engine(args.size, args.batch, args.gaussians, args.warmup + args.iterations),
                          args.warmup, args.iterations)  # fmt: skip
    print(f"baseline bare loop (same work, no engine): {args.iterations / bare:.2f} it/s; "
          f"engine / bare = {bare / total:.3f}x speed")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=None, help="timed iterations (30; --paper: 20)")
    parser.add_argument("--warmup", type=int, default=None, help="warm-up iterations (5; --paper: 3)")
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--batch", type=int, default=4)
    parser.add_argument("--gaussians", type=int, default=20_000, help="Gaussians in G_e")
    parser.add_argument("--quick", action="store_true", help="10 timed iterations")
    parser.add_argument("--paper", action="store_true", help="the paper workload, render paths compared (issue 14)")
    parser.add_argument("--paths", default="separate,fused", help="--paper: render paths, the baseline first")
    parser.add_argument("--repeat", type=int, default=1, help="--paper: runs per path (alternating); best is kept")
    parser.add_argument("--baseline-tree", metavar="DIR", help="--paper: also time the loop of another source tree "
                        "(e.g. today's code: git archive HEAD | tar -x -C DIR), as the first column")
    parser.add_argument("--renderer", default="cpu", help="--paper: the edit loop's renderer (e.g. gsplat on CUDA)")
    parser.add_argument("--paper-child", metavar="PATH", help=argparse.SUPPRESS)
    args = parser.parse_args()
    paper = args.paper or args.paper_child
    if args.iterations is None:
        args.iterations = 20 if paper else 30
    if args.warmup is None:
        args.warmup = 3 if paper else 5
    if args.quick:
        args.iterations, args.warmup = (5, 2) if paper else (10, 3)
    if args.paper_child:
        print(json.dumps(paper_child(args.paper_child, args.warmup, args.iterations, args.renderer)))
    elif args.paper:
        run_paper(args)
    else:
        run_default(args)


if __name__ == "__main__":
    main()
