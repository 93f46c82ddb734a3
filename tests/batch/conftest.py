"""Fixtures of the batch tests: the demo scene as a file, the jobs files, and each job's bytes when run alone."""

from __future__ import annotations

from pathlib import Path

import pytest
from batch_helpers import NAMES, jobs_toml

from gaussedit.scene.procedural import cube_on_ground


@pytest.fixture(scope="session")
def demo():
    return cube_on_ground()


@pytest.fixture(scope="session")
def batch_dir(demo, tmp_path_factory) -> Path:
    """A folder holding the scene and the jobs file (relative paths)."""
    from gaussedit.io import save_scene

    folder = tmp_path_factory.mktemp("batch")
    save_scene(demo.gaussians, folder / "scene.ply")
    (folder / "jobs.toml").write_text(jobs_toml(folder / "scene.ply", demo.roi_spec), encoding="utf-8")
    (folder / "long.toml").write_text(jobs_toml(folder / "scene.ply", demo.roi_spec, only="long"), encoding="utf-8")
    return folder


@pytest.fixture(scope="session")
def alone(batch_dir, tmp_path_factory) -> dict[str, bytes]:
    """Each job's edited.ply when run alone, in this process, through the plain edit API (1 torch thread, as the
    batch's jobs have by default; tests/conftest.py sets it)."""
    from gaussedit.batch import load_jobs
    from gaussedit.edit import load_edit_config, run_edit

    out = {}
    root = tmp_path_factory.mktemp("alone")
    for job in load_jobs(batch_dir / "jobs.toml"):
        config = load_edit_config(job.pipeline, job.all_overrides(), roi=job.roi, prompt=job.prompt, seed=job.seed,
                                  iterations=job.iterations)  # fmt: skip
        run_edit(str(job.scene), config, out_dir=root / job.name)
        out[job.name] = (root / job.name / "edited.ply").read_bytes()
    assert tuple(out) == NAMES
    return out
