"""Turntables: ``gaussedit render --turntable`` (.mp4 / .gif) and an edit's ``turntable.mp4`` (before | after),
the ``--up`` flags, and their bad inputs (one line, exit 2, nothing written)."""

from __future__ import annotations

import json
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from gaussedit.cli.main import main
from gaussedit.io import save_scene
from gaussedit.scene.procedural import cube_on_ground

TINY_EDIT = [
    "--iterations", "2", "--set", "edit.resolution=[16, 16]", "--set", "view_sampler.width=16",
    "--set", "view_sampler.height=16", "--set", "guidance.model_params.resolution=[16, 16]",
    "--set", "guidance.model_params.num_points=256", "--set", "init.num_points=300", "--set", "edit.batch_size=1",
    "--set", "edit.preview.views=2", "--set", "edit.preview.width=24", "--set", "edit.preview.height=24",
    "--set", "edit.preview.turntable_frames=5",
]  # fmt: skip


@pytest.fixture(scope="module")
def demo():
    return cube_on_ground(face_resolution=6, ground_spacing=0.2)


@pytest.fixture
def work(tmp_path, demo):
    save_scene(demo.gaussians, tmp_path / "scene.ply")
    return tmp_path


def run(capsys, *argv: str) -> tuple[int, str, str]:
    try:
        code = main(list(argv))
    except SystemExit as exc:  # argparse's own errors
        code = int(exc.code)
    out, err = capsys.readouterr()
    return code, out, err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def read_frames(path: Path) -> np.ndarray:
    if path.suffix == ".mp4":
        return iio.imread(path, plugin="FFMPEG", extension=".mp4")
    return iio.imread(path, extension=".gif", index=None)


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_render_turntable(work, capsys, suffix):
    path = work / f"spin{suffix}"
    code, _, err = run(capsys, "render", str(work / "scene.ply"), "--turntable", str(path), "--frames", "6",
                       "--size", "32", "--fps", "10")  # fmt: skip
    assert code == 0, err
    frames = read_frames(path)
    assert frames.shape[:3] == (6, 32, 32)
    assert all(np.abs(frames[i].astype(int) - frames[i + 1]).mean() > 1 for i in range(5))  # it turns
    assert not list(work.glob(".*.tmp"))
    if suffix == ".mp4":
        assert iio.immeta(path, plugin="FFMPEG", extension=".mp4")["fps"] == 10
        again = work / "again.mp4"
        run(capsys, "render", str(work / "scene.ply"), "--turntable", str(again), "--frames", "6", "--size", "32",
            "--fps", "10")  # fmt: skip
        assert again.read_bytes() == path.read_bytes()  # deterministic bytes


def test_render_turntable_odd_size_is_padded_for_mp4(work, capsys):
    code, _, err = run(capsys, "render", str(work / "scene.ply"), "--turntable", str(work / "t.mp4"), "--frames",
                       "2", "--size", "17")  # fmt: skip
    assert code == 0, err
    assert read_frames(work / "t.mp4").shape[1:3] == (18, 18)


def test_render_up_flag_changes_the_orbit(work, capsys):
    for up in ("auto", "+x"):
        code, _, err = run(capsys, "render", str(work / "scene.ply"), "--out", str(work / up), "--views", "1",
                           "--size", "24", "--up", up)  # fmt: skip
        assert code == 0, err
    auto, x = (np.asarray(iio.imread(work / up / "view_000.png")) for up in ("auto", "+x"))
    assert np.abs(auto.astype(int) - x).mean() > 1
    code, _, err = run(capsys, "render", str(work / "scene.ply"), "--out", str(work / "z"), "--views", "1", "--size",
                       "24", "--up", "+z")  # fmt: skip
    assert np.array_equal(np.asarray(iio.imread(work / "z" / "view_000.png")), auto)  # the demo scene is +z up


