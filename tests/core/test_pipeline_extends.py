"""``extends``: a pipeline file laid over a built-in or another file, validated like any pipeline."""

import json
from pathlib import Path

import pytest

from gaussedit.config import load_pipeline_mapping
from gaussedit.config.pipeline import merge_pipelines, read_pipeline_mapping
from gaussedit.edit.config import load_edit_config
from gaussedit.errors import ConfigError


def write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def test_a_file_over_a_builtin_changes_only_what_it_says(tmp_path):
    base, _ = load_pipeline_mapping("mock")
    child = write(tmp_path / "short.toml", 'extends = "mock"\n[edit]\niterations = 40\n[guidance]\ncfg_scale = 2.0\n')
    data, label = load_pipeline_mapping(child)
    assert label == str(child) and "extends" not in data
    assert data["edit"]["iterations"] == 40 and data["edit"]["batch_size"] == base["edit"]["batch_size"]
    assert data["guidance"] == {**base["guidance"], "cfg_scale": 2.0}  # same component: merged, model_params kept
    assert {k: v for k, v in data.items() if k not in ("edit", "guidance")} == {
        k: v for k, v in base.items() if k not in ("edit", "guidance")}  # fmt: skip
    config = load_edit_config(child, ["edit.p_local=0.25"])  # validated as a whole; --set applies on top
    assert config.edit.iterations == 40 and config.edit.p_local == 0.25


def test_another_component_replaces_the_base_section_whole(tmp_path):
    child = write(tmp_path / "c.toml", 'extends = "mock"\n[guidance]\nname = "color-prior"\ncolor = [1.0, 0.0, 0.0]\n')
    data, _ = load_pipeline_mapping(child)
    assert data["guidance"] == {"name": "color-prior", "color": [1.0, 0.0, 0.0]}  # no SDS model or cfg_scale left
    assert load_edit_config(child).guidance.name == "color-prior"


def test_arrays_replace_and_chains_resolve_relative_to_each_file(tmp_path):
    (tmp_path / "bases").mkdir()
    write(tmp_path / "bases" / "mid.toml", 'extends = "mock"\nseed = 7\n[edit]\nresolution = [32, 32]\n')
    top = write(tmp_path / "top.toml", 'extends = "bases/mid.toml"\n[edit]\nresolution = [48, 40]\n')
    data, _ = load_pipeline_mapping(top)
    assert data["seed"] == 7 and data["edit"]["resolution"] == [48, 40] and data["renderer"]["name"] == "cpu"
    assert merge_pipelines({"a": {"x": [1, 2], "y": 1}}, {"a": {"x": [3]}}) == {"a": {"x": [3], "y": 1}}


def test_another_model_drops_the_base_models_parameters() -> None:
    base = {"guidance": {"name": "sds", "model": "mock-shape", "cfg_scale": 1.0, "model_params": {"renderer": "cpu"}}}
    other = merge_pipelines(base, {"guidance": {"model": "sd-onnx"}})
    assert other["guidance"] == {"name": "sds", "model": "sd-onnx", "cfg_scale": 1.0}
    given = merge_pipelines(base, {"guidance": {"model": "sd-onnx", "model_params": {"path": "/m"}}})
    assert given["guidance"]["model_params"] == {"path": "/m"}  # taken whole, not merged with mock-shape's
    same = merge_pipelines(base, {"guidance": {"model": "mock-shape", "model_params": {"resolution": [32, 32]}}})
    assert same["guidance"]["model_params"] == {"renderer": "cpu", "resolution": [32, 32]}


@pytest.mark.parametrize(
    "files, message",
    [
        ({"a.toml": 'extends = "b.toml"\n', "b.toml": 'extends = "a.toml"\n'}, "makes a cycle"),
        ({"a.toml": 'extends = "a.toml"\n'}, "makes a cycle"),
        ({"a.toml": 'extends = "missing.toml"\n'}, "extends 'missing.toml': pipeline file"),
        ({"a.toml": 'extends = "mokc"\n'}, "extends 'mokc': unknown pipeline 'mokc'"),
        ({"a.toml": "extends = 3\n"}, "extends: expected a built-in pipeline name or a .toml path, got 3"),
        ({"a.toml": 'extends = "b.toml"\n', "b.toml": "[edit\n"}, "extends 'b.toml':"),
    ],
)
def test_bad_extends_is_one_config_error_naming_the_file(tmp_path, files, message):
    for name, text in files.items():
        write(tmp_path / name, text)
    with pytest.raises(ConfigError, match="a.toml") as caught:
        read_pipeline_mapping(tmp_path / "a.toml")
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_the_cli_runs_an_extending_pipeline(tmp_path):
    from gaussedit.cli.main import main
    from gaussedit.io import save_scene
    from gaussedit.scene.procedural import cube_on_ground

    scene = cube_on_ground(face_resolution=4, ground_spacing=0.5)
    save_scene(scene.gaussians, tmp_path / "scene.ply")
    pipeline = write(tmp_path / "p.toml", 'extends = "mock"\n[edit]\niterations = 2\n[init]\nnum_points = 300\n')
    out = tmp_path / "out"
    assert main(["edit", str(tmp_path / "scene.ply"), "--config", str(pipeline), "--roi", scene.roi_spec,
                 "--prompt", "a red sphere", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "finished" and len(report["loss_curve"]["loss"]) == 2
