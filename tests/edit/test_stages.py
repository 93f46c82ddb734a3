"""A run's sequence of stages (issue 21): ``[stages] order``, its rules, plugin stages between the SDS loop and
refinement, their checkpoints, and resume inside them with the same bytes."""

from __future__ import annotations

import json
import os
import signal
from importlib import metadata
from pathlib import Path

import pytest

from gaussedit.edit import EditEngine, EditInterrupted, load_edit_config, run_edit
from gaussedit.errors import ConfigError
from gaussedit.protocols import Stage, StageState
from gaussedit.registry import KINDS, Registry
from gaussedit.run.folder import list_checkpoints
from gaussedit.testing import check_stage

REPO = Path(__file__).resolve().parents[2]
ORDER = '["initialize", "optimize", "example-smooth-colors", "refine"]'


@pytest.fixture()
def registry(monkeypatch) -> Registry:
    """The installed components plus the example plugin's stage (its source folder on sys.path)."""
    monkeypatch.syspath_prepend(str(REPO / "examples" / "gaussedit-example-plugin" / "src"))
    core = [ep for group in KINDS.values() for ep in metadata.entry_points(group=group)]
    stage = metadata.EntryPoint("example-smooth-colors", "gaussedit_example_plugin.stage:SPEC", "gaussedit.stages")
    return Registry([*core, stage])


def config(tiny_config, *overrides: str, iterations: int = 4):
    return tiny_config("refine.iterations=2", "refine.views=2", "edit.checkpoint_every=2", *overrides,
                       iterations=iterations)  # fmt: skip


def test_the_default_order_is_the_papers(tiny_config) -> None:
    assert tiny_config().stages.order == ["initialize", "optimize", "refine"]


@pytest.mark.parametrize(
    ("order", "message"),
    [
        ('["optimize", "refine"]', r"stages\.order must start with 'initialize'"),
        ('["initialize", "refine", "optimize"]', r"they run in the order initialize, optimize, refine"),
        ('["initialize", "optimize", "optimize"]', r"names 'optimize' twice"),
        ('["initialize", "refine", "example-smooth-colors"]', r"puts 'example-smooth-colors' after 'refine'"),
    ],
)
def test_bad_orders_are_one_line_errors(tiny_config, order: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        tiny_config(f"stages.order={order}")


def test_params_of_a_stage_not_in_the_order_are_refused(tiny_config) -> None:
    with pytest.raises(ConfigError, match=r"stages\.params\.nope: no such stage"):
        tiny_config("stages.params.nope.steps=2")


def test_an_unknown_stage_names_the_key(small_scene, tiny_config) -> None:
    cfg = tiny_config('stages.order=["initialize", "optimize", "no-such-stage"]')
    with pytest.raises(Exception, match="no-such-stage"):
        EditEngine(small_scene.gaussians, cfg)


def test_dropping_refine_by_order_is_refine_off(small_scene, tiny_config) -> None:
    dropped = run_edit(small_scene.gaussians, config(tiny_config, 'stages.order=["initialize", "optimize"]'))
    off = run_edit(small_scene.gaussians, config(tiny_config, "refine.iterations=0"))
    assert dropped.edited.equal(off.edited) and dropped.report["refine"] is None


def test_dropping_optimize_leaves_the_initialized_gaussians(small_scene, tiny_config) -> None:
    result = run_edit(small_scene.gaussians, config(tiny_config, 'stages.order=["initialize"]'))
    engine = EditEngine(small_scene.gaussians, config(tiny_config))
    assert result.edited.equal(engine.ctx.edited()) and result.report["iterations"]["local_steps"] == 0


def test_the_example_stage_passes_the_conformance_kit(registry) -> None:
    report = check_stage("example-smooth-colors", {"steps": 4, "rate": 0.5}, registry=registry)
    assert {"stage-type", "edit", "report", "build-deterministic", "resume"} <= set(report.checks)


def test_a_plugin_stage_runs_between_the_loop_and_refinement(small_scene, tiny_config, registry) -> None:
    cfg = config(tiny_config, f"stages.order={ORDER}", "stages.params.example-smooth-colors.steps=3")
    result = EditEngine(small_scene.gaussians, cfg, registry=registry).run()
    stage = result.report["stages"]
    assert stage["order"] == ["initialize", "optimize", "example-smooth-colors", "refine"]
    assert stage["example-smooth-colors"]["steps"] == 3 and stage["example-smooth-colors"]["last_step_mean_change"] > 0
    assert result.report["refine"]["iterations"] == 2  # refinement ran after it
    plain = EditEngine(small_scene.gaussians, config(tiny_config), registry=registry).run()
    assert not result.edited.equal(plain.edited)  # the stage changed the colours


def test_ctrl_c_inside_a_plugin_stage_resumes_to_the_same_bytes(small_scene, tiny_config, registry, tmp_path) -> None:
    """A real Ctrl-C (SIGINT to this process) before the third of 5 smoothing steps, then --resume: the bytes of a
    straight run. Checkpoints are numbered after the SDS iterations (4 + the stage's steps), refinement's after
    the stage's."""
    sets = (f"stages.order={ORDER}", "stages.params.example-smooth-colors.steps=5",
            "stages.params.example-smooth-colors.checkpoint_every=2", "edit.keep_checkpoints=20")  # fmt: skip
    straight = run_edit(small_scene.gaussians, config(tiny_config, *sets), registry=registry, out_dir=tmp_path / "a")
    names = [p.name for p in list_checkpoints(tmp_path / "a")]
    assert names == [f"step-{n:06d}.safetensors" for n in (2, 4, 6, 8, 9, 11)]  # loop 2, 4; stage 6, 8, 9; refined

    from gaussedit_example_plugin import stage as example

    original = example.SmoothColorsStage.run

    def run_with_ctrl_c(self, context):
        asked = [0]

        class CtrlC:
            def __getattr__(self, name):
                return getattr(context, name)

            def should_stop(self):
                asked[0] += 1
                if asked[0] == 3:
                    os.kill(os.getpid(), signal.SIGINT)  # the run's guard turns it into a stop request
                return context.should_stop()

        return original(self, CtrlC())

    example.SmoothColorsStage.run = run_with_ctrl_c
    try:
        with pytest.raises(EditInterrupted) as stopped:
            run_edit(small_scene.gaussians, config(tiny_config, *sets), registry=registry, out_dir=tmp_path / "b")
    finally:
        example.SmoothColorsStage.run = original
    assert stopped.value.step == 4 + 2 and stopped.value.checkpoint.name == "step-000006.safetensors"
    resumed = run_edit(small_scene.gaussians, config(tiny_config, *sets), registry=registry, resume=tmp_path / "b")
    assert resumed.edited.equal(straight.edited)
    report = json.loads((tmp_path / "b" / "report.json").read_text())
    assert report["stages"]["example-smooth-colors"] == straight.report["stages"]["example-smooth-colors"]


def test_the_stage_protocols_are_runtime_checkable(registry) -> None:
    from gaussedit_example_plugin.stage import SmoothColorsConfig, SmoothColorsStage

    stage = SmoothColorsStage(SmoothColorsConfig())
    assert isinstance(stage, Stage) and isinstance(stage.state(), StageState)
