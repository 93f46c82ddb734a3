"""Mutation check: each curated bug, put into a temporary copy of the repository, must make a test fail.

    .venv/bin/python benchmarks/mutants.py                    # every mutant (about 6 minutes on 2 busy cores)
    .venv/bin/python benchmarks/mutants.py --list             # the mutants and the test files that must catch them
    .venv/bin/python benchmarks/mutants.py sh-l2-sign render-camera-0   # some of them

The working tree (tracked files and untracked ones git does not ignore, as they are now) is copied to a temporary
folder; the copy is imported instead of the editable install (PYTHONPATH holds the copy and its plugin folders,
pytest runs in the copy, and a sanity check prints where ``gaussedit`` and ``gaussedit_cpu`` were imported from);
the unmutated copy must pass every test file named below. Then each mutant's edits are applied (every original
snippet must occur exactly once), its test files run with ``pytest -x``, and the file is restored, modification
time included, so that numba's cache of the unmutated kernels stays valid (a mutant of numba code gets an empty
cache of its own). A mutant is caught when pytest reports a failure. The table at the end lists every mutant;
the exit status is 0 only when every mutant was caught.

The list holds the seven bugs of issue 16 (four the suite caught from the start, three it did not), a few more,
two of issue 14's frozen rows, and issue 28's: its two survivors of round 2, bugs in the code of issue 20, and bugs
in the formulas of docs/formulas.md and in code that had no mutant (batch fingerprints, concept cache keys, the
up-axis estimate).
This script prints its results; it is not part of the test suite (it runs the suite, many times).
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from source_trees import copy_working_tree, python_path

REPO = Path(__file__).resolve().parents[1]
NUMBA_FILES = ("plugins/gaussedit-cpu/gaussedit_cpu/",)


@dataclass(frozen=True)
class Mutant:
    name: str
    what: str
    path: str
    edits: tuple[tuple[str, str], ...]  # (original snippet, replacement); each original must occur exactly once
    tests: tuple[str, ...]  # test files that must catch it


BACKWARD = "plugins/gaussedit-cpu/gaussedit_cpu/backward.py"
TILE_MATH = "plugins/gaussedit-cpu/gaussedit_cpu/tile_math.py"
SIMD_LANES = "plugins/gaussedit-cpu/gaussedit_cpu/simd_lanes.py"
ELEMENTWISE = "plugins/gaussedit-onnx/gaussedit_onnx/ops/elementwise.py"
NODE_TESTS = "tests/onnx/test_node_conformance.py"
BWD_TERMS = "        v_s, v_al = _grad_terms(st, q, vis, m, ok, ra, t_now, fac, simd.fma(c2, g2, simd.fma(c1, g1, c0 * g0)))\n"
CPU_VS_TORCH = "tests/render/test_render_cpu_vs_torch.py"
FORMULAS = "tests/formulas/test_paper_formulas.py"

MUTANTS = (
    # ---- issue 16: caught from the start
    Mutant("bwd-sign", "rasterizer backward: sign of d alpha / d sigma flipped", BACKWARD,
           (("    return m * v_al, v_al\n", "    return -m * v_al, v_al\n"),), (CPU_VS_TORCH,)),
    Mutant("obb-transposed", "oriented box: rotation transposed in contains()", "gaussedit/scene/roi.py",
           (("local = (p - self._center.to(p.device)) @ self._rotation.to(p.device)",
             "local = (p - self._center.to(p.device)) @ self._rotation.T.to(p.device)"),),
           ("tests/scene/test_roi.py",)),
    Mutant("fps-first-k", "farthest point sampling returns the first k points", "gaussedit/edit/initialize.py",
           (("idx = fpsample.bucket_fps_kdline_sampling(pc, int(k), h=bucket_height(n), start_idx=int(start_index))",
             "idx = np.arange(int(k))"),),
           ("tests/edit/test_initialize.py",)),
    Mutant("seed-per-process", "iteration seeds depend on the process (str hash)", "gaussedit/run/streams.py",
           (("np.random.SeedSequence([seed & 0xFFFFFFFFFFFFFFFF, *keys])",
             'np.random.SeedSequence([seed & 0xFFFFFFFFFFFFFFFF, *keys, hash("gaussedit") & 0xFFFF])'),),
           ("tests/e2e/test_resume.py",)),
    # ---- issue 16: survived the old suite
    Mutant("sh-l2-sign", "SH basis Y_2^-1 sign flipped", "gaussedit/render/sh.py",
           (("            -SH_C2[0] * y * z,\n", "            SH_C2[0] * y * z,\n"),),
           ("tests/render/test_sh_values.py",)),
    Mutant("equal-ignores-fields", "Gaussians.equal ignores sh_rest, opacity_logits and the extras",
           "gaussedit/scene/gaussians.py",
           (('        if len(self) != len(other) or self.extras.keys() != other.extras.keys():\n',
             '        if len(self) != len(other):\n'),
            ('if f.name == "extras":', 'if f.name in ("extras", "sh_rest", "opacity_logits"):'),
            ("return all(\n            self.extras[k].dtype", "return True or all(\n            self.extras[k].dtype")),
           ("tests/core/test_gaussians.py",)),
    Mutant("render-camera-0", "gaussedit render draws camera 0 for every view", "gaussedit/cli/cmd_render.py",
           (("render_gaussians(renderer, scene, cams[i],", "render_gaussians(renderer, scene, cams[0],"),),
           ("tests/cli/test_render_views.py",)),
    # ---- more
    Mutant("sh-l3-sign", "SH basis Y_3^-2 sign flipped", "gaussedit/render/sh.py",
           (("            SH_C3[1] * x * y * z,\n", "            -SH_C3[1] * x * y * z,\n"),),
           ("tests/render/test_sh_values.py",)),
    Mutant("equal-not-bitwise", "Gaussians.equal compares values (NaN != NaN, -0.0 == 0.0)",
           "gaussedit/scene/gaussians.py",
           (("            if not torch.equal(_as_bytes(a), _as_bytes(b)):\n",
             "            if not torch.equal(a.detach().cpu(), b.detach().cpu()):\n"),),
           ("tests/core/test_gaussians.py",)),
    Mutant("render-no-background", "gaussedit render ignores --background", "gaussedit/cli/cmd_render.py",
           (("backgrounds=background[None].to(scene.dtype)", "backgrounds=None"),),
           ("tests/cli/test_render_views.py",)),
    Mutant("bwd-sum-last-row", "backward gradient sums skip the last row of a block", BACKWARD,
           ((BWD_TERMS, BWD_TERMS + "        if todo == 0:\n            break\n"),),
           (CPU_VS_TORCH,)),
    Mutant("bwd-sum-lane", "backward gradient sums count one lane of each pair twice and the other never", SIMD_LANES,
           (("odd = builder.shuffle_vector(both, both, ir.Constant(i32x8, list(range(1, 16, 2))))",
             "odd = builder.shuffle_vector(both, both, ir.Constant(i32x8, list(range(0, 16, 2))))"),),
           (CPU_VS_TORCH,)),
    Mutant("bwd-reassoc", "backward gradient sums compiled with fast-math again", BACKWARD,
           (('@njit(cache=True)\ndef _bwd_sums_rgb(', '@njit(cache=True, fastmath=True)\ndef _bwd_sums_rgb('),),
           ("tests/render/test_render_exact.py", "tests/e2e/test_numba_cache_determinism.py")),
    # ---- issue 14: frozen rows
    Mutant("bwd-frozen-no-transmittance", "backward: frozen Gaussians skip pass A (T and the colour behind)", BACKWARD,
           (("                fac = _pass_a(st, q, fi, my - _row_y(y0, r), adx2, bdx, c, op)[5]\n",
             "                continue\n"),),
           ("tests/render/test_frozen_rows.py",)),
    Mutant("reduce-frozen-off-by-one", "gradient reduction: the first live Gaussian counted as frozen", BACKWARD,
           (("            if g >= frozen:\n", "            if g > frozen:\n"),),
           ("tests/render/test_frozen_rows.py",)),
    Mutant("power-clamp-too-low", "the exponent clamped where alphas still count (24 -> 4)", TILE_MATH,
           (('POWER_MAX = F32(24.0)\n', 'POWER_MAX = F32(4.0)\n'),),
           ("tests/render/test_render_exact.py",)),
    Mutant("blend-no-alpha-gradient", "backgrounds blended in the kernels without their part of the alpha gradient",
           BACKWARD, (("                v_al = v_al - dot\n", "                v_al = v_al\n"),),
           ("tests/render/test_blended_backgrounds.py", "tests/render/test_render_exact.py")),
    # ---- issue 28: the survivors of round 2, and new code of issue 20
    Mutant("lrec-lambda-swapped", "stage 3's L_rec weights L1 by λ and D-SSIM by 1 − λ", "gaussedit/refine/losses.py",
           (("    return (1.0 - ssim_weight) * l1 + ssim_weight * d_ssim(images, targets)\n",
             "    return ssim_weight * l1 + (1.0 - ssim_weight) * d_ssim(images, targets)\n"),),
           ("tests/refine/test_loss_closed_form.py",)),
    Mutant("softmax-default-axis", "the twin's Softmax (opset >= 13) defaults to axis 1 instead of -1", ELEMENTWISE,
           (('        return [fn(x, norm_axis(node.attr("axis", -1), x.dim()))]\n',
             '        return [fn(x, norm_axis(node.attr("axis", 1), x.dim()))]\n'),),
           (NODE_TESTS,)),
    Mutant("resize-align-corners-rounded", "Resize align_corners uses the rounded output size when downsampling",
           "plugins/gaussedit-onnx/gaussedit_onnx/ops/resize.py",
           (("        length = in_size * float(scale)\n", "        length = float(out_size)\n"),), (NODE_TESTS,)),
    Mutant("reduce-max-empty", "ReduceMax over an empty axis raises instead of giving -inf",
           "plugins/gaussedit-onnx/gaussedit_onnx/ops/reduce.py",
           (("def _amax(x: Tensor, dims: list[int], keep: bool) -> Tensor:\n    if dims and any(",
             "def _amax(x: Tensor, dims: list[int], keep: bool) -> Tensor:\n    if False and any("),),
           (NODE_TESTS,)),
    Mutant("unet-chunk-rows-shifted", "UNet chunks after the measured row start at row 0 again",
           "plugins/gaussedit-onnx/gaussedit_onnx/batching.py",
           (("lambda s: run(slice(s.start + 1, s.stop + 1))", "lambda s: run(slice(s.start, s.stop))"),),
           ("tests/onnx/test_memory_routes.py",)),
    Mutant("twin-checkpoints-a-stored-image", "the twin's auto route checkpoints one image more than it should",
           "plugins/gaussedit-onnx/gaussedit_onnx/models.py",
           (("            if rows.start < first_stored:\n", "            if rows.start <= first_stored:\n"),),
           ("tests/onnx/test_memory_routes.py",)),
    Mutant("fused-silu-is-sigmoid", "the twin's fused SiLU returns sigmoid(x) instead of x * sigmoid(x)",
           "plugins/gaussedit-onnx/gaussedit_onnx/fusion.py",
           (("    return [F.silu(inputs[0])]\n", "    return [torch.sigmoid(inputs[0])]\n"),),
           ("tests/onnx/test_twin_fusion.py",)),
    Mutant("tiny-cache-ignores-scene", "a distilled tiny encoder is cached without the scene in its key",
           "plugins/gaussedit-onnx/gaussedit_onnx/tiny_vae.py",
           (('{"export": self.fingerprint, "scene": scene_key, "options"', '{"export": self.fingerprint, "options"'),),
           ("tests/onnx/test_tiny_vae.py",)),
    # ---- issue 28: formulas of docs/formulas.md, and code that had no mutant
    Mutant("sds-weight-sqrt", "SDS weights by sqrt(1 - ᾱ_t) instead of 1 - ᾱ_t", "gaussedit/guidance/sds.py",
           (('    if weighting == "sds":\n        return 1.0 - alpha_bar\n',
             '    if weighting == "sds":\n        return (1.0 - alpha_bar).sqrt()\n'),),
           (FORMULAS,)),
    Mutant("cfg-scale-on-uncond", "classifier-free guidance scales from the conditional side", "gaussedit/guidance/sds.py",
           (("    return eps_uncond + scale * (eps_cond - eps_uncond)\n",
             "    return eps_cond + scale * (eps_uncond - eps_cond)\n"),),
           (FORMULAS,)),
    Mutant("timestep-hi-rounded", "the upper timestep bound rounded instead of floored (0.98 · 1000 exact, 0.55 not)",
           "gaussedit/guidance/sds.py",
           (("    t_hi = max(min(int(hi * num_train_timesteps), last), t_lo)\n",
             "    t_hi = max(min(int(hi * num_train_timesteps + 0.5) + 1, last), t_lo)\n"),),
           (FORMULAS,)),
    Mutant("lr-scales-rotations-swapped", "the log-scales get the rotations' learning rate and back",
           "gaussedit/run/optim.py",
           (('    "log_scales": "scales",\n    "quats": "rotations",\n', '    "log_scales": "rotations",\n    "quats": "scales",\n'),),
           (FORMULAS,)),
    Mutant("batch-fingerprint-ignores-threads", "a batch job's fingerprint leaves out its thread count",
           "gaussedit/batch/checks.py",
           (('        "threads": job.threads,\n    }\n', '    }\n'),), ("tests/batch/test_batch_fingerprint.py",)),
    Mutant("batch-fingerprint-concept-path", "a batch job's fingerprint hashes the concept file's path, not its bytes",
           "gaussedit/batch/checks.py",
           (('payload["concept_sha256"] = hashlib.sha256(job.concept.read_bytes()).hexdigest()',
             'payload["concept_sha256"] = hashlib.sha256(str(job.concept).encode()).hexdigest()'),),
           ("tests/batch/test_batch_fingerprint.py",)),
    Mutant("concept-key-ignores-category", "a learned concept is cached without its category in the key",
           "gaussedit/concepts/cache.py",
           (("model.fingerprint or model.name, category, settings]", "model.fingerprint or model.name, settings]"),),
           ("tests/concepts/test_concept_cache_key.py",)),
    Mutant("up-axis-top-slab", "the up-axis estimate weighs the top slab of each direction instead of the bottom",
           "gaussedit/scene/up_axis.py",
           (("        height = sign * x[:, a]\n", "        height = -sign * x[:, a]\n"),), ("tests/scene/test_up_axis.py",)),
    # ---- issue 21: the layers contract
    Mutant("scene-imports-the-engine", "the scene layer reaches up into the engine (an upward import and a cycle)",
           "gaussedit/scene/roi.py",
           (("from gaussedit.errors import ConfigError\n",
             "from gaussedit.errors import ConfigError\nfrom gaussedit.edit import engine as _engine  # noqa: F401\n"),),
           ("tests/core/test_import_layers.py",)),
    Mutant("stages-run-in-reverse", "the run's stages after the SDS loop run in reverse order (refine first)",
           "gaussedit/edit/engine.py",
           (("        for index, name in enumerate(order):\n", "        for index, name in reversed(list(enumerate(order))):\n"),),
           ("tests/edit/test_stages.py",)),
    Mutant("stage-resume-restarts", "a resumed plugin stage starts again from its first step", "gaussedit/edit/engine.py",
           (("            stage.restore(pending[1])\n", "            pass\n"),), ("tests/edit/test_stages.py",)),
    Mutant("resume-drops-adam-state", "a resumed run starts Adam afresh instead of from the checkpoint's moments",
           "gaussedit/edit/resume.py",
           (("    load_adam_state(ctx.optimizer, data.optimizer)\n", "    pass\n"),), ("tests/e2e/test_resume.py",)),
    Mutant("optimize-skips-the-first-resumed-step", "the SDS stage resumes one iteration after the checkpoint's",
           "gaussedit/edit/optimize.py",
           (("            for i in range(ctx.step, cfg.iterations):\n",
             "            for i in range(ctx.step + (ctx.resumed_from is not None), cfg.iterations):\n"),),
           ("tests/e2e/test_resume.py",)),
)


def environment(copy: Path, numba_cache: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = python_path(copy)
    env["NUMBA_CACHE_DIR"] = str(numba_cache)
    env["PYTHONDONTWRITEBYTECODE"] = "1"  # no .pyc in the copy: a mutant is never run from a stale one
    env.pop("PYTEST_ADDOPTS", None)
    env.pop("PYTHONHASHSEED", None)  # str hashes differ between processes, as they do by default
    return env


def check_imports(copy: Path, env: dict[str, str]) -> None:
    code = "import gaussedit, gaussedit_cpu; print(gaussedit.__file__); print(gaussedit_cpu.__file__)"
    out = subprocess.run([sys.executable, "-c", code], cwd=copy, env=env, capture_output=True, text=True, check=True)
    paths = [Path(p).resolve() for p in out.stdout.split()]
    print(f"# imports from the copy: {', '.join(str(p) for p in paths)}", flush=True)
    for p in paths:
        if copy.resolve() not in p.parents:
            raise SystemExit(f"mutants: {p} is not inside the copy {copy}; the mutants would not be tested")


def run_tests(copy: Path, env: dict[str, str], tests: tuple[str, ...], workers: int, timeout: float):
    """(pytest exit code or None on timeout, seconds, the FAILED/ERROR lines of the summary)."""
    # -x only in process: under pytest-xdist a run stopped at its first failure exits with 2 ("interrupted"),
    # which would read as an error rather than a caught mutant
    stop_first = ["-x"] if workers == 0 else []
    cmd = [sys.executable, "-m", "pytest", *stop_first, "-q", "-p", "no:cacheprovider", "-n", str(workers), *tests]
    start = time.monotonic()
    try:
        proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return None, time.monotonic() - start, []
    failed = [line for line in proc.stdout.splitlines() if re.match(r"(FAILED|ERROR) ", line)]
    if proc.returncode not in (0, 1):
        failed = failed or proc.stdout.strip().splitlines()[-3:] + proc.stderr.strip().splitlines()[-3:]
    return proc.returncode, time.monotonic() - start, failed


def apply(copy: Path, mutant: Mutant) -> tuple[bytes, int] | str:
    """Apply the mutant's edits; returns the original bytes and mtime, or why it could not be applied."""
    path = copy / mutant.path
    if not path.is_file():
        return f"{mutant.path} not found"
    original = path.read_bytes()
    mtime = path.stat().st_mtime_ns
    text = original.decode()
    for old, new in mutant.edits:
        count = text.count(old)
        if count != 1:
            return f"snippet found {count} times in {mutant.path}: {old.strip()[:60]!r}"
        text = text.replace(old, new)
    path.write_text(text)
    return original, mtime


