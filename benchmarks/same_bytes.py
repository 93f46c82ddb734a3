"""Same seed, same bytes, before and after a change: runs the demo and every built-in edit pipeline from two source
trees (a git revision's and the working tree as it is now) and compares what they write.

    .venv/bin/python benchmarks/same_bytes.py --against HEAD~3        # the revision to compare with
    .venv/bin/python benchmarks/same_bytes.py --against HEAD~3 --keep # keep the two output folders

Each tree is copied to a temporary folder (the revision with ``git archive``, the working tree's tracked and
untracked non-ignored files as they are now) and imported instead of the editable install: ``PYTHONPATH`` holds
the copy and its plugin folders, the installed entry points name the same modules. The jobs, each in a process of
its own, one torch thread, from one input scene (the demo's procedural cube, written by the revision's own
``gaussedit demo``):

* ``demo``: ``gaussedit demo`` (initialization, the SDS loop, 100 refinement steps, the mesh-free outputs);
* ``mock``, ``mock-janus``, ``mock-concept``: ``gaussedit edit`` at a small size (``mock`` with stage 3 on);
* ``mock-plain`` (stage 3 off) and ``mock-resumed``: the same run stopped at half its iterations (``--iterations``
  N/2, then ``--resume`` with N): it must give the straight run's bytes too.

``sd-mvdream`` needs real exports (``--sd PATH --mvdream PATH`` adds it); ``mock-encoders`` configures
``gaussedit eval``, not an edit. Compared per job: ``edited.ply``, ``before.png``, ``after.png`` and the report's
loss curve, counts, refinement history and evaluation (timings, versions and memory are machine facts, not
results). Prints one line per job and file; exit status 1 when anything differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from source_trees import check_revision, copy_revision, copy_working_tree, python_path

REPO = Path(__file__).resolve().parents[1]
SMALL = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
    "edit.checkpoint_every=3", "edit.log_every=0", "edit.timesteps.milestones=[4]",
]  # fmt: skip
REFINE = ["refine.iterations=3", "refine.views=2"]  # pipelines with a [refiner]
MODEL_SMALL = ["guidance.model_params.resolution=[32, 32]"]
ITERATIONS = 8
FILES = ("edited.ply", "before.png", "after.png")
REPORT_KEYS = ("loss_curve", "counts", "refine", "evaluation", "iterations", "prompts")


def environment(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = python_path(tree)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    env["OMP_NUM_THREADS"] = "1"
    env["GAUSSEDIT_CACHE_DIR"] = str(tree / ".cache")
    return env


def gaussedit(tree: Path, *args: str) -> None:
    command = [sys.executable, "-m", "gaussedit", "--quiet", *args]
    done = subprocess.run(command, cwd=tree, env=environment(tree), capture_output=True, text=True, check=False)
    if done.returncode != 0:
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise SystemExit(f"same_bytes: {' '.join(args[:2])} failed in {tree} ({done.returncode}): {' | '.join(tail)}")


def run_jobs(tree: Path, out: Path, extra: dict[str, list[str]]) -> dict[str, Path]:
    """Run every job from ``tree`` into ``out``; job name -> its run folder."""
    runs = {"demo": out / "demo"}
    gaussedit(tree, "demo", "--out", str(runs["demo"]), "--iterations", "12")
    scene = runs["demo"] / "input.ply"
    roi = json.loads((runs["demo"] / "report.json").read_text())["roi"]
    roi_spec = roi if isinstance(roi, str) else None
    common = ["--roi", roi_spec] if roi_spec else []
    jobs = {"mock": ["mock", *MODEL_SMALL, *REFINE], "mock-janus": ["mock-janus", *MODEL_SMALL],
            "mock-concept": ["mock-concept", *MODEL_SMALL], "mock-plain": ["mock", *MODEL_SMALL]} | extra  # fmt: skip
    for name, (pipeline, *sets) in jobs.items():
        runs[name] = out / name
        args = ["edit", str(scene), "--config", pipeline, "--out", str(runs[name]), *common,
                "--iterations", str(ITERATIONS), "--seed", "3", "--prompt", "a red sphere"]  # fmt: skip
        for item in [*SMALL, *sets]:
            args += ["--set", item]
        gaussedit(tree, *args)
    runs["mock-resumed"] = out / "mock-resumed"
    args = ["edit", str(scene), "--config", "mock", "--out", str(runs["mock-resumed"]), *common, "--seed", "3",
            "--prompt", "a red sphere"]
    for item in [*SMALL, *MODEL_SMALL]:
        args += ["--set", item]
    gaussedit(tree, *args, "--iterations", str(ITERATIONS // 2))
    gaussedit(tree, "edit", "--resume", str(runs["mock-resumed"]), "--iterations", str(ITERATIONS))
    return runs


def digests(run: Path) -> dict[str, str]:
    out = {name: hashlib.sha256((run / name).read_bytes()).hexdigest()[:16] for name in FILES if (run / name).is_file()}
    report = json.loads((run / "report.json").read_text())
    for key in REPORT_KEYS:
        value = report.get(key)
        if key == "iterations" and isinstance(value, dict):
            value = {k: v for k, v in value.items() if k != "resumed_from"}
        out[f"report.{key}"] = hashlib.sha256(json.dumps(value, sort_keys=True).encode()).hexdigest()[:16]
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", required=True, help="the git revision to compare with (e.g. HEAD~1)")
    parser.add_argument("--sd", help="a Stable Diffusion ONNX export: adds the sd-mvdream job (with --mvdream)")
    parser.add_argument("--mvdream", help="an MVDream ONNX export for the sd-mvdream job")
    parser.add_argument("--keep", action="store_true", help="keep the trees and output folders")
    args = parser.parse_args()
    check_revision(args.against, "same_bytes")
    extra = {}
    if args.sd and args.mvdream:
        extra["sd-mvdream"] = ["sd-mvdream", f"guidance.model_params.path={json.dumps(args.sd)}",
                               f"regularizer.model_params.path={json.dumps(args.mvdream)}",
                               "edit.batch_size=4"]  # MVDream's 4 views a sample  # fmt: skip
    else:
        print("# sd-mvdream: skipped (pass --sd and --mvdream exports to include it)")
    tmp = Path(tempfile.mkdtemp(prefix="gaussedit-same-bytes-"))
    results = {}
    try:
        for label, fill in ((args.against, lambda d: copy_revision(args.against, d)), ("working tree", copy_working_tree)):
            tree = tmp / ("before" if label == args.against else "after") / "repo"
            tree.mkdir(parents=True)
            fill(tree)
            start = time.monotonic()
            runs = run_jobs(tree, tree.parent / "out", extra)
            results[label] = {name: digests(run) for name, run in runs.items()}
            print(f"# {label}: {len(runs)} jobs in {time.monotonic() - start:.0f} s", flush=True)
        before, after = results[args.against], results["working tree"]
        different = 0
        straight = after["mock-plain"]
        for job in after:
            for key, digest in after[job].items():
                same = before.get(job, {}).get(key) == digest
                different += not same
                print(f"{job:14} {key:22} {'same' if same else 'DIFFERENT'}  {digest}")
        resumed_same = all(after["mock-resumed"][k] == straight[k] for k in FILES)
        different += not resumed_same
        print(f"\nmock resumed half-way vs straight (working tree): {'same' if resumed_same else 'DIFFERENT'}")
        print(f"{sum(len(v) for v in after.values())} figures compared: {different} different")
        return 1 if different else 0
    finally:
        if args.keep:
            print(f"# kept {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
