"""Selections: per-Gaussian masks of one scene, as files, combined, used wherever an ROI goes."""

from __future__ import annotations

import json
import pickle

import pytest
import torch

from gaussedit.cli.main import main
from gaussedit.errors import ConfigError
from gaussedit.io import load_scene, save_scene
from gaussedit.io.selection_file import save_selection
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.procedural import cube_on_ground
from gaussedit.scene.roi import parse_roi, split_scene
from gaussedit.scene.selection import SELECTION_FORMAT, Selection, combine

DEMO = cube_on_ground(face_resolution=4, ground_spacing=0.5)
CUBE = DEMO.roi_spec
GROUND = "box:-5,-5,-0.1,5,5,0.02"


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "scene.ply"
    save_scene(DEMO.gaussians, path)
    return path


def test_a_shape_becomes_a_selection_of_the_same_rows_and_frame():
    scene = DEMO.gaussians
    box = parse_roi(CUBE)
    selection = Selection.from_roi(box, scene)
    assert torch.equal(selection.mask, box.contains(scene.means))
    assert (selection.count, selection.total) == (int(box.contains(scene.means).sum()), len(scene))
    means = scene.means[selection.mask].double()
    torch.testing.assert_close(selection.center, (means.min(0).values + means.max(0).values) / 2)
    assert bool(selection.contains(means).all())  # its region in space holds what it selects
    assert split_scene(scene, selection).n_inside == selection.count


def test_selections_combine_and_round_trip(tmp_path):
    scene = DEMO.gaussians
    cube, ground = Selection.from_roi(parse_roi(CUBE), scene), Selection.from_roi(parse_roi(GROUND), scene)
    both = cube | ground
    assert torch.equal(both.mask, cube.mask | ground.mask) and both.count == len(scene)
    assert torch.equal((both & cube).mask, cube.mask)
    assert torch.equal((both - ground).mask, cube.mask)
    path = save_selection(both - ground, tmp_path / "cube.safetensors")
    loaded = parse_roi(f"select:{path}")
    assert isinstance(loaded, Selection) and torch.equal(loaded.mask, cube.mask)
    assert loaded.to_spec() == f"select:{path}" and loaded.scene_fingerprint == scene_fingerprint(scene)
    assert loaded.description.startswith("(") and "-" in loaded.description
    from gaussedit.scene.roi import roi_from_mapping

    assert torch.equal(roi_from_mapping({"type": "select", "path": str(path)}).mask, cube.mask)


def test_a_region_may_select_nothing_on_its_way_but_the_result_may_not():
    scene = DEMO.gaussians
    hollow = combine(scene, parse_roi(CUBE), [("subtract", parse_roi("sphere:0,0,0.55,0.3"))])  # inside the shell
    assert hollow.count == int(parse_roi(CUBE).contains(scene.means).sum())
    with pytest.raises(ConfigError, match="selects none of the scene's"):
        combine(scene, parse_roi(CUBE), [("subtract", parse_roi(CUBE))])


def test_a_selection_of_another_scene_is_refused_in_one_line(tmp_path):
    scene = DEMO.gaussians
    path = save_selection(Selection.from_roi(parse_roi(CUBE), scene), tmp_path / "s.safetensors")
    selection = Selection.load(path)
    other = cube_on_ground(face_resolution=5, ground_spacing=0.5).gaussians  # another count
    with pytest.raises(ConfigError, match=r"was made on a scene of \d+ Gaussians, not this one of"):
        split_scene(other, selection)
    moved = scene.subset(torch.arange(len(scene)))
    moved.means = moved.means + 1e-3  # the same count, other bytes
    with pytest.raises(ConfigError, match="was made on another scene") as caught:
        split_scene(moved, selection)
    assert "\n" not in str(caught.value) and "gaussedit select" in str(caught.value)


