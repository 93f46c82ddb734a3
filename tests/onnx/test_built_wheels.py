"""Real packages: ``python -m build`` makes an sdist and a wheel of the core and of each first-party plugin (the wheel
built from the sdist, so a file the sdist leaves out is missing from the wheel too); the wheels hold every module,
the built-in pipelines and the entry points; installed (not editable) into a fresh venv, outside the source tree,
they run ``gaussedit demo``, ``concept learn`` and an image-prompt ``sd-onnx`` + ``mvdream-onnx`` edit on tiny
exports.

The fresh venv gets this environment's dependencies (the pins, under ``make``) through a ``.pth`` line to a folder
of links to them, without this environment's own (editable) gaussedit distributions; .ci/run's newest lane
installs the same wheels with their dependencies from the registry's newest releases.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest
from onnx_edit_settings import edit_overrides

pytestmark = [pytest.mark.slow, pytest.mark.smoke]

ROOT = Path(__file__).resolve().parents[2]
PROJECTS = {
    "gaussedit": ROOT,
    "gaussedit_cpu": ROOT / "plugins" / "gaussedit-cpu",
    "gaussedit_onnx": ROOT / "plugins" / "gaussedit-onnx",
    "gaussedit_gsplat": ROOT / "plugins" / "gaussedit-gsplat",
}
OWN_DISTRIBUTIONS = ("gaussedit", "__editable__", "_gaussedit", "__pycache__")


def tracked_files(root: Path) -> list[Path]:
    """The files a clean clone has (``git ls-files``), else every file outside build outputs."""
    try:
        listed = subprocess.run(["git", "-C", str(root), "ls-files", "-z"], capture_output=True, check=True).stdout
        return [Path(name) for name in listed.decode().split("\0") if name and (root / name).is_file()]
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", ".venv", ".venv-newest", "build", "dist", "__pycache__", ".pytest_cache"}
        return [p.relative_to(root) for p in root.rglob("*")
                if p.is_file() and not skip.intersection(p.relative_to(root).parts)]  # fmt: skip


def run(args: list, cwd: Path, **env: str) -> subprocess.CompletedProcess:
    full_env = {**os.environ, **env}
    full_env.pop("PYTHONPATH", None)
    done = subprocess.run([str(a) for a in args], cwd=cwd, env=full_env, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, f"{args[:3]} -> {done.returncode}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def wheels(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    pytest.importorskip("build", reason="python -m build needs the 'build' package (the test extra)")
    source = tmp_path_factory.mktemp("source")
    for name in tracked_files(ROOT):
        (source / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / name, source / name)
    dist = tmp_path_factory.mktemp("dist")
    for project in PROJECTS.values():
        run([sys.executable, "-m", "build", "--no-isolation", "--outdir", dist, source / project.relative_to(ROOT)],
            cwd=source)  # fmt: skip
    built = {}
    for package in PROJECTS:
        found = sorted(dist.glob(f"{package}-*.whl")), sorted(dist.glob(f"{package}-*.tar.gz"))
        assert [len(f) for f in found] == [1, 1], f"{package}: {sorted(p.name for p in dist.iterdir())}"
        built[package] = found[0][0]
    return built


def test_each_wheel_holds_its_modules_data_files_and_entry_points(wheels: dict[str, Path]) -> None:
    import tomllib

    for package, project in PROJECTS.items():
        with zipfile.ZipFile(wheels[package]) as wheel:
            names = set(wheel.namelist())
            entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
            declared = wheel.read(entry_points).decode()
        package_dir = project / package
        expected = {p.relative_to(project).as_posix() for p in package_dir.rglob("*")
                    if p.is_file() and "__pycache__" not in p.parts and p.suffix in (".py", ".toml", ".typed")}  # fmt: skip
        assert expected - names == set(), f"{wheels[package].name} lacks {sorted(expected - names)}"
        groups = tomllib.loads((project / "pyproject.toml").read_text())["project"].get("entry-points", {})
        for group, points in groups.items():
            assert f"[{group}]" in declared, f"{wheels[package].name}: no [{group}] entry points"
            for name, target in points.items():
                assert f"{name} = {target}" in declared, f"{wheels[package].name}: {group} {name} missing"
    with zipfile.ZipFile(wheels["gaussedit"]) as wheel:
        pipelines = {n for n in wheel.namelist() if n.startswith("gaussedit/pipelines/") and n.endswith(".toml")}
    assert {f"gaussedit/pipelines/{p.name}" for p in (ROOT / "gaussedit" / "pipelines").glob("*.toml")} == pipelines


@pytest.fixture(scope="module")
def installed(wheels: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the four wheels installed (no editable code), seeing this environment's dependencies."""
    root = tmp_path_factory.mktemp("fresh")
    env = root / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", env], cwd=root)
    python = env / "bin" / "python"
    deps = root / "deps"
    deps.mkdir()
    for site in {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}:
        for entry in Path(site).iterdir():
            if not entry.name.lower().startswith(OWN_DISTRIBUTIONS) and not entry.name.endswith(".pth"):
                if not (deps / entry.name).exists():
                    (deps / entry.name).symlink_to(entry)
    fresh_site = Path(run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          cwd=root).stdout.strip())  # fmt: skip
    (fresh_site / "zz-dependencies.pth").write_text(f"{deps}\n")
    run([sys.executable, "-m", "pip", "--python", python, "install", "--quiet", "--disable-pip-version-check",
         "--no-deps", "--no-index", *wheels.values()], cwd=root)  # fmt: skip
    return env