def restore(copy: Path, mutant: Mutant, saved: tuple[bytes, int]) -> None:
    path = copy / mutant.path
    path.write_bytes(saved[0])
    os.utime(path, ns=(saved[1], saved[1]))  # numba's cache index is keyed by (mtime, size)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="mutants to run (default: all)")
    parser.add_argument("--list", action="store_true", help="list the mutants and exit")
    parser.add_argument("--workers", type=int, default=0, help="pytest-xdist workers per run (default 0: in process)")
    parser.add_argument("--timeout", type=float, default=900.0, help="seconds per pytest run (default 900)")
    parser.add_argument("--keep", action="store_true", help="keep the temporary copy")
    args = parser.parse_args(argv)
    known = {m.name: m for m in MUTANTS}
    unknown = [n for n in args.names if n not in known]
    if unknown:
        parser.error(f"unknown mutant(s) {', '.join(unknown)}; known: {', '.join(known)}")
    chosen = [known[n] for n in args.names] if args.names else list(MUTANTS)
    if args.list:
        for m in chosen:
            print(f"{m.name:22} {m.path:44} {m.what}\n{'':22} caught by: {', '.join(m.tests)}")
        return 0

    tmp = Path(tempfile.mkdtemp(prefix="gaussedit-mutants-"))
    copy = tmp / "repo"
    try:
        copy_working_tree(copy)
        shared = REPO.parent / "shared"
        if shared.is_dir():  # tests find their real data files at <repo>/../shared/data
            (tmp / "shared").symlink_to(shared, target_is_directory=True)
        warm_cache = tmp / "numba-cache"
        env = environment(copy, warm_cache)
        check_imports(copy, env)
        all_tests = tuple(dict.fromkeys(t for m in chosen for t in m.tests))
        print(f"# baseline: the unmutated copy runs {len(all_tests)} test files", flush=True)
        code, seconds, failed = run_tests(copy, env, all_tests, args.workers, 3 * args.timeout)  # every file at once
        if code != 0:
            print("\n".join(failed))
            raise SystemExit(f"mutants: the unmutated copy does not pass ({code}); fix that first")
        print(f"# baseline passed in {seconds:.0f} s", flush=True)

        rows = []
        for i, m in enumerate(chosen):
            saved = apply(copy, m)
            if isinstance(saved, str):
                rows.append((m, "ERROR", 0.0, saved))
                print(f"[{i + 1}/{len(chosen)}] {m.name}: ERROR {saved}", flush=True)
                continue
            cold = tmp / f"numba-cache-{m.name}"
            numba_code = m.path.startswith(NUMBA_FILES)
            try:
                code, seconds, failed = run_tests(
                    copy, environment(copy, cold) if numba_code else env, m.tests, args.workers, args.timeout
                )
            finally:
                restore(copy, m, saved)
                shutil.rmtree(cold, ignore_errors=True)
            if code == 1:
                status, detail = "caught", failed[0] if failed else "a test failed"
            elif code == 0:
                status, detail = "SURVIVED", "every test passed"
            elif code is None:
                status, detail = "ERROR", f"pytest timed out after {args.timeout:.0f} s"
            else:
                status, detail = "ERROR", f"pytest exit code {code}: " + " | ".join(failed)
            rows.append((m, status, seconds, detail))
            print(f"[{i + 1}/{len(chosen)}] {m.name}: {status} ({seconds:.0f} s) {detail}", flush=True)
    finally:
        if args.keep:
            print(f"# copy kept at {copy}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)

    print()
    print(f"{'mutant':22} {'status':9} {'time':>6}  caught by")
    for m, status, seconds, detail in rows:
        print(f"{m.name:22} {status:9} {seconds:5.0f}s  {detail}")
    survived = [m.name for m, status, _, _ in rows if status == "SURVIVED"]
    errors = [m.name for m, status, _, _ in rows if status == "ERROR"]
    print(f"\n{len(rows)} mutants: {len(rows) - len(survived) - len(errors)} caught, {len(survived)} survived, "
          f"{len(errors)} errors")  # fmt: skip
    return 0 if not survived and not errors else 1


if __name__ == "__main__":
    sys.exit(main())