@pytest.mark.parametrize("make, message", [
    (lambda p: p.write_bytes(b"not a safetensors file at all"), "is not a readable selection file"),
    (lambda p: p.write_bytes(pickle.dumps({"mask": [1, 0]})), "is not a readable selection file"),
    (lambda p: _write(p, {"format": "something-else/1"}, torch.ones(4, dtype=torch.uint8)),
     "is not a gaussedit selection"),
    (lambda p: _write(p, _meta(4, 0), torch.zeros(4, dtype=torch.uint8)), "selects none of the scene's 4"),
    (lambda p: _write(p, _meta(4, 3), torch.ones(4, dtype=torch.uint8)), "its metadata says 3"),
    (lambda p: _write(p, _meta(4, 4), torch.full((4,), 2, dtype=torch.uint8)), "is not 4 values of 0 or 1"),
    (lambda p: None, "does not exist"),
])  # fmt: skip
def test_a_bad_selection_file_is_one_line(tmp_path, make, message):
    path = tmp_path / "bad.safetensors"
    make(path)
    with pytest.raises(ConfigError, match=message) as caught:
        parse_roi(f"select:{path}")
    assert "\n" not in str(caught.value)


def _meta(total: int, count: int) -> dict[str, str]:
    return {"format": SELECTION_FORMAT, "scene_fingerprint": "x" * 64, "count": str(count), "total": str(total),
            "bounds": json.dumps([[0, 0, 0], [1, 1, 1]])}  # fmt: skip


def _write(path, metadata, mask) -> None:
    from safetensors.torch import save_file

    save_file({"mask": mask}, str(path), metadata=metadata)


def test_the_select_command_writes_the_file_and_a_preview_and_prints_the_count(scene_file, tmp_path, capsys):
    out = tmp_path / "sel.safetensors"
    code = main(["select", str(scene_file), "--roi", CUBE, "--union", GROUND, "--subtract", GROUND, "--out", str(out),
                 "--size", "64"])  # fmt: skip
    captured = capsys.readouterr()
    assert code == 0, captured.err
    cube = parse_roi(CUBE).contains(load_scene(scene_file).means)
    assert captured.out == f"selected {int(cube.sum())} of {len(DEMO.gaussians)} Gaussians: {out}\n"
    assert torch.equal(Selection.load(out).mask, cube)
    from PIL import Image

    preview = Image.open(tmp_path / "sel.png")
    assert preview.size == (64, 64)


