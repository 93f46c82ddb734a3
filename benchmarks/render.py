"""Renderer benchmark: forward and forward+backward time and peak memory of the ``cpu`` and ``torch`` renderers.

    .venv/bin/python benchmarks/render.py            # N = 10k, 50k at 128² and 256²
    .venv/bin/python benchmarks/render.py --quick    # fewer repeats; the torch reference at 10k/128² and 50k/256²

Workload (the renderer issue's): N Gaussians with means uniform in x, y in [-1, 1] and z in [2, 4], log-scales
log(0.02) +- 0.5 uniform, random normalised quaternions, opacities sigmoid(N(0, 1)), RGB colours; one camera at
the origin looking down +z with fx = fy = 1.1 W; loss = mean L1 to a random target image.

Every (renderer, N, size) runs in its own subprocess, so that its peak RSS is its own: the growth reported is the
peak resident set during the timed runs minus the resident set after imports, scene set-up and a tiny warm-up
render (which loads the compiled kernels). Times are medians over the repeats (other processes may share the
CPU, so the minimum is printed too); "bwd" is the backward pass of the fwd+bwd step alone. The rows "frozen 0.67"
render the same scene with ``frozen_rows`` = 2/3 of N (the edit loop's untouched Gaussians: no gradients for
them), and the last column is then the backward's speed-up over all rows live, in the same worker: once with the
frozen rows spread over the image at random (the worst case: every tile still holds live Gaussians), once
"(region)" with the Gaussians sorted by x first, so that the frozen ones fill the left two thirds, as an edit's
untouched part fills the image outside its box. This script prints; it never asserts anything about time.

The workers run with ``OMP_WAIT_POLICY=PASSIVE`` unless the variable is already set (``--omp-wait-policy
default`` leaves it unset): torch's OpenMP threads otherwise spin for milliseconds after every parallel op, and on
cores shared with other processes that starves the renderer's threads (measured here: 6x slower under load,
no difference on an idle machine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

SIZES = [(10_000, 128), (10_000, 256), (50_000, 128), (50_000, 256)]


def _status_kb(field: str) -> int | None:
    """A ``/proc/self/status`` field in kB (VmRSS, VmHWM), or None off Linux."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def _reset_peak() -> bool:
    """Reset the kernel's peak-RSS counter (Linux >= 4.0); False when not possible."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def make_scene(n: int, width: int, seed: int = 0):
    import torch

    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * 2 - 1
    means[:, 2] = means[:, 2] + 3.0  # z in [2, 4]
    log_scales = math.log(0.02) + (torch.rand(n, 3, generator=g) * 2 - 1) * 0.5
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    opacity_logits = torch.randn(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    viewmats = torch.eye(4)[None]
    f = 1.1 * width
    Ks = torch.tensor([[[f, 0.0, width / 2], [0.0, f, width / 2], [0.0, 0.0, 1.0]]])
    target = torch.rand(1, width, width, 3, generator=g)
    return dict(means=means, log_scales=log_scales, quats=quats, opacity_logits=opacity_logits, colors=colors,
                viewmats=viewmats, Ks=Ks, target=target)  # fmt: skip


def build(name: str):
    from gaussedit.registry import Registry

    return Registry().create("renderer", name)


def worker(name: str, n: int, width: int, repeats: int, frozen: float = 0.0) -> dict:
    """Time one renderer at one size in this (fresh) process; returns the measurements.

    With ``frozen`` != 0, every repeat also renders with ``frozen_rows = |frozen| * N`` (interleaved with the
    all-live step, so that both see the same machine), reported as ``frozen_*``; ``frozen`` < 0 first sorts the
    Gaussians by x, so that the frozen rows fill the left of the image (the frozen part of an edit is a region).
    """
    import torch

    renderer = build(name)
    tiny = make_scene(64, 32, seed=1)
    scene = make_scene(n, width)
    names = ("means", "log_scales", "quats", "opacity_logits", "colors")
    if frozen < 0:  # frozen rows in a region (as the edit loop's untouched Gaussians): the rows sorted by x
        order = torch.argsort(scene["means"][:, 0])
        scene.update({k: scene[k][order] for k in names})
    params = {k: scene[k].clone().requires_grad_(True) for k in names}
    k_frozen = int(abs(frozen) * n)

    def step(backward: bool, s=scene, p=params, w=width, frozen_rows=0):
        kw = {"frozen_rows": frozen_rows} if frozen_rows else {}
        img, _, _ = renderer.rasterize(
            p["means"], p["quats"], torch.exp(p["log_scales"]), torch.sigmoid(p["opacity_logits"]), p["colors"],
            s["viewmats"], s["Ks"], w, w, **kw,
        )  # fmt: skip
        loss = (img - s["target"]).abs().mean()
        t_bwd = 0.0
        if backward:
            for t in p.values():
                t.grad = None
            t0 = time.perf_counter()
            loss.backward()
            t_bwd = time.perf_counter() - t0
        return t_bwd

    tiny_params = {k: tiny[k].clone().requires_grad_(True) for k in params}
    step(True, tiny, tiny_params, 32)  # load / compile kernels outside the measured memory
    baseline_kb = _status_kb("VmRSS")
    peak_reset = _reset_peak()
    step(True)  # warm-up at full size
    if k_frozen:
        step(True, frozen_rows=k_frozen)
    forward, full, backward, f_full, f_backward = [], [], [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        with torch.no_grad():
            step(False)
        t1 = time.perf_counter()
        backward.append(step(True))
        t2 = time.perf_counter()
        forward.append(t1 - t0)
        full.append(t2 - t1)
        if k_frozen:
            t3 = time.perf_counter()
            f_backward.append(step(True, frozen_rows=k_frozen))
            f_full.append(time.perf_counter() - t3)
    peak_kb = _status_kb("VmHWM")
    growth = None
    if baseline_kb is not None and peak_kb is not None and peak_reset:
        growth = (peak_kb - baseline_kb) / 1024
    ms = lambda xs, f: 1e3 * f(xs) if xs else None  # noqa: E731
    return {
        "renderer": name, "n": n, "width": width, "repeats": repeats, "frozen_rows": k_frozen,
        "fwd_ms": ms(forward, statistics.median), "fwd_min_ms": ms(forward, min),
        "full_ms": ms(full, statistics.median), "full_min_ms": ms(full, min),
        "bwd_ms": ms(backward, statistics.median), "bwd_min_ms": ms(backward, min),
        "frozen_full_ms": ms(f_full, statistics.median), "frozen_full_min_ms": ms(f_full, min),
        "frozen_bwd_ms": ms(f_backward, statistics.median), "frozen_bwd_min_ms": ms(f_backward, min),
        "peak_rss_mb": None if peak_kb is None else peak_kb / 1024, "rss_growth_mb": growth,
    }  # fmt: skip


def run_worker(
    name: str, n: int, width: int, repeats: int, timeout: float, env: dict, frozen: float = 0.0
) -> dict | None:
    cmd = [sys.executable, __file__, "--worker", name, str(n), str(width), str(repeats), str(frozen)]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, check=True, env=env)
    except subprocess.TimeoutExpired:
        print(f"  {name} N={n} {width}x{width}: timed out after {timeout:.0f} s", flush=True)
        return None
    except subprocess.CalledProcessError as exc:
        print(f"  {name} N={n} {width}x{width}: failed:\n{exc.stderr[-2000:]}", flush=True)
        return None
    return json.loads(out.stdout.strip().splitlines()[-1])


def environment() -> str:
    import numba
    import torch

    cores = os.cpu_count()
    try:
        load = " load %.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        load = ""
    return (
        f"{platform.processor() or platform.machine()}, {cores} cores{load}; python {platform.python_version()}, "
        f"torch {torch.__version__} ({torch.get_num_threads()} threads), numba {numba.__version__} "
        f"({numba.config.NUMBA_NUM_THREADS} threads, layer {numba.config.THREADING_LAYER})"
    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats; torch reference at 10k/128² and 50k/256²")
    parser.add_argument("--repeats", type=int, default=None, help="timed repeats of the cpu renderer (default 15)")
    parser.add_argument("--renderer", default="cpu", help="renderer to benchmark against torch (default cpu)")
    parser.add_argument(
        "--frozen", type=float, default=2 / 3,
        help="fraction of rows frozen in the extra 'frozen' rows at 50k/256² (0: none; default 2/3)",
    )  # fmt: skip
    parser.add_argument(
        "--omp-wait-policy", default="PASSIVE", help="OMP_WAIT_POLICY of the workers ('default': leave unset)"
    )
    parser.add_argument("--worker", nargs=5, metavar=("NAME", "N", "W", "REPEATS", "FROZEN"), help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        name, n, w, reps, frozen = args.worker
        print(json.dumps(worker(name, int(n), int(w), int(reps), float(frozen))))
        return

    fast_reps = args.repeats or (10 if args.quick else 15)
    env = dict(os.environ)
    if args.omp_wait_policy != "default":
        env.setdefault("OMP_WAIT_POLICY", args.omp_wait_policy)
    print(f"# renderer benchmark: {environment()}; OMP_WAIT_POLICY={env.get('OMP_WAIT_POLICY', 'unset')}")
    print("# times in ms: median (min) over repeats; memory in MB; ratio = torch / cpu, median fwd+bwd")
    header = (
        f"{'renderer':>16} {'N':>7} {'size':>8} {'fwd':>14} {'fwd+bwd':>14} {'bwd':>14} {'peak RSS':>9} "
        f"{'growth':>7} {'ratio':>8}"
    )
    print(header)

    def cell(r, key):
        return f"{r[key]:>6.1f} ({r[key.replace('_ms', '_min_ms')]:>5.1f})" if r.get(key) is not None else f"{'':>14}"

    for n, w in SIZES:
        frozen = args.frozen if (n, w) == SIZES[-1] else 0.0
        fast = run_worker(args.renderer, n, w, fast_reps, timeout=600, env=env, frozen=frozen)
        region = None
        if frozen:
            region = run_worker(args.renderer, n, w, fast_reps, timeout=600, env=env, frozen=-frozen)
            if region is not None:
                region["renderer"] += " (region)"
        slow = None
        if not args.quick or (n, w) in (SIZES[0], SIZES[-1]):
            slow_reps = 3 if n * w * w <= 10_000 * 128 * 128 else 1
            slow = run_worker("torch", n, w, slow_reps, timeout=900, env=env)
        for r in (fast, region, slow):
            if r is None:
                continue
            ratio = ""
            if r is slow and fast is not None:
                ratio = f"{r['full_ms'] / fast['full_ms']:7.1f}x"
            growth = "n/a" if r["rss_growth_mb"] is None else f"{r['rss_growth_mb']:.0f}"
            peak = "n/a" if r["peak_rss_mb"] is None else f"{r['peak_rss_mb']:.0f}"
            print(
                f"{r['renderer']:>16} {n:>7} {f'{w}x{w}':>8} {cell(r, 'fwd_ms')} {cell(r, 'full_ms')} "
                f"{cell(r, 'bwd_ms')} {peak:>9} {growth:>7} {ratio:>8}",
                flush=True,
            )
            if r.get("frozen_full_ms") is not None:
                label = f"frozen {r['frozen_rows'] / n:.2f}"
                speed_up = f"{r['bwd_ms'] / r['frozen_bwd_ms']:7.2f}x"
                print(
                    f"{label:>16} {n:>7} {f'{w}x{w}':>8} {'':>14} {cell(r, 'frozen_full_ms')} "
                    f"{cell(r, 'frozen_bwd_ms')} {'':>9} {'':>7} {speed_up:>8}",
                    flush=True,
                )
    print(
        "# targets (issue 14): cpu, N=50k at 256x256, fwd+bwd <= 25 ms on 2 cores, memory growth <= 50 MB; "
        "'frozen' ratio: backward with all rows live / with the frozen rows skipped"
    )


if __name__ == "__main__":
    main()
