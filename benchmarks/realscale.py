"""Benchmark of SDS at real size (issue 20): one iteration split into its parts, per route, in one run.

    .venv/bin/python benchmarks/realscale.py EXPORT [--routes today,exact,int8,tiny,tiny-int8] [--batch 1]
        [--size 512] [--warmup 1] [--iterations 1] [--baseline-tree DIR] [--threads 0]

EXPORT is a full-size Stable Diffusion 1.5 export (``examples/export/export_sd15.py --random-weights`` builds
one from diffusers' classes with random weights; docs/models.md). Each route runs in a fresh process of its own,
from the same seed, and edits the same scene with ``sd-onnx`` as the SDS guidance (no regulariser), global and
local steps mixed as the paper does (p_local = 0.5), CFG on (scale 100), ``edit.resolution`` = the model's:

* ``today``: the code before issue 20 (``--baseline-tree DIR``: its ``gaussedit`` and ``gaussedit_onnx``; e.g.
  ``git archive 4155bc3~1 | tar -x -C DIR``), its defaults (the twin stored, one UNet call);
* ``exact``: this tree's defaults (fused twin, UNet chunks from the memory budget, checkpointing when needed);
* ``int8``: ``unet_quantization = "int8"`` (made once into the cache; the quantization time is not counted);
* ``tiny``: ``vae_gradient = "tiny"``, distilled at the start (its time is reported apart: cached after);
* ``tiny-int8``: both.

For each it prints the seconds of one iteration (mean of ``--iterations`` after ``--warmup``) split into UNet
(all denoiser calls), codec forward, codec backward (from the first gradient at the latents to the last at the
images), render, render backward, optimizer and other; the peak resident set of the process (VmHWM), the load
time, the projected time of 1200 iterations and the speed ratio to the first route. Prints figures; asserts
nothing. Children run with ``OMP_WAIT_POLICY=PASSIVE`` unless it is set.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_SCENE = ROOT / ".." / "shared" / "data" / "splat" / "plant.splat"
PAPER_ROI = "box:-0.15,0.1,-0.15,0.15,0.5,0.15"
ROUTES = {
    "today": {},
    "exact": {},
    "int8": {"unet_quantization": "int8"},
    "tiny": {"vae_gradient": "tiny"},
    "tiny-int8": {"vae_gradient": "tiny", "unet_quantization": "int8"},
}
PARTS = ("unet", "codec_forward", "codec_backward", "render", "render_backward", "optimizer", "other")


def _toml_value(value) -> str:
    return json.dumps(value) if not isinstance(value, bool) else ("true" if value else "false")


def pipeline_toml(export: str, size: int, batch: int, params: dict, threads: int) -> str:
    model = {"path": export, **params}
    if threads:
        model["intra_op_threads"] = threads
    lines = ["seed = 0", 'device = "cpu"', "[renderer]", 'name = "cpu"', "[guidance]", 'name = "sds"',
             'model = "sd-onnx"', "cfg_scale = 100.0", "[guidance.model_params]"]  # fmt: skip
    lines += [f"{k} = {_toml_value(v)}" for k, v in model.items()]
    lines += ["[view_sampler]", 'name = "orbit"', f"width = {size}", f"height = {size}", "[init]",
              "num_points = 50000", "[edit]", f"batch_size = {batch}", "p_local = 0.5",
              f"resolution = [{size}, {size}]", "scene_context = false", "log_every = 0", "[refine]",
              "iterations = 0"]  # fmt: skip
    return "\n".join(lines) + "\n"


def child(args: argparse.Namespace) -> None:
    import torch

    from gaussedit.edit import EditEngine, load_edit_config
    from gaussedit.io import load_scene
    from gaussedit.scene.procedural import cube_on_ground

    if args.threads:
        torch.set_num_threads(args.threads)
    if PAPER_SCENE.is_file():
        scene, roi = load_scene(PAPER_SCENE), PAPER_ROI
    else:
        made = cube_on_ground(face_resolution=60)
        scene, roi = made.gaussians, made.roi_spec
    params = json.loads(args.params)
    with tempfile.TemporaryDirectory() as tmp:
        toml = Path(tmp) / "realscale.toml"
        toml.write_text(pipeline_toml(args.export, args.size, args.batch, params, args.threads))
        config = load_edit_config(str(toml), [], roi=roi, prompt="a red horse", iterations=args.warmup + args.iterations)
        start = time.perf_counter()
        engine = EditEngine(scene, config)
        load = time.perf_counter() - start
    ctx = getattr(engine, "ctx", engine)  # trees before the run context kept the state on the engine
    iteration = getattr(engine, "optimize", engine).iteration
    model = ctx.guidance.model
    times = {p: 0.0 for p in PARTS}
    stamps: dict[str, float] = {}
    predict, encode = model.denoiser.predict_noise, model.codec.encode

    def timed_predict(*a, **k):
        t0 = time.perf_counter()
        try:
            return predict(*a, **k)
        finally:
            times["unet"] += time.perf_counter() - t0

    def stamp(name: str, first: bool = False):
        def hook(grad) -> None:
            if not (first and name in stamps):
                stamps[name] = time.perf_counter()

        return hook

    def timed_encode(images):
        if images.requires_grad:
            images.register_hook(stamp("images"))
        t0 = time.perf_counter()
        latents = encode(images)
        times["codec_forward"] += time.perf_counter() - t0
        if latents.requires_grad:
            latents.register_hook(stamp("latents", first=True))
        return latents

    model.denoiser.predict_noise, model.codec.encode = timed_predict, timed_encode
    adaptation = 0.0
    if hasattr(ctx, "adaptation"):
        from gaussedit.edit.adapt import adapt_codecs

        t0 = time.perf_counter()
        ctx.adaptation = adapt_codecs(ctx)
        adaptation = time.perf_counter() - t0
    for i in range(args.warmup):
        iteration(i)
    for p in PARTS:
        times[p] = 0.0
    phases = ("loop_render", "loop_backward", "loop_optimizer")
    before = {k: ctx.timer.seconds.get(k, 0.0) for k in phases}
    codec_backward = 0.0
    t_all = time.perf_counter()
    for i in range(args.warmup, args.warmup + args.iterations):
        stamps.clear()
        iteration(i)
        if "images" in stamps and "latents" in stamps:
            codec_backward += stamps["images"] - stamps["latents"]
    total = time.perf_counter() - t_all
    spent = {k: ctx.timer.seconds.get(k, 0.0) - before[k] for k in phases}
    n = args.iterations
    times["render"] = spent["loop_render"]
    times["codec_backward"] = codec_backward
    times["render_backward"] = max(0.0, spent["loop_backward"] - codec_backward)
    times["optimizer"] = spent["loop_optimizer"]
    times["other"] = max(0.0, total - sum(times[p] for p in PARTS if p != "other"))
    try:
        from gaussedit.memory import process_peak_rss

        peak = process_peak_rss()
    except ImportError:  # a baseline tree before gaussedit.memory
        import resource

        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print("REALSCALE " + json.dumps({
        "iteration_s": total / n, "parts_s": {p: times[p] / n for p in PARTS}, "peak_gib": peak / 2**30,
        "load_s": load, "adaptation_s": adaptation, "adaptation": getattr(ctx, "adaptation", {}),
    }))  # fmt: skip


def run_route(name: str, args: argparse.Namespace) -> dict | None:
    env = dict(os.environ)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    if name == "today":
        if not args.baseline_tree:
            print("today: skipped (give --baseline-tree DIR with the code before issue 20)")
            return None
        tree = Path(args.baseline_tree).resolve()
        env["PYTHONPATH"] = os.pathsep.join([str(tree), str(tree / "plugins" / "gaussedit-onnx"),
                                             str(tree / "plugins" / "gaussedit-cpu")])  # fmt: skip
    command = [sys.executable, __file__, args.export, "--child", "--params", json.dumps(ROUTES[name]),
               "--batch", str(args.batch), "--size", str(args.size), "--warmup", str(args.warmup),
               "--iterations", str(args.iterations), "--threads", str(args.threads)]  # fmt: skip
    start = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    line = next((x for x in done.stdout.splitlines() if x.startswith("REALSCALE ")), None)
    if done.returncode or line is None:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        print(f"{name}: failed (exit {done.returncode}): {' | '.join(tail)}")
        return None
    result = json.loads(line.removeprefix("REALSCALE "))
    result["wall_s"] = time.perf_counter() - start
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("export", help="a full-size SD 1.5 export folder")
    parser.add_argument("--routes", default="today,exact,int8,tiny,tiny-int8")
    parser.add_argument("--batch", type=int, default=1, help="views per step (the paper: 4)")
    parser.add_argument("--size", type=int, default=512, help="render and model resolution")
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--iterations", type=int, default=1)
    parser.add_argument("--baseline-tree", metavar="DIR", help="the code before issue 20, for the 'today' route")
    parser.add_argument("--threads", type=int, default=0, help="torch and onnxruntime threads (0: their defaults)")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--params", default="{}", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    routes = [r.strip() for r in args.routes.split(",") if r.strip()]
    unknown = [r for r in routes if r not in ROUTES]
    if unknown:
        parser.error(f"unknown route(s) {unknown}; choose from {', '.join(ROUTES)}")
    print(f"export {args.export}; {args.size}², batch {args.batch}, CFG; warm-up {args.warmup}, timed "
          f"{args.iterations}; scene {'plant.splat' if PAPER_SCENE.is_file() else 'procedural cube'}")  # fmt: skip
    results = {}
    for name in routes:
        result = run_route(name, args)
        if result is None:
            continue
        results[name] = result
        parts = "  ".join(f"{p} {result['parts_s'][p]:.1f}" for p in PARTS)
        extra = f"; adaptation {result['adaptation_s']:.0f} s" if result["adaptation_s"] > 0.5 else ""
        print(f"{name:>10}: {result['iteration_s']:7.1f} s/it  [{parts}]  peak {result['peak_gib']:.2f} GiB  "
              f"load {result['load_s']:.0f} s{extra}", flush=True)  # fmt: skip
    if not results:
        return
    base_name = next(iter(results))
    base = results[base_name]["iteration_s"]
    print(f"\n{'route':>10} {'s/it':>8} {'1200 it':>10} {'x ' + base_name:>10} {'peak GiB':>9}")
    for name, r in results.items():
        hours = r["iteration_s"] * 1200 / 3600
        print(f"{name:>10} {r['iteration_s']:8.1f} {hours:8.1f} h {base / r['iteration_s']:10.2f} {r['peak_gib']:9.2f}")
    for name, r in results.items():
        for role, figures in (r.get("adaptation") or {}).items():
            print(f"{name}: {role} tiny encoder: {json.dumps(figures)}")


if __name__ == "__main__":
    main()
