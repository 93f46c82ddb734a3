"""`gaussedit edit` and `gaussedit demo`: outputs, and the one-line exit-2 contract with nothing written."""

from __future__ import annotations

import json

import pytest

from gaussedit.cli.main import main

TINY = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
]  # fmt: skip
SETS = [arg for item in TINY for arg in ("--set", item)]


def _run(capsys, *args: str) -> tuple[int, str]:
    code = main(["--quiet", *args])
    return code, capsys.readouterr().err


def test_edit_writes_every_output(demo_scene, demo_scene_file, tmp_path, capsys):
    out = tmp_path / "run"
    code, err = _run(
        capsys, "edit", str(demo_scene_file), "--config", "mock", "--roi", demo_scene.roi_spec,
        "--prompt", "a red sphere", "--iterations", "3", "--seed", "2", "--out", str(out), *SETS,
    )  # fmt: skip
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == ["after.png", "before.png", "checkpoints", "edited.ply", "layer.safetensors", "report.json",
                     "turntable.mp4"]
    report = json.loads((out / "report.json").read_text())
    assert report["seed"] == 2 and report["scene"]["path"] == str(demo_scene_file.resolve())
    assert report["prompts"]["local"]["text"] == "a red sphere"
    assert report["pipeline"] == "mock"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--roi", "box:1,2,3"], r"ROI 'box:1,2,3' has 3 numbers; expected 6: box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX"),
        (["--roi", "box:5,5,5,6,6,6"], r"contains none of the scene's 4036 Gaussians"),
        (["--config", "nope"], r"unknown pipeline 'nope'"),
        (["--prompt", None], r"no prompt given: pass --prompt"),
        (["--set", "edit.iteratons=5"], r"edit\.iteratons: unknown key; did you mean 'iterations'"),
        (["--set", "renderer.name=warp"], r"unknown renderer 'warp'"),
        (["--scene", "missing.ply"], r"missing\.ply"),
    ],
)
def test_user_errors_exit_2_with_one_line_and_no_output(demo_scene, demo_scene_file, tmp_path, capsys, args, message):
    opts = {
        "--roi": demo_scene.roi_spec, "--config": "mock", "--prompt": "a red sphere", "--scene": str(demo_scene_file)
    }  # fmt: skip
    extra = []
    for flag, value in zip(args[::2], args[1::2]):
        if flag in opts:
            opts[flag] = value
        else:
            extra += [flag, value]
    scene = opts.pop("--scene")
    if scene == "missing.ply":
        scene = str(tmp_path / "missing.ply")
    argv = ["edit", scene, "--out", str(tmp_path / "out"), *extra]
    for flag, value in opts.items():
        if value is not None:
            argv += [flag, value]
    code, err = _run(capsys, *argv)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gaussedit edit: error: "), err
    import re

    assert re.search(message, lines[0]), lines[0]
    assert not (tmp_path / "out").exists()


def test_usage_errors(demo_scene_file, tmp_path, capsys):
    code, err = _run(capsys, "edit", str(demo_scene_file), "--out", str(tmp_path / "o"))
    assert code == 2 and "missing --config" in err and len(err.strip().splitlines()) == 1
    code, err = _run(capsys, "edit", "--resume", str(tmp_path / "nothing"))
    assert code == 2 and "no such folder" in err
    code, err = _run(capsys, "edit", "--resume", str(tmp_path), "--roi", "box:0,0,0,1,1,1")
    assert code == 2 and "drop --roi" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_refuses_a_non_empty_out_dir(demo_scene, demo_scene_file, tmp_path, capsys):
    out = tmp_path / "busy"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    args = ["edit", str(demo_scene_file), "--config", "mock", "--roi", demo_scene.roi_spec, "--prompt", "a red sphere",
            "--iterations", "2", "--out", str(out), *SETS]  # fmt: skip
    code, err = _run(capsys, *args)
    assert code == 2 and "is not empty" in err and "--force" in err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]
    code, err = _run(capsys, *args, "--force")
    assert code == 0, err
    assert (out / "edited.ply").is_file() and (out / "keep.txt").is_file()


@pytest.mark.smoke
def test_demo(tmp_path, capsys):
    out = tmp_path / "demo"
    code, err = _run(capsys, "demo", "--out", str(out), "--iterations", "4")
    assert code == 0, err
    names = sorted(p.name for p in out.iterdir())
    assert names == ["after.png", "before.png", "checkpoints", "edited.ply", "input.ply", "layer.safetensors",
                     "report.json", "turntable.mp4"]
    report = json.loads((out / "report.json").read_text())
    assert report["config"]["edit"]["timesteps"]["milestones"] == [2]
    assert report["prompts"]["local"]["text"] == "a red sphere"
    code, err = _run(capsys, "demo", "--out", str(out), "--iterations", "4")
    assert code == 2 and "is not empty" in err
    # The demo's run folder can be continued like any other run (its scene is input.ply).
    code, err = _run(capsys, "edit", "--resume", str(out), "--iterations", "6")
    assert code == 0, err
    assert json.loads((out / "report.json").read_text())["iterations"]["resumed_from"] == 4