@pytest.mark.parametrize("args, message", [
    (["--roi", CUBE, "--subtract", CUBE], "selects none of the scene's"),
    (["--roi", "box:1,2"], "has 2 numbers"),
    (["--roi", CUBE, "--out-is-txt"], "must end in .safetensors"),
    (["--roi", "select:missing.safetensors"], "does not exist"),
    (["--roi", CUBE, "--size", "4"], "--size at least 8"),
])  # fmt: skip
def test_bad_select_input_is_one_line_and_writes_nothing(scene_file, tmp_path, capsys, args, message):
    out = tmp_path / ("sel.txt" if "--out-is-txt" in args else "sel.safetensors")
    args = [a for a in args if a != "--out-is-txt"]
    before = scene_file.read_bytes()
    assert main(["select", str(scene_file), *args, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1 and message in captured.err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["scene.ply"] and scene_file.read_bytes() == before


def test_an_edit_with_a_selection_keeps_every_row_outside_it_bit_for_bit(scene_file, tmp_path, capsys):
    """The cube minus its top face: an edit changes exactly those rows; the rest (the ground and the top face)
    are the first rows of edited.ply, bit for bit."""
    sel = tmp_path / "sel.safetensors"
    top = "box:-0.6,-0.6,1.0,0.6,0.6,1.2"
    assert main(["select", str(scene_file), "--roi", CUBE, "--subtract", top, "--out", str(sel),
                 "--preview", "none"]) == 0  # fmt: skip
    out = tmp_path / "run"
    code = main(["--quiet", "edit", str(scene_file), "--config", "mock", "--roi", f"select:{sel}", "--prompt",
                 "a red sphere", "--iterations", "3", "--out", str(out), "--set", "edit.resolution=[32, 32]",
                 "--set", "view_sampler.width=32", "--set", "view_sampler.height=32", "--set", "edit.batch_size=2",
                 "--set", "guidance.model_params.resolution=[32, 32]", "--set", "edit.preview.views=2"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    scene, selection = load_scene(scene_file), Selection.load(sel)
    edited = load_scene(out / "edited.ply")
    n_out = selection.total - selection.count
    assert 0 < int((parse_roi(top).contains(scene.means) & parse_roi(CUBE).contains(scene.means)).sum())
    assert scene_fingerprint(edited.subset(torch.arange(n_out))) == scene_fingerprint(scene.subset(~selection.mask))
    report = json.loads((out / "report.json").read_text())
    assert report["roi"] == f"select:{sel}"  # the report names the selection file


def test_an_edit_refuses_a_selection_of_another_scene_before_any_work(scene_file, tmp_path, capsys):
    other = tmp_path / "other.ply"
    save_scene(cube_on_ground(face_resolution=5, ground_spacing=0.5).gaussians, other)
    sel = tmp_path / "sel.safetensors"
    assert main(["select", str(other), "--roi", CUBE, "--out", str(sel), "--preview", "none"]) == 0
    capsys.readouterr()
    out = tmp_path / "run"
    assert main(["edit", str(scene_file), "--config", "mock", "--roi", f"select:{sel}", "--prompt", "x",
                 "--out", str(out)]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "was made on a scene of" in err[0] and not out.exists()


def test_a_batch_job_takes_a_selection_beside_its_jobs_file(scene_file, tmp_path, capsys):
    """``roi = "select:FILE"`` in a jobs file is relative to the jobs file; a selection of another scene fails the
    dry run in one line naming the job."""
    folder = tmp_path / "jobs"
    folder.mkdir()
    assert main(["select", str(scene_file), "--roi", CUBE, "--out", str(folder / "cube.safetensors"),
                 "--preview", "none"]) == 0  # fmt: skip
    other = tmp_path / "other.ply"
    save_scene(cube_on_ground(face_resolution=5, ground_spacing=0.5).gaussians, other)
    jobs = folder / "jobs.toml"
    jobs.write_text(f'[[job]]\nname = "cube"\nscene = "{scene_file}"\npipeline = "mock"\nprompt = "a red sphere"\n'
                    'roi = "select:cube.safetensors"\n')  # fmt: skip
    capsys.readouterr()
    assert main(["batch", str(jobs), "--out", str(tmp_path / "runs"), "--dry-run"]) == 0, capsys.readouterr().err
    jobs.write_text(jobs.read_text().replace(str(scene_file), str(other)))
    assert main(["batch", str(jobs), "--out", str(tmp_path / "runs2"), "--dry-run"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cube" in err[0] and "was made on a scene of" in err[0], err


def test_export_mesh_and_eval_take_a_selection_as_their_roi(scene_file, tmp_path, capsys):
    """``--roi select:FILE`` in ``export-mesh`` (the selected Gaussians are meshed) and ``eval`` (the orbit is
    centred on the selection), as with a box."""
    sel = tmp_path / "cube.safetensors"
    assert main(["select", str(scene_file), "--roi", CUBE, "--out", str(sel), "--preview", "none"]) == 0
    by_box, by_selection = tmp_path / "box.ply", tmp_path / "selection.ply"
    assert main(["export-mesh", str(scene_file), str(by_box), "--roi", CUBE, "--resolution", "24"]) == 0
    assert main(["export-mesh", str(scene_file), str(by_selection), "--roi", f"select:{sel}", "--resolution",
                 "24"]) == 0  # fmt: skip
    assert by_selection.read_bytes() == by_box.read_bytes()  # the same Gaussians, the same mesh
    out = tmp_path / "eval"
    assert main(["eval", str(scene_file), str(scene_file), "--prompt-original", "a blue cube", "--prompt-edit",
                 "a red cube", "--roi", f"select:{sel}", "--views", "2", "--size", "32", "--out", str(out)]) == 0  # fmt: skip
    views = json.loads((out / "eval.json").read_text())["views"]
    selection = Selection.load(sel)
    assert views["orbit_from"] == "roi" and views["roi"] == f"select:{sel}"
    assert views["center"] == pytest.approx(selection.center.tolist(), abs=1e-6)
