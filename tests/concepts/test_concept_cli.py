"""``gaussedit concept learn`` and edits with a concept ([concept] path, --image): outputs, errors, resume."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from gaussedit.cli.main import main
from gaussedit.io import save_scene
from gaussedit.scene.procedural import cube_on_ground

REFERENCE = (0.85, 0.25, 0.10)
FAST = ["--steps", "250", "--lr", "0.1", "--batch-size", "4"]
TINY_EDIT = ["--set", "init.num_points=200", "--set", "edit.preview.views=2", "--set", "edit.preview.width=16",
             "--set", "edit.preview.height=16", "--set", "edit.checkpoint_every=2"]  # fmt: skip


def write_images(folder: Path, colour=REFERENCE, n: int = 2) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n):
        array = np.zeros((40, 48 + 8 * k, 3), dtype=np.uint8)
        array[...] = (np.array(colour) * 255).round().astype(np.uint8)
        Image.fromarray(array).save(folder / f"ref{k}.png")
    return folder


@pytest.fixture(scope="module")
def scene(tmp_path_factory: pytest.TempPathFactory):
    scene = cube_on_ground(face_resolution=6, ground_spacing=0.25)
    path = tmp_path_factory.mktemp("scene") / "scene.ply"
    save_scene(scene.gaussians, path)
    return scene, path


def learn(images: Path, out: Path, *extra: str) -> int:
    return main(["--quiet", "concept", "learn", "--images", str(images), "--category", "horse", "--out", str(out),
                 "--config", "mock-concept", *FAST, *extra])  # fmt: skip


@pytest.mark.smoke
def test_learn_writes_a_concept_that_decodes_to_the_reference(tmp_path: Path, capsys) -> None:
    from gaussedit.concepts.files import load_concept
    from gaussedit.guidance.mock_concept import MockConceptConfig, build_concept_model

    images = write_images(tmp_path / "refs")
    a, b = tmp_path / "a.safetensors", tmp_path / "b.safetensors"
    assert learn(images, a) == 0, capsys.readouterr().err
    assert learn(images, b) == 0, capsys.readouterr().err
    assert a.read_bytes() == b.read_bytes()  # same seed, same bytes
    concept = load_concept(a)
    assert concept.token == "<v1>" and concept.category == "horse"
    model = build_concept_model(MockConceptConfig(resolution=(32, 32)))
    colour = model.with_concept(concept).colour("photo of a <v1> horse")
    assert float((colour - torch.tensor(REFERENCE)).abs().max()) < 0.06


@pytest.mark.parametrize(
    "change, message",
    [
        ("exists", "exists; pass --force"),
        ("no-images", "is not a folder or an image file"),
        ("suffix", "must end in .safetensors"),
        ("bad-image", "is not a readable image"),
    ],
)
def test_learn_errors_exit_2_and_write_nothing(tmp_path: Path, capsys, change: str, message: str) -> None:
    images = write_images(tmp_path / "refs")
    out = tmp_path / "c.safetensors"
    if change == "exists":
        out.write_bytes(b"keep")
    if change == "no-images":
        images = tmp_path / "nowhere"
    if change == "suffix":
        out = tmp_path / "c.bin"
    if change == "bad-image":
        (images / "ref0.png").write_bytes(b"not a png")
    code = learn(images, out)
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1
    if change == "exists":
        assert out.read_bytes() == b"keep"
    else:
        assert not out.exists()


def edit(scene, out: Path, *extra: str, iterations: int = 4) -> int:
    spec, path = scene[0].roi_spec, scene[1]
    return main(["--quiet", "edit", str(path), "--config", "mock-concept", "--roi", spec, "--prompt", "a V* horse",
                 "--iterations", str(iterations), "--out", str(out), *TINY_EDIT, *extra])  # fmt: skip


def test_edit_with_a_concept_file(scene, tmp_path: Path, capsys) -> None:
    concept_file = tmp_path / "horse.safetensors"
    assert learn(write_images(tmp_path / "refs"), concept_file) == 0
    out = tmp_path / "run"
    assert edit(scene, out, "--set", f"concept.path={str(concept_file)!r}") == 0, capsys.readouterr().err
    report = json.loads((out / "report.json").read_text())
    assert report["prompts"]["local"]["text"] == "photo of a <v1> horse"
    assert report["concept"]["token"] == "<v1>" and report["concept"]["category"] == "horse"


def test_edit_with_image_learns_once_and_resumes_to_the_same_bytes(scene, tmp_path: Path, monkeypatch, capsys):
    monkeypatch.setenv("GAUSSEDIT_CACHE_DIR", str(tmp_path / "cache"))
    ref = write_images(tmp_path / "refs", n=1) / "ref0.png"
    image = ["--image", str(ref), "--category", "horse", "--concept-steps", "20"]
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert edit(scene, straight, *image) == 0, capsys.readouterr().err
    cached = list((tmp_path / "cache" / "concepts").iterdir())
    assert len(cached) == 1
    assert edit(scene, split, *image, iterations=2) == 0, capsys.readouterr().err
    assert list((tmp_path / "cache" / "concepts").iterdir()) == cached  # learned once
    assert main(["--quiet", "edit", "--resume", str(split), "--iterations", "4"]) == 0, capsys.readouterr().err
    assert (split / "edited.ply").read_bytes() == (straight / "edited.ply").read_bytes()
    report = json.loads((straight / "report.json").read_text())
    assert report["concept"]["fingerprint"] and report["prompts"]["category"]["text"] == "horse"


def test_resume_with_another_concept_is_refused(scene, tmp_path: Path, capsys) -> None:
    from gaussedit.concepts.files import load_concept, save_concept

    concept_file = tmp_path / "horse.safetensors"
    assert learn(write_images(tmp_path / "refs"), concept_file, "--steps", "5") == 0
    out = tmp_path / "run"
    assert edit(scene, out, "--set", f"concept.path={str(concept_file)!r}", iterations=2) == 0, capsys.readouterr().err
    concept = load_concept(concept_file)
    concept.embedding = concept.embedding + 1.0
    save_concept(concept, concept_file)
    capsys.readouterr()
    assert main(["--quiet", "edit", "--resume", str(out), "--iterations", "4"]) == 2
    err = capsys.readouterr().err
    assert "resume with the concept the run started with" in err


def test_image_without_category_is_a_one_line_error(scene, tmp_path: Path, capsys) -> None:
    ref = write_images(tmp_path / "refs", n=1) / "ref0.png"
    out = tmp_path / "run"
    assert edit(scene, out, "--image", str(ref)) == 2
    assert "--image and --category go together" in capsys.readouterr().err
    assert not out.exists()
