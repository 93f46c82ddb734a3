"""An edit measures itself at the end (evaluation.metrics): CLIP directional and DINO similarity in the report."""

from __future__ import annotations

import math

import pytest

from gaussedit.edit import load_edit_config, run_edit
from gaussedit.errors import ConfigError


def test_edit_reports_the_papers_metrics(small_scene) -> None:
    config = load_edit_config(
        "mock",
        ["evaluation.metrics=true", "evaluation.prompt_original='a blue cube'", "evaluation.metric_views=3",
         "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32", "init.num_points=300"],
        roi=small_scene.roi_spec, prompt="a red sphere", iterations=30,
    )  # fmt: skip
    report = run_edit(small_scene.gaussians, config).report
    metrics = report["evaluation"]["metrics"]
    assert metrics["prompts"] == {"original": "a blue cube", "edit": "a red sphere"}
    clip = metrics["clip_directional"]["mean"]
    assert clip is not None and math.isfinite(clip) and clip > 0  # blue -> red: the images moved the text's way
    assert 0.0 <= metrics["dino"]["mean"] <= 1.0
    assert len(metrics["clip_directional"]["per_view"]) == 3


def test_metrics_need_the_original_prompt(small_scene) -> None:
    with pytest.raises(ConfigError, match="prompt_original"):
        load_edit_config("mock", ["evaluation.metrics=true"], roi=small_scene.roi_spec, prompt="a red sphere")


def test_eval_command_on_an_edits_output(small_scene, tmp_path, capsys) -> None:
    import json

    from gaussedit.cli.main import main
    from gaussedit.io import save_scene

    scene_file = tmp_path / "scene.ply"
    save_scene(small_scene.gaussians, scene_file)
    config = load_edit_config(
        "mock", ["edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32", "init.num_points=300",
                 "edit.preview.views=2", "edit.preview.width=16", "edit.preview.height=16"],
        roi=small_scene.roi_spec, prompt="a red sphere", iterations=20,
    )  # fmt: skip
    run_edit(scene_file, config, out_dir=tmp_path / "run")
    code = main(["--quiet", "eval", str(scene_file), str(tmp_path / "run" / "edited.ply"), "--prompt-original",
                 "a blue cube", "--prompt-edit", "a red sphere", "--views", "3", "--roi", small_scene.roi_spec])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    figures = json.loads((tmp_path / "run" / "eval" / "eval.json").read_text())
    assert figures["clip_directional"]["mean"] > 0 and 0 <= figures["dino"]["mean"] <= 1
    assert (tmp_path / "run" / "eval" / "contact_sheet.png").is_file()
    assert (tmp_path / "run" / "eval" / "turntable.gif").is_file()
