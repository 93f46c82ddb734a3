"""A batch job's fingerprint (issue 28): it changes with everything that makes the job's bytes and with nothing
else, so a rerun skips exactly the finished jobs whose definition is the same."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from gaussedit.batch.checks import job_fingerprint
from gaussedit.batch.jobs import Job, Resources


@pytest.fixture()
def base(tmp_path: Path) -> Job:
    (tmp_path / "ref").mkdir()
    (tmp_path / "ref" / "a.png").write_bytes(b"image bytes A")
    return Job(index=1, name="horse", scene=tmp_path / "scene.ply", pipeline="mock", roi="box:-1,-1,-1,1,1,1",
               prompt="a red sphere", seed=3, iterations=8, overrides=("edit.batch_size=2",), threads=1,
               image=tmp_path / "ref", category="horse")  # fmt: skip


def fingerprint(job: Job, scene: str = "scene-sha") -> str:
    return job_fingerprint(job, config=object(), scene_fingerprint=scene)


@pytest.mark.parametrize(
    "change",
    [
        {"prompt": "a blue sphere"},
        {"seed": 4},
        {"iterations": 9},
        {"overrides": ("edit.batch_size=4",)},
        {"overrides": ("edit.batch_size=2", "edit.lr.means=0.002")},
        {"roi": "box:-1,-1,-1,1,1,2"},
        {"pipeline": "mock-concept"},
        {"threads": 2},
        {"category": "cow"},
        {"concept_steps": 7},
    ],
    ids=lambda change: ",".join(change),
)
def test_what_makes_the_bytes_changes_the_fingerprint(base: Job, change: dict) -> None:
    assert fingerprint(dataclasses.replace(base, **change)) != fingerprint(base)


def test_the_scene_tensors_and_the_reference_image_bytes_change_it(base: Job) -> None:
    before = fingerprint(base)
    assert fingerprint(base, scene="another-scene-sha") != before
    (base.image / "a.png").write_bytes(b"image bytes B")
    assert fingerprint(base) != before


def test_names_paths_and_resources_do_not(base: Job, tmp_path: Path) -> None:
    before = fingerprint(base)
    moved = tmp_path / "elsewhere"
    moved.mkdir()
    (moved / "a.png").write_bytes((base.image / "a.png").read_bytes())
    same = dataclasses.replace(base, index=5, name="other", scene=tmp_path / "copy.ply", image=moved,
                               resources=Resources(cpus=4, gpus=1, memory=2**30), sweep=2)  # fmt: skip
    assert fingerprint(same) == before


def test_a_concept_file_counts_by_its_bytes_not_its_path(base: Job, tmp_path: Path) -> None:
    first, second = tmp_path / "one.safetensors", tmp_path / "two.safetensors"
    first.write_bytes(b"concept bytes")
    second.write_bytes(b"concept bytes")
    job = dataclasses.replace(base, image=None, concept=first)
    assert fingerprint(dataclasses.replace(job, concept=second)) == fingerprint(job)
    second.write_bytes(b"other concept bytes")
    assert fingerprint(dataclasses.replace(job, concept=second)) != fingerprint(job)
