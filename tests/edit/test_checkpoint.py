"""Checkpoint files: exact round trip, pruning, newest lookup, clear errors for missing/foreign/damaged files,
the resume fallback past damaged checkpoints, and the removal of stale atomic-write temporaries."""

from __future__ import annotations

import json
import logging
import os

import numpy as np
import pytest
import torch

from gaussedit.run.checkpoint import (
    CheckpointData,
    CheckpointError,
    DamagedCheckpoint,
    latest_checkpoint,
    load_checkpoint,
    resume_checkpoint,
    save_checkpoint,
)
from gaussedit.run.folder import list_checkpoints, remove_stale_temporaries
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.io.atomic import atomic_write, stale_temporaries, temporary_target
from gaussedit.scene.gaussians import Gaussians


def _gaussians(n: int, seed: int = 0, degree: int = 1) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    extras = {"nx": np.arange(n, dtype=np.float32), "label": np.arange(n, dtype=np.uint8), "w": np.ones(n)}
    k = {0: 0, 1: 3}[degree]
    return Gaussians(r(n, 3), r(n, 3), r(n, 4), r(n), r(n, 3), r(n, k, 3), extras=extras)


def _data(step: int, n: int = 5) -> CheckpointData:
    adam = {"means": {"exp_avg": torch.randn(n, 3), "exp_avg_sq": torch.rand(n, 3), "step": torch.tensor(7.0)}}
    return CheckpointData(
        step=step,
        edited=_gaussians(n, seed=step),
        optimizer=adam,
        buffers={"densify_count": torch.arange(n, dtype=torch.float32)},
        state={"seed": 3, "loss_curve": {"loss": [0.1, 1e-30, 3.141592653589793]}, "config": {"seed": 3}},
    )


def test_round_trip_is_exact(tmp_path):
    data = _data(12)
    path = save_checkpoint(tmp_path, data)
    assert path == tmp_path / "checkpoints" / "step-000012.safetensors"
    back = load_checkpoint(path)
    assert back.step == 12
    assert back.edited.equal(data.edited)
    assert {k: v.dtype for k, v in back.edited.extras.items()} == {k: v.dtype for k, v in data.edited.extras.items()}
    for key in ("exp_avg", "exp_avg_sq"):
        assert torch.equal(back.optimizer["means"][key], data.optimizer["means"][key])
    assert back.optimizer["means"]["step"].shape == () and float(back.optimizer["means"]["step"]) == 7.0
    assert torch.equal(back.buffers["densify_count"], data.buffers["densify_count"])
    assert back.state["loss_curve"] == data.state["loss_curve"] and back.state["step"] == 12


def test_single_gaussian_and_degree_zero(tmp_path):
    data = CheckpointData(step=1, edited=_gaussians(1, degree=0))
    back = load_checkpoint(save_checkpoint(tmp_path, data))
    assert back.edited.equal(data.edited) and back.edited.opacity_logits.shape == (1,)


