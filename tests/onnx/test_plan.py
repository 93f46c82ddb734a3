"""The memory and time plan (issue 20): read from the export's shapes without loading it, printed by
``gaussedit edit --plan`` with nothing written, and a run that cannot fit refused before any model is loaded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from gaussedit.cli.main import main
from gaussedit.edit import load_edit_config
from gaussedit.edit.plan import edit_plan
from gaussedit.registry import Registry
from gaussedit_onnx import plan as plan_module
from gaussedit_onnx.plan import graph_profile


@pytest.fixture(scope="module")
def scene_file(cube_scene_file):
    return cube_scene_file


def test_graph_profile_counts_shapes_and_flops_without_the_weights(tmp_path: Path) -> None:
    from gaussedit_onnx.export import export_module

    conv = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3, padding=1), torch.nn.SiLU(), torch.nn.Conv2d(8, 4, 1))
    path = export_module(conv, [torch.rand(1, 3, 16, 16)], tmp_path / "c" / "model.onnx", input_names=["sample"],
                         output_names=["y"], dynamic_axes={"sample": {0: "b", 2: "h", 3: "w"}},
                         external_data="weights.pb")  # fmt: skip
    profile = graph_profile(path, (("sample", (2, 3, 32, 32)),))
    assert profile.unknown == 0
    flops = 2 * (2 * 8 * 32 * 32) * (3 * 9) + 2 * (2 * 4 * 32 * 32) * 8
    assert profile.flops == flops
    act = 2 * 8 * 32 * 32 * 4  # the first conv's output, float32
    assert profile.total == 3 * act + 2 * 4 * 32 * 32 * 4  # conv, sigmoid, mul outputs + the last conv's
    # conv1 keeps its input (the image), the SiLU only x (conv1's output), conv2 its input (the SiLU's output)
    assert profile.saved == 2 * 3 * 32 * 32 * 4 + 2 * act
    assert profile.weights == sum(p.stat().st_size for p in path.parent.iterdir())


def test_edit_plan_of_an_onnx_pipeline_adds_up(tiny_export, scene_file) -> None:
    scene, _ = scene_file
    pipe = tiny_export()
    config = load_edit_config("mock", ["guidance.model='sd-onnx'", f"guidance.model_params={{path={str(pipe.folder)!r}}}",
                                       "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32"],
                              roi=scene.roi_spec, prompt="a horse", iterations=100)  # fmt: skip
    plan = edit_plan(config, Registry(), scene_count=len(scene.gaussians))
    model = plan.models["guidance"]
    cfg = float(config.guidance.params.get("cfg_scale", 1.0)) != 1.0
    assert model.settings["unet_rows_per_call"] == (2 if cfg else 1) * config.edit.batch_size  # tiny rows: one call
    assert model.settings["vae_backward"]["stored_images"] == config.edit.batch_size
    weights = sum(i.bytes for i in model.resident)
    files = sum(p.stat().st_size for name in ("unet", "text_encoder", "vae_decoder", "vae_encoder")
                for p in (pipe.folder / name).iterdir() if p.suffix != ".json")  # fmt: skip
    assert weights == files + (pipe.folder / "vae_encoder" / "model.onnx").stat().st_size  # + the twin's copy
    assert plan.peak_bytes == sum(i.bytes for _, i in plan.items)  # one model: everything at once
    assert plan.seconds_per_iteration > 0 and plan.fits
    assert any("unet" in line for line in plan.lines())


def test_plan_command_prints_and_writes_nothing(tiny_export, scene_file, tmp_path: Path, capsys) -> None:
    scene, path = scene_file
    pipe = tiny_export()
    out = tmp_path / "never"
    code = main(["--quiet", "edit", str(path), "--config", "mock", "--roi", scene.roi_spec, "--prompt", "a horse",
                 "--set", "guidance.model='sd-onnx'", "--set", f"guidance.model_params={{path={str(pipe.folder)!r}}}",
                 "--out", str(out), "--plan"])  # fmt: skip
    printed = capsys.readouterr()
    assert code == 0, printed.err
    assert "expected peak" in printed.out and "per iteration" in printed.out
    assert not out.exists()


def test_an_edit_that_cannot_fit_is_refused_before_loading(tiny_export, scene_file, tmp_path: Path, capsys,
                                                           monkeypatch) -> None:  # fmt: skip
    import gaussedit.edit.plan as edit_plan_module
    import gaussedit_onnx.models as models

    scene, path = scene_file
    pipe = tiny_export()
    monkeypatch.setattr(edit_plan_module, "available_memory", lambda: 1024)
    monkeypatch.setattr(edit_plan_module, "current_rss", lambda: 0)
    monkeypatch.setattr(models, "load_onnx_model", lambda *a, **k: pytest.fail("a model was loaded"))
    out = tmp_path / "run"
    code = main(["--quiet", "edit", str(path), "--config", "mock", "--roi", scene.roi_spec, "--prompt", "a horse",
                 "--set", "guidance.model='sd-onnx'", "--set", f"guidance.model_params={{path={str(pipe.folder)!r}}}",
                 "--out", str(out)])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "needs at least" in err and "unet_batch" in err
    assert not out.exists()


def test_the_calibration_is_short_and_positive() -> None:
    plan_module.calibrate_gflops.cache_clear()
    assert plan_module.calibrate_gflops(0.2) > 0.1
    assert np.isfinite(plan_module.calibrate_gflops(0.2))
