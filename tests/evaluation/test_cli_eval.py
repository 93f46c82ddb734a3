"""``gaussedit eval`` and :func:`evaluate_scenes` end to end: the recoloured cube, a scene against itself, two real
scenes from the shared data, and the user errors (exit 2, one line, nothing written)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from scene_turns import rotated, rotation_to

from gaussedit.cli.main import main
from gaussedit.errors import ConfigError, GaussEditError
from gaussedit.evaluation import EVAL_FILES, evaluate_scenes
from gaussedit.scene.procedural import cube_on_ground

PROMPTS = ("--prompt-original", "a blue cube", "--prompt-edit", "a red cube")


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(["-q", *args])
    out, err = capsys.readouterr()
    return code, out, err


def finite_or_none(values) -> bool:
    return all(v is None or math.isfinite(v) for v in values)


@pytest.mark.smoke
def test_recoloured_cube(cube_scenes, tmp_path, capsys):
    out = tmp_path / "eval"
    code, _, err = run(capsys, "eval", str(cube_scenes["blue"]), str(cube_scenes["red"]), *PROMPTS, "--out", str(out),
                       "--roi", cube_scenes["roi"])  # fmt: skip
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted(EVAL_FILES)
    report = json.loads((out / "eval.json").read_text())
    clip, dino = report["clip_directional"], report["dino"]
    assert clip["views"] == 8 and clip["defined_views"] == 8 and all(v > 0.5 for v in clip["per_view"])
    assert clip["mean"] > 0.5 and clip["mean_x100"] == pytest.approx(100 * clip["mean"])
    assert 0.5 < dino["mean"] < 1.0 and dino["reference"] == "per-view"
    assert report["prompts"] == {"original": "a blue cube", "edit": "a red cube"}
    assert report["original"]["path"] == str(cube_scenes["blue"])
    assert report["edited"]["path"] == str(cube_scenes["red"])
    assert report["original"]["fingerprint"] != report["edited"]["fingerprint"]
    assert report["encoders"]["clip"]["name"] == "mock-clip" and report["encoders"]["dino"]["name"] == "mock-dino"
    assert len(report["encoders"]["clip"]["fingerprint"]) == 16
    views = report["views"]
    assert views["orbit_from"] == "roi" and views["roi"] == cube_scenes["roi"] and views["background"] == [1, 1, 1]
    assert views["azimuths_deg"] == [45.0 * i for i in range(8)] and views["renderer"] == "cpu"
    with Image.open(out / "contact_sheet.png") as sheet:
        assert sheet.size == (2 * 128 + 2, 8 * 128 + 7 * 2)
        pixels = np.asarray(sheet.convert("RGB"), dtype=np.float64) / 255
    left, right = pixels[:, :128], pixels[:, 130:]
    assert (right[..., 0] - right[..., 2]).max() > 0.8 and (left[..., 2] - left[..., 0]).max() > 0.5  # red | blue
    with Image.open(out / "turntable.gif") as gif:
        assert gif.format == "GIF" and gif.n_frames == 24 and gif.size == (128, 128)


def test_default_out_is_eval_beside_edited(cube_scenes, tmp_path, capsys):
    edited = tmp_path / "run" / "edited.ply"
    edited.parent.mkdir()
    shutil.copy(cube_scenes["red"], edited)
    args = ("eval", str(cube_scenes["blue"]), str(edited), *PROMPTS, "--views", "2", "--size", "32")
    assert run(capsys, *args)[0] == 0
    assert sorted(p.name for p in (tmp_path / "run" / "eval").iterdir()) == sorted(EVAL_FILES)
    before = (tmp_path / "run" / "eval" / "eval.json").read_bytes()
    code, _, err = run(capsys, *args)  # not empty now: refused without --force, nothing touched
    assert code == 2 and "--force" in err and len(err.strip().splitlines()) == 1
    assert (tmp_path / "run" / "eval" / "eval.json").read_bytes() == before
    (tmp_path / "run" / "eval" / "notes.txt").write_text("mine")
    assert run(capsys, *args, "--force", "--views", "3")[0] == 0
    assert json.loads((tmp_path / "run" / "eval" / "eval.json").read_text())["views"]["count"] == 3
    assert (tmp_path / "run" / "eval" / "notes.txt").read_text() == "mine"  # --force keeps other files


def test_scene_against_itself(cube_scenes, tmp_path, capsys):
    out = tmp_path / "self"
    code, _, err = run(capsys, "eval", str(cube_scenes["blue"]), str(cube_scenes["blue"]), *PROMPTS, "--views", "4",
                       "--size", "48", "--out", str(out))  # fmt: skip
    assert code == 0, err
    text = (out / "eval.json").read_text()
    assert "NaN" not in text and "Infinity" not in text
    report = json.loads(text)
    dino, clip = report["dino"], report["clip_directional"]
    assert dino["per_view"] == [1.0] * 4 and dino["mean"] == 1.0 and dino["mean_x100"] == 100.0
    assert clip["per_view"] == [None] * 4 and clip["mean"] is None and clip["mean_x100"] is None
    assert clip["zero_image_delta"] is True and clip["zero_image_delta_views"] == [0, 1, 2, 3]
    assert clip["defined_views"] == 0 and report["views"]["orbit_from"] == "original-bounds"


def test_evaluate_scenes_in_memory_with_reference(tmp_path):
    blue = cube_on_ground()
    red = cube_on_ground(cube_rgb=(1.0, 0.0, 0.0))
    ref = np.full((20, 20, 4), 255, np.uint8)
    ref[5:15, 5:15] = (255, 0, 0, 255)
    ref[0, 0, 3] = 0  # a transparent pixel becomes white
    Image.fromarray(ref).save(tmp_path / "ref.png")
    kwargs = {"prompt_original": "a blue cube", "prompt_edit": "a red cube", "views": 3, "size": 32, "roi": blue.roi_spec}
    report = evaluate_scenes(blue.gaussians, red.gaussians, reference=tmp_path / "ref.png", **kwargs)
    assert report["dino"]["reference"] == "broadcast" and report["reference"]["kind"] == "image"
    assert report["reference"]["size"] == [20, 20] and report["files"] == []
    assert report["original"]["path"] is None and report["clip_directional"]["mean"] > 0.5
    # a red reference: the red cube is closer to it than the blue one
    blue_vs_ref = evaluate_scenes(red.gaussians, blue.gaussians, reference=tmp_path / "ref.png", **kwargs)
    assert report["dino"]["mean"] > blue_vs_ref["dino"]["mean"]
    # explicit orbit, in-memory reference tensor, encoders as a mapping
    again = evaluate_scenes(
        blue.gaussians, red.gaussians, prompt_original="a blue cube", prompt_edit="a red cube", views=2, size=32,
        center=[0.0, 0.0, 0.5], radius=3.0, reference=torch.ones(16, 16, 3),
        encoders={"clip": {"name": "mock-clip"}, "dino": {"name": "mock-dino", "grid": 1}},
    )  # fmt: skip
    assert again["views"]["orbit_from"] == "given" and again["views"]["radius"] == 3.0
    assert again["encoders"]["dino"]["params"] == {"grid": 1} and again["encoders"]["source"] == "encoders"
    with pytest.raises(ConfigError, match="swapped"):
        evaluate_scenes(blue.gaussians, red.gaussians, prompt_original="a", prompt_edit="b",
                        encoders={"clip": "mock-clip", "dino": "mock-clip"})  # fmt: skip
    with pytest.raises(GaussEditError, match="no Gaussians"):
        evaluate_scenes(blue.gaussians.subset(slice(0, 0)), red.gaussians, prompt_original="a", prompt_edit="b")


def test_the_orbit_turns_about_the_original_scenes_up_axis():
    """--up auto (the default) takes the original scene's up axis as edit and render do: a -y-up capture gets
    upright views without a flag; an explicit axis is used as given."""
    turn = rotation_to("-y")
    blue, red = cube_on_ground(), cube_on_ground(cube_rgb=(1.0, 0.0, 0.0))
    kwargs = {"prompt_original": "a blue cube", "prompt_edit": "a red cube", "views": 2, "size": 16}
    report = evaluate_scenes(rotated(blue.gaussians, turn), rotated(red.gaussians, turn), **kwargs)
    assert (report["views"]["up_axis"], report["views"]["up_from"]) == ("-y", "scene")
    given = evaluate_scenes(rotated(blue.gaussians, turn), rotated(red.gaussians, turn), up_axis="+z", **kwargs)
    assert (given["views"]["up_axis"], given["views"]["up_from"]) == ("+z", "given")
    with pytest.raises(ConfigError, match="expected auto or one of"):
        evaluate_scenes(blue.gaussians, red.gaussians, up_axis="up", **kwargs)


def test_two_real_scenes(shared_data, tmp_path, capsys):
    lod4, lod5 = shared_data / "scenes/tile_lod4_sh3.ply", shared_data / "scenes/tile_lod5_sh3.ply"
    if not (lod4.is_file() and lod5.is_file()):
        pytest.skip("tile_lod4_sh3.ply / tile_lod5_sh3.ply not in the shared data")
    out = tmp_path / "real"
    code, _, err = run(capsys, "eval", str(lod4), str(lod5), "--prompt-original", "a grey tile", "--prompt-edit",
                       "a green tile", "--views", "4", "--size", "64", "--out", str(out))  # fmt: skip
    assert code == 0, err
    report = json.loads((out / "eval.json").read_text())
    assert (report["original"]["gaussians"], report["edited"]["gaussians"]) == (489, 111)
    for key in ("clip_directional", "dino"):
        assert finite_or_none(report[key]["per_view"]) and report[key]["mean"] is not None
        assert math.isfinite(report[key]["mean"])
    assert 0.0 <= report["dino"]["mean"] <= 1.0 and -1.0 <= report["clip_directional"]["mean"] <= 1.0
    assert all((out / name).is_file() for name in EVAL_FILES)


def _encoders_file(tmp_path: Path, text: str) -> str:
    path = tmp_path / "enc.toml"
    path.write_text(text)
    return str(path)


ERROR_CASES = {
    "missing original": (lambda s, t: ["eval", str(t / "nope.ply"), str(s["red"]), *PROMPTS], "nope.ply"),
    "missing edited": (lambda s, t: ["eval", str(s["blue"]), str(t / "gone.splat"), *PROMPTS], "gone.splat"),
    "not a scene": (lambda s, t: ["eval", str(s["blue"]), _encoders_file(t, "x = 1"), *PROMPTS], "format"),
    "bad roi": (lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--roi", "box:1,2,3"], "ROI"),
    "inverted roi": (lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--roi", "sphere:0,0,0,-1"], "ROI"),
    "unreadable reference": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--reference", _encoders_file(t, "no png")],
        "not a readable image",
    ),
    "missing reference": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--reference", str(t / "ref.png")],
        "no such image",
    ),
    "unknown encoder": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--encoders",
                      _encoders_file(t, '[clip]\nname = "clip-nope"\n[dino]\nname = "mock-dino"\n')],
        "unknown encoder 'clip-nope'",
    ),
    "dino with text": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--encoders",
                      _encoders_file(t, '[clip]\nname = "mock-clip"\n[dino]\nname = "mock-clip"\n')],
        "image-only",
    ),
    "clip without text": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--encoders",
                      _encoders_file(t, '[clip]\nname = "mock-dino"\n[dino]\nname = "mock-dino"\n')],
        "no text embeddings",
    ),
    "missing section": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--encoders",
                      _encoders_file(t, '[clip]\nname = "mock-clip"\n')],
        "[dino]",
    ),
    "bad encoder param": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--encoders",
                      _encoders_file(t, '[clip]\nname = "mock-clip"\n[dino]\nname = "mock-dino"\ngrid = "two"\n')],
        "grid",
    ),
    "unknown encoders pipeline": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--encoders", "no-such-pipeline"],
        "unknown pipeline",
    ),
    "zero views": (lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--views", "0"], "--views"),
    "tiny size": (lambda s, t: ["eval", str(s["blue"]), str(s["red"]), *PROMPTS, "--size", "4"], "--size"),
    "blank prompt": (
        lambda s, t: ["eval", str(s["blue"]), str(s["red"]), "--prompt-original", " ", "--prompt-edit", "a red cube"],
        "--prompt-original",
    ),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_user_errors_exit_2_and_write_nothing(case, cube_scenes, tmp_path, capsys):
    build, needle = ERROR_CASES[case]
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    argv = build(cube_scenes, inputs)
    out = tmp_path / "out"
    code, stdout, err = run(capsys, *argv, "--out", str(out))
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("gaussedit eval: error:") and needle in lines[0], err
    assert not out.exists() and stdout == ""
    assert not (cube_scenes["red"].parent / "eval").exists()


def test_out_is_a_file(cube_scenes, tmp_path, capsys):
    target = tmp_path / "file.txt"
    target.write_text("x")
    argv = ["eval", str(cube_scenes["blue"]), str(cube_scenes["red"]), *PROMPTS, "--out", str(target)]
    code, _, err = run(capsys, *argv)
    assert code == 2 and "is a file" in err and target.read_text() == "x"


def test_missing_prompt_is_a_usage_error(cube_scenes, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["eval", str(cube_scenes["blue"]), str(cube_scenes["red"]), "--prompt-original", "a blue cube"])
    assert exc.value.code == 2 and "--prompt-edit" in capsys.readouterr().err
