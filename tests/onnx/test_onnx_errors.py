"""Malformed model folders: one line saying what is missing and which layouts are accepted; exit 2, nothing written."""

from __future__ import annotations

import shutil
from pathlib import Path

import onnx
import pytest

from gaussedit.cli.main import main
from gaussedit.errors import ConfigError
from gaussedit.scene.procedural import cube_on_ground
from gaussedit_onnx.models import OnnxModelConfig, load_onnx_model


@pytest.fixture
def folder(tiny_export, tmp_path: Path) -> Path:
    copy = tmp_path / "model"
    shutil.copytree(tiny_export(layout="diffusers").folder, copy)
    return copy


def load(folder: Path, **params):
    return load_onnx_model(OnnxModelConfig(path=str(folder), resolution=(64, 64), **params))


def edit_graph(path: Path, change) -> None:
    model = onnx.load(str(path))
    change(model.graph)
    onnx.save_model(model, str(path))


def rename_input(graph, old: str, new: str) -> None:
    for value in graph.input:
        if value.name == old:
            value.name = new
    for node in graph.node:
        for i, name in enumerate(node.input):
            if name == old:
                node.input[i] = new


@pytest.mark.parametrize("missing", ["unet/model.onnx", "vae_encoder/model.onnx", "text_encoder/model.onnx"])
def test_missing_model_file(folder: Path, missing: str) -> None:
    (folder / missing).unlink()
    with pytest.raises(ConfigError, match=f"missing {missing}; accepted layouts: diffusers ONNX .* or optimum"):
        load(folder)


def test_missing_external_weights(folder: Path) -> None:
    (folder / "unet" / "weights.pb").unlink()
    with pytest.raises(ConfigError, match="unet/model.onnx stores its weights in weights.pb, which is missing"):
        load(folder)


def test_missing_tokenizer(folder: Path) -> None:
    (folder / "tokenizer" / "merges.txt").unlink()
    with pytest.raises(ConfigError, match="missing tokenizer/vocab.json \\+ tokenizer/merges.txt.*accepted layouts"):
        load(folder)


def test_not_a_folder(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="is not a folder; point path at an ONNX export folder"):
        load(tmp_path / "nowhere")
    with pytest.raises(ConfigError, match="path is not set"):
        load_onnx_model(OnnxModelConfig(path=""))


def test_renamed_input(folder: Path) -> None:
    edit_graph(folder / "text_encoder" / "model.onnx", lambda g: rename_input(g, "input_ids", "tokens"))
    with pytest.raises(ConfigError, match="text_encoder/model.onnx has no input 'input_ids' .*its inputs are: tokens"):
        load(folder)


def test_wrong_rank(folder: Path) -> None:
    def flatten_ids(graph) -> None:
        dims = graph.input[0].type.tensor_type.shape.dim
        del dims[1]

    edit_graph(folder / "text_encoder" / "model.onnx", flatten_ids)
    with pytest.raises(ConfigError, match="input 'input_ids' has rank 1 .*expected rank 2"):
        load(folder)


def test_wrong_vae_output(folder: Path) -> None:
    def rename_output(graph) -> None:
        old = graph.output[0].name
        graph.output[0].name = "latents"
        for node in graph.node:
            for i, name in enumerate(node.output):
                if name == old:
                    node.output[i] = "latents"

    edit_graph(folder / "vae_encoder" / "model.onnx", rename_output)
    with pytest.raises(ConfigError, match="outputs latents; expected latent_sample or latent_parameters"):
        load(folder)


def test_unavailable_provider_names_the_package(folder: Path) -> None:
    with pytest.raises(ConfigError, match="CUDAExecutionProvider.*onnxruntime-gpu"):
        load(folder, providers=["CUDAExecutionProvider"])


def test_export_on_disk_is_never_modified(folder: Path) -> None:
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    load(folder)
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


def test_cli_exit_2_one_line_nothing_written(folder: Path, tmp_path: Path, capsys) -> None:
    from gaussedit.io import save_scene

    scene = cube_on_ground(face_resolution=4, ground_spacing=0.5)
    scene_file = tmp_path / "scene.ply"
    save_scene(scene.gaussians, scene_file)
    scene_bytes = scene_file.read_bytes()
    (folder / "unet" / "model.onnx").unlink()
    out = tmp_path / "run"
    code = main([
        "--quiet", "edit", str(scene_file), "--config", "sd-mvdream", "--roi", scene.roi_spec, "--prompt", "a horse",
        "--set", f"guidance.model_params.path={str(folder)!r}", "--set", f"regularizer.model_params.path={str(folder)!r}",
        "--out", str(out),
    ])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and "missing unet/model.onnx" in err and "accepted layouts" in err
    assert "Traceback" not in err
    assert not out.exists()
    assert scene_file.read_bytes() == scene_bytes
