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