def test_keeps_only_the_newest(tmp_path):
    for step in (100, 200, 300, 400):
        save_checkpoint(tmp_path, _data(step), keep=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step-000300.safetensors", "step-000400.safetensors"]
    assert latest_checkpoint(tmp_path).name == "step-000400.safetensors"
    assert latest_checkpoint(tmp_path / "checkpoints").name == "step-000400.safetensors"
    assert list_checkpoints(tmp_path / "checkpoints") == list_checkpoints(tmp_path)


def test_missing_and_empty_folders(tmp_path):
    with pytest.raises(CheckpointError, match=r"no such folder; pass the --out folder"):
        latest_checkpoint(tmp_path / "nope")
    with pytest.raises(CheckpointError, match="no checkpoint found"):
        latest_checkpoint(tmp_path)


def test_damaged_and_foreign_files(tmp_path):
    path = save_checkpoint(tmp_path, _data(5))
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(CheckpointError, match="not a readable checkpoint") as info:
        load_checkpoint(path)
    assert "\n" not in str(info.value)
    from safetensors.numpy import save

    foreign = tmp_path / "other.safetensors"
    foreign.write_bytes(save({"x": np.zeros(2, np.float32)}))
    with pytest.raises(CheckpointError, match="not a gaussedit checkpoint"):
        load_checkpoint(foreign)


def test_fingerprint_sees_every_bit():
    g = _gaussians(4)
    h = scene_fingerprint(g)
    assert h == scene_fingerprint(g.copy())
    other = g.copy()
    other.means[2, 1] = torch.nextafter(other.means[2, 1], torch.tensor(1e9))
    assert scene_fingerprint(other) != h
    other = g.copy()
    other.extras["label"][0] = 9
    assert scene_fingerprint(other) != h


# ---------------------------------------------------------------------------------------------- damage
def _rewrite(path, *, drop=(), change=None, metadata=None):
    """Re-save a checkpoint's arrays/metadata with changes (keeping or dropping its digest)."""
    from safetensors import safe_open
    from safetensors.numpy import save

    with safe_open(str(path), framework="numpy") as f:
        arrays = {k: f.get_tensor(k) for k in f.keys() if k not in drop}
        meta = dict(f.metadata())
    if change:
        arrays.update(change)
    meta.update(metadata or {})
    meta = {k: v for k, v in meta.items() if v is not None}
    path.write_bytes(save(arrays, metadata=meta))


def _flip(path, offset, bit=0x01):
    raw = bytearray(path.read_bytes())
    raw[offset if offset >= 0 else len(raw) + offset] ^= bit
    path.write_bytes(bytes(raw))


DAMAGE = {
    "truncated": (lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]), "not a readable checkpoint"),
    "empty": (lambda p: p.write_bytes(b""), "not a readable checkpoint"),
    "not safetensors": (lambda p: p.write_bytes(os.urandom(4096)), "not a readable checkpoint"),
    "flipped header bit": (lambda p: _flip(p, 12, 0x40), "not a readable checkpoint|checksum mismatch|wrong"),
    "flipped data bit": (lambda p: _flip(p, -3), "checksum mismatch"),
    "changed state value": (lambda p: p.write_bytes(p.read_bytes().replace(b"3.141592653589793", b"3.141592653589794")),
                            "checksum mismatch"),
    "foreign format": (lambda p: _rewrite(p, metadata={"gaussedit_checkpoint": "0"}), "not a gaussedit checkpoint"),
    "no state": (lambda p: _rewrite(p, metadata={"state": None, "gaussedit_sha256": None}), "missing 'state'"),
    "state not json": (lambda p: _rewrite(p, metadata={"state": "{oops", "gaussedit_sha256": None}), "not JSON"),
    "step mismatch": (lambda p: _rewrite(p, metadata={"state": json.dumps({"step": 4}), "gaussedit_sha256": None}),
                      "state step 4 in a file named step-000005"),
    "tensor missing": (lambda p: _rewrite(p, drop=("gaussians/quats",), metadata={"gaussedit_sha256": None}),
                       "missing gaussians/quats"),
    "adam moment missing": (lambda p: _rewrite(p, drop=("adam/means/exp_avg_sq",), metadata={"gaussedit_sha256": None}),
                            "missing adam/means/exp_avg_sq"),
    "adam shape": (lambda p: _rewrite(p, change={"adam/means/exp_avg": np.zeros((4, 3), np.float32),
                                                  "adam/means/exp_avg_sq": np.zeros((4, 3), np.float32)},
                                      metadata={"gaussedit_sha256": None}), "moments of shape"),
    "rows differ": (lambda p: _rewrite(p, change={"gaussians/quats": np.ones((4, 4), np.float32)},
                                       metadata={"gaussedit_sha256": None}), "inconsistent Gaussians"),
}  # fmt: skip


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_every_kind_of_damage_is_one_line_naming_the_file(tmp_path, damage):
    path = save_checkpoint(tmp_path, _data(5))
    assert load_checkpoint(path).step == 5
    make, message = DAMAGE[damage]
    make(path)
    with pytest.raises(DamagedCheckpoint) as info:
        load_checkpoint(path)
    import re

    assert re.search(message, info.value.reason), info.value.reason
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)
    assert isinstance(info.value, CheckpointError)


@pytest.mark.parametrize("where", ["gaussians/means", "adam/means/exp_avg", "buffers/densify_count"])
def test_non_finite_tensors_are_damage(tmp_path, where):
    data = _data(5)
    bad = {"gaussians/means": data.edited.means, "adam/means/exp_avg": data.optimizer["means"]["exp_avg"],
           "buffers/densify_count": data.buffers["densify_count"]}[where]  # fmt: skip
    bad.view(-1)[2] = float("nan") if where != "buffers/densify_count" else float("inf")
    path = save_checkpoint(tmp_path, data)
    with pytest.raises(DamagedCheckpoint, match=f"non-finite values in {where}"):
        load_checkpoint(path)


