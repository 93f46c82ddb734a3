"""No scene file with a NaN or an infinity is ever written: every writer refuses such a scene with one line (file,
field, number of rows, first row) before it creates any file, hidden temporary files included."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
import torch

from gaussedit.errors import GaussEditError, SceneValidationError
from gaussedit.io import SUPPORTED_WRITE, load_scene, save_scene
from gaussedit.io.ply import write_ply
from gaussedit.io.splat import write_splat
from gaussedit.scene.gaussians import TENSOR_FIELDS

N = 6

WRITERS = {
    "write_ply": (write_ply, "scene.ply", ".ply"),
    "write_splat": (write_splat, "scene.splat", ".splat"),
    **{f"save_scene .{fmt}": (save_scene, f"scene.{fmt}", f".{fmt}") for fmt in SUPPORTED_WRITE},
}


def _poisoned(random_scene, field: str, rows: list[int], value: float, dtype=torch.float32):
    g = random_scene(n=N, degree=1, seed=3, dtype=dtype)
    t = getattr(g, field)
    for r in rows:
        t.view(N, -1)[r, -1] = value
    return g


def _assert_refused(info, path, field: str, count: int, first: int) -> None:
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: cannot write "), message
    assert re.search(rf"\b{re.escape(field)} has .* in {count} of {N} Gaussians \(first at row {first}\)", message), (
        message
    )
    assert isinstance(info.value, GaussEditError)


@pytest.mark.parametrize("writer", list(WRITERS), ids=list(WRITERS))
@pytest.mark.parametrize("field", TENSOR_FIELDS)
@pytest.mark.parametrize("value", [float("nan"), float("inf"), float("-inf")], ids=["nan", "inf", "-inf"])
def test_non_finite_field_is_refused_and_nothing_is_created(tmp_path, random_scene, writer, field, value):
    write, name, _ = WRITERS[writer]
    g = _poisoned(random_scene, field, [4], value)
    path = tmp_path / name
    with pytest.raises(SceneValidationError) as info:
        write(g, path)
    _assert_refused(info, path, field, 1, 4)
    assert os.listdir(tmp_path) == []  # no file, no hidden .tmp


@pytest.mark.parametrize("writer", list(WRITERS), ids=list(WRITERS))
def test_message_counts_the_rows_and_names_the_first(tmp_path, random_scene, writer):
    write, name, _ = WRITERS[writer]
    g = _poisoned(random_scene, "quats", [5, 2, 3], float("nan"))
    with pytest.raises(SceneValidationError) as info:
        write(g, tmp_path / name)
    _assert_refused(info, tmp_path / name, "quats", 3, 2)


@pytest.mark.parametrize("writer", list(WRITERS), ids=list(WRITERS))
def test_non_finite_extra_is_refused(tmp_path, random_scene, writer):
    write, name, _ = WRITERS[writer]
    g = random_scene(n=N, seed=4)
    g.extras = {"label": np.arange(N, dtype=np.int32), "weight": np.ones(N, dtype=np.float64)}
    g.extras["weight"][1] = np.inf
    path = tmp_path / name
    with pytest.raises(SceneValidationError) as info:
        write(g, path)
    _assert_refused(info, path, "extra property 'weight'", 1, 1)
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("writer", list(WRITERS), ids=list(WRITERS))
def test_refused_write_keeps_the_existing_file(tmp_path, random_scene, writer):
    write, name, _ = WRITERS[writer]
    path = tmp_path / name
    write(random_scene(n=N, seed=5), path)
    before = path.read_bytes()
    with pytest.raises(SceneValidationError):
        write(_poisoned(random_scene, "sh_dc", [0], float("nan")), path)
    assert path.read_bytes() == before
    assert os.listdir(tmp_path) == [name]


def test_float64_values_beyond_float32_are_refused_by_ply(tmp_path, random_scene):
    """A finite float64 scene whose value overflows the file's float32 would be written as inf."""
    g = random_scene(n=N, dtype=torch.float64)
    g.means[3, 1] = 1e39
    with pytest.raises(SceneValidationError) as info:
        write_ply(g, tmp_path / "big.ply")
    _assert_refused(info, tmp_path / "big.ply", "means", 1, 3)
    assert "float32 range" in str(info.value)
    assert os.listdir(tmp_path) == []


def test_log_scales_whose_exp_overflows_are_refused_by_splat(tmp_path, random_scene):
    g = random_scene(n=N)
    g.log_scales[2, 0] = 89.0  # exp(89) > 3.4e38: a .splat stores linear float32 scales
    with pytest.raises(SceneValidationError) as info:
        write_splat(g, tmp_path / "big.splat")
    _assert_refused(info, tmp_path / "big.splat", "log_scales", 1, 2)
    assert os.listdir(tmp_path) == []


def test_float64_scene_within_float32_range_is_written(tmp_path, random_scene):
    g = random_scene(n=N, dtype=torch.float64)
    g.means[0, 0] = 3e38
    write_ply(g, tmp_path / "ok.ply")
    assert load_scene(tmp_path / "ok.ply").means[0, 0].item() == pytest.approx(3e38, rel=1e-6)


def test_huge_float64_quaternion_is_written_as_its_direction(tmp_path, random_scene):
    """The norm of (1e200, 0, 0, 0) overflowed to inf, so the .splat got the zero rotation (128, 128, 128, 128)."""
    g = random_scene(n=2, dtype=torch.float64)
    g.quats[0] = torch.tensor([1e200, 0.0, 0.0, 0.0], dtype=torch.float64)
    g.quats[1] = torch.tensor([0.0, -1e200, 0.0, 0.0], dtype=torch.float64)
    before = g.quats.clone()
    path = tmp_path / "q.splat"
    write_splat(g, path)
    assert torch.equal(g.quats, before)  # the scene is not modified
    rotation = np.frombuffer(path.read_bytes(), dtype=np.uint8).reshape(2, 32)[:, 28:]
    assert rotation.tolist() == [[255, 128, 128, 128], [128, 0, 128, 128]]
