"""Edits as layers (issue 26): an edit's layer.safetensors applied, chained, rebased, reverted, inspected,
compared and rerun from its recipe; bad layers as one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from gaussedit.cli.main import main
from gaussedit.io import load_scene, save_scene
from gaussedit.io.layer_file import load_layer, save_layer
from gaussedit.scene.layer import row_digests
from two_objects import two_objects

TINY = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024", "edit.preview.views=2",
    "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2", "edit.log_every=0",
    "edit.preview.turntable=false", "edit.checkpoint_every=0",
]  # fmt: skip
CUBE_A = "box:-1.2,-0.4,0.05,-0.4,0.4,0.85"  # two_objects(): cube A around (-0.8, 0, 0.45), size 0.7
CUBE_B = "box:0.6,0.0,0.05,1.2,0.6,0.65"  # cube B around (0.9, 0.3, 0.35), size 0.5


def edit(scene: Path, out: Path, roi: str, prompt: str = "a red sphere", *extra: str) -> Path:
    sets = [a for item in TINY for a in ("--set", item)]
    assert main(["--quiet", "edit", str(scene), "--config", "mock", "--roi", roi, "--prompt", prompt,
                 "--iterations", "4", "--out", str(out), *sets, *extra]) == 0  # fmt: skip
    return out


@pytest.fixture(scope="module")
def scene_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("layers") / "two.ply"
    save_scene(two_objects()[0], path)
    return path


@pytest.fixture(scope="module")
def chain(scene_file, tmp_path_factory):
    """Edit A on the scene, then edit B on its result: (run A, run B)."""
    root = tmp_path_factory.mktemp("chain")
    run_a = edit(scene_file, root / "a", CUBE_A)
    run_b = edit(run_a / "edited.ply", root / "b", CUBE_B, "a blue cone")
    return run_a, run_b


def test_an_edit_writes_its_layer_and_applying_it_gives_edited_ply(chain, scene_file, tmp_path, capsys):
    run_a, _ = chain
    layer = load_layer(run_a / "layer.safetensors")
    assert layer.added_count > 0 and layer.removed_count > 0
    assert layer.recipe["roi"] == CUBE_A and layer.recipe["prompts"]["local"]["text"] == "a red sphere"
    assert json.loads((run_a / "report.json").read_text())["outputs"]["layer"] == "layer.safetensors"
    out = tmp_path / "applied.ply"
    assert main(["layers", "apply", str(scene_file), str(run_a / "layer.safetensors"), "--out", str(out)]) == 0
    assert out.read_bytes() == (run_a / "edited.ply").read_bytes()
    size, full = (run_a / "layer.safetensors").stat().st_size, (run_a / "edited.ply").stat().st_size
    assert size < full * (layer.removed_count + layer.added_count) / layer.result_count  # holds the edit, not the scene


def test_layers_chain_in_order_and_refuse_another_order(chain, scene_file, tmp_path, capsys):
    run_a, run_b = chain
    out = tmp_path / "both.ply"
    layers = [str(run_a / "layer.safetensors"), str(run_b / "layer.safetensors")]
    assert main(["layers", "apply", str(scene_file), *layers, "--out", str(out)]) == 0
    assert out.read_bytes() == (run_b / "edited.ply").read_bytes()
    capsys.readouterr()
    wrong = tmp_path / "wrong.ply"
    assert main(["layers", "apply", str(scene_file), *layers[::-1], "--out", str(wrong)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "was made on a scene of" in err[0] and "--rebase" in err[0], err
    assert not wrong.exists()


def test_two_edits_of_two_objects_commute_and_reverting_one_keeps_the_others_rows(chain, scene_file, tmp_path):
    run_a, run_b = chain
    la, lb = str(run_a / "layer.safetensors"), str(run_b / "layer.safetensors")
    ab, ba = tmp_path / "ab.ply", tmp_path / "ba.ply"
    assert main(["layers", "apply", str(scene_file), la, lb, "--out", str(ab)]) == 0
    assert main(["layers", "apply", str(scene_file), lb, la, "--rebase", "--out", str(ba)]) == 0
    first, second = load_scene(ab), load_scene(ba)
    assert len(first) == len(second)  # the same Gaussians; the order of the added blocks follows the order applied
    assert torch.equal(row_digests(first).sort().values, row_digests(second).sort().values)
    only_b = tmp_path / "only-b.ply"
    assert main(["layers", "revert", str(scene_file), la, lb, "--drop", la, "--out", str(only_b)]) == 0
    reverted, layer_b = load_scene(only_b), load_layer(lb)
    tail = reverted.subset(slice(len(reverted) - layer_b.added_count, None))
    assert torch.equal(row_digests(tail), row_digests(layer_b.added))  # B's edit, bit for bit
    source = load_scene(scene_file)
    outside_b = set(row_digests(source).tolist()) - set(layer_b.removed_digests.tolist())
    assert set(row_digests(reverted).tolist()) == outside_b | set(row_digests(layer_b.added).tolist())  # A is back
    assert len(reverted) == len(source) - layer_b.removed_count + layer_b.added_count


def test_layer_only_writes_the_layer_and_not_the_scene(chain, scene_file, tmp_path):
    run_a, _ = chain
    out = edit(scene_file, tmp_path / "lo", CUBE_A, "a red sphere", "--layer-only")
    assert not (out / "edited.ply").exists() and (out / "layer.safetensors").is_file()
    assert "scene" not in json.loads((out / "report.json").read_text())["outputs"]
    applied = tmp_path / "applied.ply"
    assert main(["layers", "apply", str(scene_file), str(out / "layer.safetensors"), "--out", str(applied)]) == 0
    assert applied.read_bytes() == (run_a / "edited.ply").read_bytes()  # the same edit, the same bytes


def test_a_recipe_reruns_the_edit_to_the_same_bytes(chain, tmp_path, capsys):
    run_a, _ = chain
    rerun = tmp_path / "rerun"
    assert main(["--quiet", "edit", "--recipe", str(run_a / "layer.safetensors"), "--out", str(rerun)]) == 0
    assert (rerun / "edited.ply").read_bytes() == (run_a / "edited.ply").read_bytes()
    capsys.readouterr()
    assert main(["edit", "--recipe", str(run_a / "layer.safetensors"), "--prompt", "x", "--out",
                 str(tmp_path / "no")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--recipe reruns the edit" in err[0] and "--prompt" in err[0], err


@pytest.mark.parametrize("change, message", [
    (lambda r: r["models"]["guidance"].update(fingerprint="0123456789abcdef"), "is not the recipe's"),
    (lambda r: r["models"].update(regularizer={"name": "sd-onnx", "fingerprint": "ff"}), "is not in this run"),
])  # fmt: skip
def test_a_changed_or_missing_model_is_one_line_and_writes_nothing(chain, tmp_path, capsys, change, message):
    run_a, _ = chain
    layer = load_layer(run_a / "layer.safetensors")
    change(layer.recipe)
    changed = save_layer(layer, tmp_path / "changed.safetensors")
    capsys.readouterr()
    assert main(["edit", "--recipe", str(changed), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:-200])


def _tamper(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[-40] ^= 0x10  # a bit of the added Gaussians' values
    path.write_bytes(bytes(data))


def _not_a_layer(path: Path) -> None:
    from gaussedit.io.selection_file import save_selection
    from gaussedit.scene.selection import Selection

    scene, rows = two_objects()
    save_selection(Selection.from_mask(rows, scene), path)


@pytest.mark.parametrize("damage, message", [
    (_truncate, "is not a readable layer file"),
    (_tamper, "is damaged"),
    (_not_a_layer, "is not a gaussedit layer"),
    (lambda p: p.unlink(), "does not exist"),
])  # fmt: skip
def test_a_bad_layer_is_one_line_exit_2_and_nothing_written(chain, scene_file, tmp_path, capsys, damage, message):
    run_a, _ = chain
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes((run_a / "layer.safetensors").read_bytes())
    damage(bad)
    out = tmp_path / "out.ply"
    before = scene_file.read_bytes()
    capsys.readouterr()
    assert main(["layers", "apply", str(scene_file), str(bad), "--out", str(out)]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and captured.out == "", err
    assert not out.exists() and scene_file.read_bytes() == before


def test_info_and_diff_describe_layers(chain, capsys):
    run_a, run_b = chain
    la, lb = str(run_a / "layer.safetensors"), str(run_b / "layer.safetensors")
    capsys.readouterr()
    assert main(["layers", "info", la, "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    layer = load_layer(la)
    assert info["removed"] == layer.removed_count and info["added"] == layer.added_count
    assert info["file"]["bytes"] == Path(la).stat().st_size and info["recipe"]["roi"] == CUBE_A
    assert main(["layers", "info", la]) == 0
    text = capsys.readouterr().out
    assert "local prompt 'a red sphere'" in text and f"removed {layer.removed_count} rows" in text
    assert main(["layers", "diff", la, lb, "--json"]) == 0
    diff = json.loads(capsys.readouterr().out)
    assert diff["same_source"] is False and diff["recipe"]["roi"] == [CUBE_A, CUBE_B]
    assert diff["recipe"]["prompts.local.text"] == ["a red sphere", "a blue cone"]


def test_eval_reports_how_well_everything_outside_the_edits_is_preserved(chain, scene_file, tmp_path, capsys):
    """``gaussedit eval`` with the two layers: PSNR/SSIM outside both regions (the mock edits leave every other
    Gaussian bit-identical: near-identical renders there), per region its surroundings; a scene changed outside
    the regions scores far lower."""
    from gaussedit.evaluation import evaluate_scenes

    run_a, run_b = chain
    layers = [run_a / "layer.safetensors", run_b / "layer.safetensors"]
    common = {"prompt_original": "a red cube", "prompt_edit": "a red sphere", "views": 4, "size": 64}
    report = evaluate_scenes(scene_file, run_b / "edited.ply", layers=layers, **common)
    kept = report["preservation"]
    assert set(kept["regions"]) == {str(p) for p in layers}
    assert kept["outside"]["pixels"] > 0 and kept["outside"]["ssim"] > 0.999
    assert kept["outside"]["psnr_db"] is None or kept["outside"]["psnr_db"] > 50
    for region in kept["regions"].values():
        assert 0 < region["covered_share"] < 0.5 and region["surroundings"]["pixels"] > 0
    damaged = load_scene(run_b / "edited.ply")
    damaged.sh_dc[: len(damaged) // 3] += 0.5  # the ground's first rows, outside both regions, brighter
    worse = evaluate_scenes(scene_file, damaged, layers=None, roi=CUBE_A, **common)["preservation"]
    assert worse["outside"]["psnr_db"] < 35 and worse["outside"]["ssim"] < kept["outside"]["ssim"]
    capsys.readouterr()
    assert main(["eval", str(scene_file), str(run_a / "edited.ply"), "--prompt-original", "a", "--prompt-edit", "b",
                 "--layer", str(layers[1]), "--out", str(tmp_path / "ev")]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "do not give the edited scene" in err[0], err
    assert not (tmp_path / "ev").exists()


def test_eval_of_a_run_folder_uses_its_own_layer(chain, scene_file, tmp_path):
    run_a, _ = chain
    out = tmp_path / "ev"
    assert main(["eval", str(scene_file), str(run_a / "edited.ply"), "--prompt-original", "a red cube",
                 "--prompt-edit", "a red sphere", "--views", "2", "--size", "48", "--out", str(out)]) == 0  # fmt: skip
    report = json.loads((out / "eval.json").read_text())
    assert list(report["preservation"]["regions"]) == [str(run_a / "layer.safetensors")]


def _one_line(capsys, argv: list[str]) -> str:
    capsys.readouterr()
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and captured.out == "", (err, captured.out)
    return err[0]


def test_bad_layers_recipe_and_eval_input_is_one_line_and_writes_nothing(chain, scene_file, tmp_path, capsys):
    run_a, run_b = chain
    la, lb = str(run_a / "layer.safetensors"), str(run_b / "layer.safetensors")
    out = tmp_path / "out.ply"
    assert "is not one of the LAYERs" in _one_line(capsys, ["layers", "revert", str(scene_file), la, "--drop", lb,
                                                            "--out", str(out)])  # fmt: skip
    assert "does not exist" in _one_line(capsys, ["layers", "info", str(tmp_path / "missing.safetensors")])
    assert "is the input file" in _one_line(capsys, ["layers", "apply", str(scene_file), la, "--out",
                                                     str(scene_file)])  # fmt: skip
    assert not out.exists()
    assert "is not a readable layer file" in _one_line(capsys, ["edit", "--recipe", str(scene_file), "--out",
                                                            str(tmp_path / "r1")])  # fmt: skip
    assert "is not the scene the layer was made on" in _one_line(
        capsys, ["edit", "--recipe", lb, str(scene_file), "--out", str(tmp_path / "r2")])
    assert "does not exist" in _one_line(capsys, ["eval", str(scene_file), str(run_a / "edited.ply"),
                                                  "--prompt-original", "a", "--prompt-edit", "b", "--layer",
                                                  str(tmp_path / "nope.safetensors"), "--out", str(tmp_path / "ev")])  # fmt: skip
    assert not any((tmp_path / name).exists() for name in ("r1", "r2", "ev"))
