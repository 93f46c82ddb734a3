"""The example plugin's own test suite: what a plugin author copies into theirs.

Run it with the plugin installed (``pip install -e examples/gaussedit-example-plugin``, then ``pytest
examples/gaussedit-example-plugin/tests``); gaussedit's CI runs it through ``tests/e2e/test_example_plugin_suite.py``.
Each ``check_*`` call builds the component through its entry point, as a pipeline does, and raises a one-line
``ConformanceError`` naming the broken check.
"""

from __future__ import annotations

import json

from gaussedit.edit import EditEngine
from gaussedit.registry import Registry
from gaussedit.testing import check_guidance, check_model, check_stage


def test_the_model_keeps_the_diffusion_model_contract() -> None:
    report = check_model("example-flat-color", {"color": [0.0, 0.0, 1.0]})
    assert "denoiser-shape" in report and "edit" in report  # a short SDS edit with it ran


def test_the_guidance_keeps_the_guidance_contract() -> None:
    report = check_guidance("example-brightness", {"target": 0.3})
    assert "guidance-output" in report and "guidance-gradient" in report


def test_the_stage_resumes_byte_exact() -> None:
    report = check_stage("example-smooth-colors", {"steps": 3})
    assert "resume" in report


def test_the_guidance_drives_an_edit(gaussedit_tiny_config, gaussedit_demo_scene, gaussedit_registry) -> None:
    config = gaussedit_tiny_config("mock", "guidance={name = 'example-brightness', target = 0.9}", iterations=4)
    result = EditEngine(gaussedit_demo_scene.gaussians, config, registry=gaussedit_registry).run()
    curve = result.report["loss_curve"]
    assert result.report["status"] == "finished" and len(curve["loss"]) == 4
    assert all("loss_brightness" in terms for terms in curve["terms"])  # its term, step by step in the report


def test_the_hook_logs_and_keeps_each_runs_settings_apart(gaussedit_tiny_config, gaussedit_demo_scene, tmp_path,
                                                          caplog) -> None:  # fmt: skip
    registry = Registry()
    assert "example-loss-logger" in registry.names_of_hooks()
    info = next(p for p in registry.plugins() if p.name == "example-loss-logger")
    assert info.status == "ok" and info.description.startswith("Logs the loss every N iterations")
    caplog.set_level("INFO", logger="gaussedit_example_plugin")
    every_two = gaussedit_tiny_config("mock", "hooks.example-loss-logger.every=2", iterations=4)
    EditEngine(gaussedit_demo_scene.gaussians, every_two, registry=registry, out_dir=tmp_path / "a").run()
    assert [r.message.split()[2] for r in caplog.records if "example-loss-logger" in r.message] == ["1", "2", "4"]
    caplog.clear()
    defaults = gaussedit_tiny_config("mock", iterations=4)  # a second run in the same process: every = 50 again
    EditEngine(gaussedit_demo_scene.gaussians, defaults, registry=registry, out_dir=tmp_path / "b").run()
    assert [r.message.split()[2] for r in caplog.records if "example-loss-logger" in r.message] == ["1"]
    saved = json.loads((tmp_path / "b" / "example-losses.json").read_text())
    assert len(saved["losses"]) == 4