def test_big_endian_extras_pass_the_digest(tmp_path):
    data = _data(5)
    data.edited.extras["w"] = np.arange(5, dtype=">f8")
    back = load_checkpoint(save_checkpoint(tmp_path, data))
    assert np.array_equal(back.edited.extras["w"], np.arange(5.0))


def test_checkpoints_without_a_digest_still_load(tmp_path):
    data = _data(5)
    path = save_checkpoint(tmp_path, data)
    _rewrite(path, metadata={"gaussedit_sha256": None})
    assert load_checkpoint(path).edited.equal(data.edited)


# ---------------------------------------------------------------------------------------------- resume fallback
def test_resume_falls_back_past_damaged_newest_ones_and_sets_them_aside(tmp_path, caplog):
    for step in (100, 200, 300):
        save_checkpoint(tmp_path, _data(step), keep=3)
    folder = tmp_path / "checkpoints"
    (folder / "step-000300.safetensors").write_bytes(b"garbage")
    DAMAGE["flipped data bit"][0](folder / "step-000200.safetensors")
    with caplog.at_level(logging.WARNING, logger="gaussedit.run.checkpoint"):
        path, data = resume_checkpoint(tmp_path)
    assert path == folder / "step-000100.safetensors" and data.step == 100
    assert data.edited.equal(_data(100).edited)
    warnings = [r.getMessage() for r in caplog.records]
    assert len(warnings) == 2
    assert warnings[0].startswith(f"checkpoint {folder / 'step-000300.safetensors'} is damaged (not a readable")
    assert "kept it as step-000300.safetensors.damaged; resuming from step-000100.safetensors" in warnings[0]
    assert "step-000200.safetensors is damaged (checksum mismatch" in warnings[1]
    assert (folder / "step-000300.safetensors.damaged").read_bytes() == b"garbage"  # kept for inspection
    assert list_checkpoints(tmp_path) == [path]
    # the resumed run's rotation sees only real checkpoints: keep=2 keeps 100 and the new 200
    save_checkpoint(tmp_path, _data(200), keep=2)
    save_checkpoint(tmp_path, _data(300), keep=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step-000200.safetensors", "step-000300.safetensors"]
    assert sorted(p.name for p in folder.glob("*.damaged")) == ["step-000200.safetensors.damaged",
                                                                 "step-000300.safetensors.damaged"]  # fmt: skip
    # set aside a second time: a new name, the first damaged copy is not overwritten
    (folder / "step-000300.safetensors").write_bytes(b"again")
    resume_checkpoint(tmp_path)
    assert (folder / "step-000300.safetensors.damaged.1").read_bytes() == b"again"
    assert (folder / "step-000300.safetensors.damaged").read_bytes() == b"garbage"


def test_resume_with_every_checkpoint_damaged_is_one_line_and_renames_nothing(tmp_path, caplog):
    for step in (100, 200):
        save_checkpoint(tmp_path, _data(step))
    for path in list_checkpoints(tmp_path):
        path.write_bytes(path.read_bytes()[:50])
    before = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    with caplog.at_level(logging.WARNING), pytest.raises(CheckpointError) as info:
        resume_checkpoint(tmp_path)
    message = str(info.value)
    assert "\n" not in message and "none of the 2 checkpoint(s)" in message
    assert "step-000200.safetensors: not a readable" in message and "step-000100.safetensors: not a readable" in message
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == before and not caplog.records


def test_resume_of_a_file_takes_exactly_that_file(tmp_path):
    for step in (100, 200):
        save_checkpoint(tmp_path, _data(step))
    older, newest = list_checkpoints(tmp_path)
    path, data = resume_checkpoint(older)  # an older good file, although a newer one exists
    assert path == older and data.step == 100
    newest.write_bytes(newest.read_bytes()[:-10])
    with pytest.raises(DamagedCheckpoint, match=r"step-000200\.safetensors: not a readable checkpoint"):
        resume_checkpoint(newest)  # no fallback to the older one
    assert newest.exists() and not newest.with_name(newest.name + ".damaged").exists()
    with pytest.raises(CheckpointError, match="no such folder"):
        resume_checkpoint(tmp_path / "nope")


def test_resume_needs_the_config_and_loss_curve(tmp_path):
    data = _data(100)
    data.state.pop("config")
    save_checkpoint(tmp_path, data)
    save_checkpoint(tmp_path, _data(50))
    path, _ = resume_checkpoint(tmp_path)
    assert path.name == "step-000050.safetensors"


# ---------------------------------------------------------------------------------------------- rotation
def test_rotation_never_deletes_the_checkpoint_just_written(tmp_path):
    for step in (300, 400):
        save_checkpoint(tmp_path, _data(step), keep=2)
    save_checkpoint(tmp_path, _data(100), keep=2)  # e.g. a resume from an older file
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step-000100.safetensors", "step-000400.safetensors"]
    save_checkpoint(tmp_path, _data(500), keep=1)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step-000500.safetensors"]


def test_a_failed_write_keeps_every_older_checkpoint(tmp_path, monkeypatch):
    import gaussedit.run.checkpoint as ckpt

    for step in (100, 200):
        save_checkpoint(tmp_path, _data(step), keep=2)
    original = ckpt.atomic_write

    class DiskFull(OSError):
        pass

    def failing(path):
        class Writer:
            def __enter__(self):
                self.cm = original(path)
                self.f = self.cm.__enter__()
                return self

            def write(self, data):
                self.f.write(data[:100])
                raise DiskFull("no space left")

            def __exit__(self, *exc):
                return self.cm.__exit__(*exc)

        return Writer()

    monkeypatch.setattr(ckpt, "atomic_write", failing)
    with pytest.raises(DiskFull):
        save_checkpoint(tmp_path, _data(300), keep=1)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["step-000100.safetensors", "step-000200.safetensors"]
    assert sorted(p.name for p in (tmp_path / "checkpoints").iterdir()) == [
        "step-000100.safetensors", "step-000200.safetensors"]  # fmt: skip


# ---------------------------------------------------------------------------------------------- stale temporaries
def test_the_temporary_pattern_matches_the_names_atomic_write_makes(tmp_path):
    for name in ("edited.ply", "step-000140.safetensors", "report.json"):
        with atomic_write(tmp_path / name) as f:
            f.write(b"x")
            (tmp,) = [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
            assert temporary_target(tmp.name) == name and temporary_target(tmp) == name
            assert stale_temporaries(tmp_path, lambda n, name=name: n == name) == [tmp]
    for other in ("edited.ply", ".edited.ply.tmp", "edited.ply.a1b2c3d4.tmp", ".edited.ply.A1B2C3D4.tmp",
                  ".edited.ply.a1b2c3d.tmp", ".edited.ply.a1b2c3d4.tmp.bak", "notes.tmp", ".a1b2c3d4.tmp"):
        assert temporary_target(other) is None, other  # fmt: skip


def test_remove_stale_temporaries_only_removes_gaussedit_leftovers(tmp_path, caplog):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    stale = [run / ".edited.ply.a1b2c3d4.tmp", run / ".after.png.zz_9y8x7.tmp", run / ".edited_mesh.glb.qwertyui.tmp",
             run / "checkpoints" / ".step-000140.safetensors.k3j_9x2a.tmp"]  # fmt: skip
    kept = [run / "notes.txt", run / ".notes.txt.a1b2c3d4.tmp", run / ".edited.ply.tmp",
            run / "checkpoints" / ".edited.ply.a1b2c3d4.tmp", run / "checkpoints" / ".best.safetensors.a1b2c3d4.tmp",
            run / "checkpoints" / "step-000100.safetensors", run / "sub" / ".edited.ply.a1b2c3d4.tmp"]  # fmt: skip
    for path in stale + kept:
        path.parent.mkdir(exist_ok=True)
        path.write_bytes(b"x")
    (run / ".report.json.a1b2c3d4.tmp").mkdir()  # a folder with the name: not a file, kept
    (run / ".before.png.a1b2c3d4.tmp").symlink_to(run / "notes.txt")  # a symlink: kept (and its target)
    with caplog.at_level(logging.INFO, logger="gaussedit.run.folder"):
        removed = remove_stale_temporaries(run)
    assert sorted(removed) == sorted(stale)
    assert not any(p.exists() for p in stale) and all(p.exists() for p in kept)
    assert (run / ".report.json.a1b2c3d4.tmp").is_dir() and (run / ".before.png.a1b2c3d4.tmp").is_symlink()
    (line,) = [r.getMessage() for r in caplog.records]
    assert line.startswith(f"removed 4 stale temporary files of interrupted writes from {run}: ")
    assert "checkpoints/.step-000140.safetensors.k3j_9x2a.tmp" in line
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="gaussedit.run.folder"):
        assert remove_stale_temporaries(run) == [] and remove_stale_temporaries(tmp_path / "missing") == []
    assert not caplog.records  # nothing removed: no log line