def test_installed_wheels_are_what_runs(installed: Path, tmp_path: Path) -> None:
    where = run([installed / "bin" / "python", "-c",
                 "import json, gaussedit, gaussedit_cpu, gaussedit_onnx, gaussedit.pipelines as p;"
                 "from importlib.resources import files;"
                 "print(json.dumps([gaussedit.__file__, gaussedit_cpu.__file__, gaussedit_onnx.__file__,"
                 " sorted(f.name for f in files(p).iterdir() if f.name.endswith('.toml'))]))"],
                cwd=tmp_path).stdout  # fmt: skip
    *modules, pipelines = json.loads(where)
    assert all(str(installed) in m and "site-packages" in m for m in modules), modules
    assert "mock.toml" in pipelines and "sd-mvdream.toml" in pipelines
    plugins = run([installed / "bin" / "gaussedit", "plugins"], cwd=tmp_path).stdout
    for component in ("cpu", "sd-onnx", "mvdream-onnx", "clip-onnx", "mock-shape"):
        assert component in plugins, plugins


def test_installed_wheels_run_the_demo(installed: Path, tmp_path: Path) -> None:
    run([installed / "bin" / "python", "-m", "gaussedit_cpu.warmup"], cwd=tmp_path)  # the kernels' first compile
    run([installed / "bin" / "gaussedit", "--quiet", "demo", "--out", "demo", "--iterations", "40"], cwd=tmp_path)
    report = json.loads((tmp_path / "demo" / "report.json").read_text())
    assert report["status"] == "finished", report.get("status")
    for name in ("input.ply", "edited.ply", "before.png", "after.png", "turntable.mp4"):
        assert (tmp_path / "demo" / name).stat().st_size > 0, name


def test_installed_wheels_learn_a_concept_and_edit_with_sd_and_mvdream(
    installed: Path, tiny_export, cube_scene_file, tmp_path: Path
) -> None:
    import numpy as np
    from PIL import Image


    sd, mv = tiny_export(layout="optimum"), tiny_export(layout="diffusers", multiview=True)
    scene, path = cube_scene_file
    refs = tmp_path / "refs"
    refs.mkdir()
    Image.fromarray(np.full((48, 48, 3), (200, 60, 30), dtype=np.uint8)).save(refs / "ref.png")
    sets = [arg for item in edit_overrides(sd.folder, mv.folder) for arg in ("--set", item)]
    gaussedit = installed / "bin" / "gaussedit"
    cache = {"GAUSSEDIT_CACHE_DIR": str(tmp_path / "cache")}
    run([gaussedit, "--quiet", "concept", "learn", "--images", refs, "--category", "horse", "--out", "horse.safetensors",
         "--config", "sd-mvdream", "--steps", "3", *sets], cwd=tmp_path, **cache)  # fmt: skip
    assert (tmp_path / "horse.safetensors").stat().st_size > 0
    run([gaussedit, "--quiet", "edit", path, "--config", "sd-mvdream", "--roi", scene.roi_spec, "--prompt", "a V* horse",
         "--iterations", "4", "--seed", "3", "--out", "run", "--image", refs, "--category", "horse",
         "--concept-steps", "3", *sets], cwd=tmp_path, **cache)  # fmt: skip
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["status"] == "finished"
    assert report["loss_curve"]["guidance"] == ["primary", "regularizer", "primary", "regularizer"]
    assert report["prompts"]["local"]["text"] == "a <v1> horse"
    assert report["prompts"]["regularizer"]["text"] == "a horse"
    assert (tmp_path / "run" / "edited.ply").stat().st_size > 0
