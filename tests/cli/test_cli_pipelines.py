"""``gaussedit pipelines`` and plugin logging in the CLI."""

from __future__ import annotations

import logging

import tomllib

from gaussedit.cli.main import _configure_logging, main


def test_pipelines_lists_builtins_with_descriptions(capsys):
    assert main(["pipelines"]) == 0
    lines = capsys.readouterr().out.splitlines()
    names = [line.split()[0] for line in lines]
    assert "mock" in names and "sd-mvdream" in names
    assert any(line.startswith("mock ") and "mock-shape" in line for line in lines)


def test_pipelines_show_prints_the_toml(capsys):
    assert main(["pipelines", "show", "mock"]) == 0
    text = capsys.readouterr().out
    assert tomllib.loads(text)["guidance"]["name"] == "sds"
    assert main(["pipelines", "show", "nope"]) == 2
    assert "unknown built-in pipeline 'nope'" in capsys.readouterr().err


def test_plugin_loggers_share_gaussedit_handler(monkeypatch):
    import gaussedit.cli.main as cli

    monkeypatch.setattr(cli, "plugin_logger_names", lambda: ["some_plugin"])
    _configure_logging(debug=False, quiet=True)
    ours, plugin = logging.getLogger("gaussedit"), logging.getLogger("some_plugin")
    assert plugin.handlers == ours.handlers and plugin.level == ours.level == logging.WARNING
    _configure_logging(debug=True, quiet=False)
    assert plugin.level == logging.DEBUG
    assert logging.getLogger("numba").level == logging.NOTSET  # third-party loggers are left alone


def test_non_finite_numbers_are_refused_with_one_line(tmp_path, capsys) -> None:
    """NaN and infinity never reach a run: float flags and config values alike get one line, exit 2, no output."""
    from gaussedit.cli.main import main
    from gaussedit.io import save_scene
    from gaussedit.scene.procedural import cube_on_ground

    scene = cube_on_ground(face_resolution=4, ground_spacing=0.5)
    path = tmp_path / "scene.ply"
    save_scene(scene.gaussians, path)
    cases = [
        ["edit", str(path), "--config", "mock", "--roi", scene.roi_spec, "--prompt", "a red sphere", "--out",
         str(tmp_path / "out"), "--set", "edit.lr.means=nan"],
        ["edit", str(path), "--config", "mock", "--roi", scene.roi_spec, "--prompt", "a red sphere", "--out",
         str(tmp_path / "out"), "--set", "guidance.model_params.point_scale=inf"],
        ["edit", str(path), "--config", "mock", "--roi", scene.roi_spec, "--prompt", "a red sphere", "--out",
         str(tmp_path / "out"), "--set", "refine.ssim_weight=nan"],
        ["render", str(path), "--out", str(tmp_path / "out"), "--elevation", "nan"],
        ["export-mesh", str(path), str(tmp_path / "out.glb"), "--roi", scene.roi_spec, "--min-opacity", "inf"],
        ["eval", str(path), str(path), "--prompt-original", "a", "--prompt-edit", "b", "--fov", "nan",
         "--out", str(tmp_path / "out")],
        ["concept", "learn", "--images", str(tmp_path), "--category", "horse", "--out", str(tmp_path / "c.safetensors"),
         "--lr", "nan"],
    ]  # fmt: skip
    before = path.read_bytes()
    capsys.readouterr()  # whatever writing the scene logged
    for args in cases:
        try:
            code = main(["--quiet", *args])
        except SystemExit as exc:  # argparse's own one-line usage errors
            code = exc.code
        assert code == 2, args
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and ("finite number" in err), (args, err)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.ply"], args
    assert path.read_bytes() == before
