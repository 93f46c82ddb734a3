"""A short edit with sd-onnx alternating with mvdream-onnx (the shipped sd-mvdream pipeline on tiny exports),
through the CLI and the API: same seed -> same bytes, Gaussians outside the ROI bit-identical, resume = straight."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from gaussedit.cli.main import main
from gaussedit.edit import load_edit_config, run_edit
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.roi import parse_roi
from gaussedit.io import load_scene
from onnx_edit_settings import edit_overrides

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scene_file(cube_scene_file):
    return cube_scene_file


@pytest.fixture(scope="module")
def models(tiny_export):
    return tiny_export(layout="optimum"), tiny_export(layout="diffusers", multiview=True)


def overrides(models) -> list[str]:
    sd, mv = models
    return edit_overrides(sd.folder, mv.folder)


def cli_edit(scene_file, models, out: Path, *extra: str) -> int:
    scene, path = scene_file
    args = ["--quiet", "edit", str(path), "--config", "sd-mvdream", "--roi", scene.roi_spec, "--prompt", "a V* horse",
            "--iterations", "4", "--seed", "3", "--out", str(out)]  # fmt: skip
    for item in overrides(models):
        args += ["--set", item]
    return main(args + list(extra))


def test_cli_edit_is_deterministic_and_keeps_the_rest(scene_file, models, tmp_path: Path, capsys) -> None:
    scene, path = scene_file
    a, b = tmp_path / "a", tmp_path / "b"
    assert cli_edit(scene_file, models, a) == 0, capsys.readouterr().err
    assert cli_edit(scene_file, models, b) == 0, capsys.readouterr().err
    assert (a / "edited.ply").read_bytes() == (b / "edited.ply").read_bytes()

    report = json.loads((a / "report.json").read_text())
    guidance = report["loss_curve"]["guidance"]
    assert guidance == ["primary", "regularizer", "primary", "regularizer"]
    assert report["prompts"]["regularizer"]["text"] == "a horse"  # the category word replaces the concept token

    original = load_scene(path)
    inside = parse_roi(scene.roi_spec).contains(original.means)
    edited = load_scene(a / "edited.ply")
    n_out = int((~inside).sum())
    untouched = edited.subset(torch.arange(n_out))
    assert scene_fingerprint(untouched) == scene_fingerprint(original.subset(~inside))
    assert len(edited) == n_out + min(300, int(inside.sum()))


def test_api_matches_cli_and_resume_gives_the_same_bytes(scene_file, models, tmp_path: Path, capsys) -> None:
    scene, path = scene_file
    straight = tmp_path / "straight"
    assert cli_edit(scene_file, models, straight) == 0, capsys.readouterr().err

    config = load_edit_config("sd-mvdream", overrides(models), roi=scene.roi_spec, prompt="a V* horse", seed=3,
                              iterations=2)  # fmt: skip
    first = tmp_path / "api"
    result = run_edit(path, config, out_dir=first, pipeline_label="sd-mvdream")
    assert result.report["loss_curve"]["guidance"] == ["primary", "regularizer"]
    code = main(["--quiet", "edit", "--resume", str(first), "--iterations", "4"])
    assert code == 0, capsys.readouterr().err
    assert (first / "edited.ply").read_bytes() == (straight / "edited.ply").read_bytes()


@pytest.mark.smoke
def test_image_prompt_edit_with_the_tiny_models_resumes_to_the_same_bytes(
    scene_file, models, tmp_path: Path, monkeypatch, capsys
) -> None:
    import numpy as np
    from PIL import Image

    monkeypatch.setenv("GAUSSEDIT_CACHE_DIR", str(tmp_path / "cache"))
    ref = tmp_path / "ref.png"
    Image.fromarray(np.full((48, 48, 3), (200, 60, 30), dtype=np.uint8)).save(ref)
    image = ("--image", str(ref), "--category", "horse", "--concept-steps", "3")
    straight, split = tmp_path / "straight", tmp_path / "split"
    assert cli_edit(scene_file, models, straight, *image) == 0, capsys.readouterr().err
    report = json.loads((straight / "report.json").read_text())
    assert report["prompts"]["local"]["text"] == "a <v1> horse"
    assert report["prompts"]["regularizer"]["text"] == "a horse"
    assert report["concept"]["attention_layers"] == 2  # the tiny UNet's attn2.to_k and attn2.to_v
    assert len(list((tmp_path / "cache" / "concepts").iterdir())) == 1

    scene, path = scene_file
    args = ["--quiet", "edit", str(path), "--config", "sd-mvdream", "--roi", scene.roi_spec, "--prompt", "a V* horse",
            "--iterations", "2", "--seed", "3", "--out", str(split), *image]  # fmt: skip
    for item in overrides(models):
        args += ["--set", item]
    assert main(args) == 0, capsys.readouterr().err
    assert main(["--quiet", "edit", "--resume", str(split), "--iterations", "4"]) == 0, capsys.readouterr().err
    assert (split / "edited.ply").read_bytes() == (straight / "edited.ply").read_bytes()


def test_a_recipe_reruns_an_onnx_edit_and_refuses_a_changed_model(scene_file, models, tmp_path: Path, capsys):
    """``gaussedit edit --recipe``: the same bytes with the same exports; a changed weight in the primary model's
    export (a valid graph, another fingerprint) is one line naming the model, exit 2, nothing written."""
    import shutil

    import numpy as np
    import onnx
    from onnx import numpy_helper

    sd, mv = models
    copy = tmp_path / "sd"
    shutil.copytree(sd.folder, copy)
    scene, path = scene_file
    run = tmp_path / "run"
    args = ["--quiet", "edit", str(path), "--config", "sd-mvdream", "--roi", scene.roi_spec, "--prompt", "a V* horse",
            "--iterations", "2", "--seed", "3", "--out", str(run)]  # fmt: skip
    for item in edit_overrides(copy, mv.folder):
        args += ["--set", item]
    assert main(args) == 0, capsys.readouterr().err
    rerun = tmp_path / "rerun"
    assert main(["--quiet", "edit", "--recipe", str(run / "layer.safetensors"), "--out", str(rerun)]) == 0
    assert (rerun / "edited.ply").read_bytes() == (run / "edited.ply").read_bytes()

    graph = max(copy.rglob("*.onnx"), key=lambda p: p.stat().st_size)
    model = onnx.load(str(graph))
    tensor = next(t for t in model.graph.initializer if t.data_type == onnx.TensorProto.FLOAT and t.dims)
    changed = numpy_helper.to_array(tensor).copy()
    changed.flat[0] += np.float32(0.25)
    tensor.CopyFrom(numpy_helper.from_array(changed, tensor.name))
    onnx.save(model, str(graph))
    capsys.readouterr()
    assert main(["edit", "--recipe", str(run / "layer.safetensors"), "--out", str(tmp_path / "changed")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the guidance model" in err[0] and "is not the recipe's" in err[0], err
    assert not (tmp_path / "changed").exists()