def test_mp4_without_imageio_ffmpeg_is_one_line_and_gif_still_works(work, capsys, monkeypatch):
    from gaussedit.io import video

    monkeypatch.setattr(video, "has_ffmpeg", lambda: False)
    code, _, err = run(capsys, "render", str(work / "scene.ply"), "--turntable", str(work / "t.mp4"))
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "imageio-ffmpeg" in err and not (work / "t.mp4").exists()
    code, _, err = run(capsys, "render", str(work / "scene.ply"), "--turntable", str(work / "t.gif"), "--frames", "2",
                       "--size", "16")  # fmt: skip
    assert code == 0, err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--turntable", "t.avi"], "unsupported suffix; use .mp4 or .gif"),
        (["--turntable", "missing/t.mp4"], "does not exist; create it first"),
        (["--turntable", "exists.gif"], "already exists; pass --force"),
        (["--turntable", "t.gif", "--frames", "0"], "--frames 0"),
        (["--turntable", "t.gif", "--fps", "0"], "--fps 0"),
        (["--turntable", "t.gif", "--fps", "nan"], "expected a finite number"),
        ([], "nothing to write"),
        (["--turntable", "t.gif", "--up", "z"], "invalid choice: 'z'"),
        (["--out", "v", "--cameras", "nope.json"], "nope.json"),
    ],
)
def test_render_bad_inputs(work, capsys, extra, message, monkeypatch):
    monkeypatch.chdir(work)
    (work / "exists.gif").write_bytes(b"old")
    before = snapshot(work)
    code, _, err = run(capsys, "render", "scene.ply", *extra)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, err
    assert message in lines[0]
    assert snapshot(work) == before


def test_edit_writes_a_before_after_turntable(work, capsys, demo):
    out = work / "run"
    code, _, err = run(capsys, "-q", "edit", str(work / "scene.ply"), "--config", "mock", "--roi", demo.roi_spec,
                       "--prompt", "a red sphere", "--out", str(out), *TINY_EDIT)  # fmt: skip
    assert code == 0, err
    frames = read_frames(out / "turntable.mp4")
    assert frames.shape == (5, 24, 2 * 24 + 2, 3)
    left, right = frames[:, :, :24].astype(int), frames[:, :, 26:].astype(int)
    assert np.abs(left - right).mean() > 1  # before and after differ
    assert np.abs(left[0] - left[1]).mean() > 1  # and it turns
    report = json.loads((out / "report.json").read_text())
    assert report["outputs"]["turntable"] == "turntable.mp4"
    assert report["up_axis"] == {"axis": "+z", "source": "scene", "confidence": report["up_axis"]["confidence"],
                                 "detail": report["up_axis"]["detail"], "preview_cameras": None}  # fmt: skip
    assert report["up_axis"]["confidence"] > 0.7
    assert report["config"]["scene"]["up_source"] == "scene"


def test_edit_up_flag_and_explicit_up_axis(work, capsys, demo):
    base = ["edit", str(work / "scene.ply"), "--config", "mock", "--roi", demo.roi_spec, "--prompt", "a ball",
            *TINY_EDIT, "--set", "edit.preview.turntable=false"]  # fmt: skip
    code, _, err = run(capsys, "-q", *base, "--out", str(work / "a"), "--up", "-y")
    assert code == 0, err
    report = json.loads((work / "a" / "report.json").read_text())
    assert (report["up_axis"]["axis"], report["up_axis"]["source"]) == ("-y", "user")
    code, _, err = run(capsys, "-q", *base, "--out", str(work / "b"), "--set", "view_sampler.up_axis=+x")
    assert code == 0, err
    report = json.loads((work / "b" / "report.json").read_text())
    assert (report["up_axis"]["axis"], report["up_axis"]["source"]) == ("+x", "user")
    before = snapshot(work)
    code, _, err = run(capsys, *base, "--out", str(work / "c"), "--up", "+z", "--set", "view_sampler.up_axis=-y")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "--up +z contradicts view_sampler.up_axis" in err
    code, _, err = run(capsys, "edit", "--resume", str(work / "a"), "--up", "+z")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "drop --up" in err
    assert snapshot(work) == before
