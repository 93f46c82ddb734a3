"""load_scene / save_scene / detect_format: dispatch, options and the errors of the public API."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from plyfile import PlyData, PlyElement

from gaussedit.errors import GaussEditError, SceneFormatError, SceneValidationError
from gaussedit.io import SUPPORTED_READ, SUPPORTED_WRITE, detect_format, load_scene, save_scene
from gaussedit.io.ply import vertex_records


def test_supported_formats():
    assert set(SUPPORTED_READ) == {"ply", "compressed_ply", "splat", "spz", "sog"}
    assert set(SUPPORTED_WRITE) == {"ply", "splat", "spz"}


def test_save_dispatches_on_suffix(tmp_path, random_scene):
    g = random_scene(n=7)
    save_scene(g, tmp_path / "a.ply")
    save_scene(g, tmp_path / "a.SPLAT")
    assert (tmp_path / "a.ply").read_bytes().startswith(b"ply\n")
    assert (tmp_path / "a.SPLAT").stat().st_size == 7 * 32
    assert detect_format(tmp_path / "a.ply") == "ply"
    assert detect_format(tmp_path / "a.SPLAT") == "splat"


def test_explicit_format_overrides_the_suffix(tmp_path, random_scene):
    g = random_scene(n=3)
    path = tmp_path / "scene.bin"
    save_scene(g, path, format="ply")
    assert detect_format(path) == "ply"  # recognised by its 'ply' magic
    assert load_scene(path).equal(g)
    save_scene(g, tmp_path / "x.compressed.ply", format="ply")
    assert detect_format(tmp_path / "x.compressed.ply") == "ply"  # header, not name


@pytest.mark.parametrize(
    "name,fmt,phrase",
    [
        ("out.compressed.ply", None, "writing SuperSplat compressed PLY is not supported"),
        ("out.xyz", None, "unknown scene format"),
        ("out.ply", "compressed_ply", "cannot write format 'compressed_ply'"),
        ("out.ply", "obj", "cannot write format 'obj'"),
    ],
)
def test_save_refuses_unsupported_formats(tmp_path, random_scene, name, fmt, phrase):
    with pytest.raises(SceneFormatError, match=phrase):
        save_scene(random_scene(n=2), tmp_path / name, format=fmt)
    assert list(tmp_path.iterdir()) == []


def test_save_into_missing_folder(tmp_path, random_scene):
    with pytest.raises(SceneFormatError, match="does not exist"):
        save_scene(random_scene(n=2), tmp_path / "nope" / "a.ply")


def test_load_missing_file_and_unknown_format(tmp_path):
    with pytest.raises(SceneFormatError, match="no such file"):
        load_scene(tmp_path / "missing.ply")
    with pytest.raises(SceneFormatError, match="no such file"):
        load_scene(tmp_path / "missing.splat")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(SceneFormatError, match="unknown scene format"):
        load_scene(tmp_path / "notes.txt")
    with pytest.raises(SceneFormatError, match="is a folder"):
        load_scene(tmp_path)


def test_device_and_dtype(tmp_path, random_scene):
    g = random_scene(n=5, degree=1)
    path = tmp_path / "a.ply"
    save_scene(g, path)
    g64 = load_scene(path, device="cpu", dtype=torch.float64)
    assert g64.dtype == torch.float64 and g64.device.type == "cpu"
    assert all(t.dtype == torch.float64 for _, t in g64.tensors())
    assert g64.to(dtype=torch.float32).equal(g)


def test_validate_reports_nan_with_the_file_name(tmp_path, random_scene):
    g = random_scene(n=6)
    g.opacity_logits[4] = float("nan")
    path = tmp_path / "nan.ply"
    PlyData([PlyElement.describe(vertex_records(g), "vertex")]).write(str(path))  # save_scene refuses NaN
    with pytest.raises(SceneValidationError) as info:
        load_scene(path)
    message = str(info.value)
    assert message.startswith(f"{path}: opacity_logits has non-finite values")
    assert "\n" not in message
    assert isinstance(info.value, GaussEditError)
    assert np.isnan(load_scene(path, validate=False).opacity_logits[4].item())


def test_save_does_not_modify_the_scene(tmp_path, random_scene):
    g = random_scene(n=20, degree=2)
    g.extras["w"] = np.arange(20, dtype=np.float64)
    before = g.copy()
    save_scene(g, tmp_path / "a.ply")
    save_scene(g, tmp_path / "a.splat")
    assert g.equal(before)


def test_overwriting_the_input_file_in_place(tmp_path, random_scene):
    path = tmp_path / "same.ply"
    save_scene(random_scene(n=9, degree=3), path)
    original = path.read_bytes()
    save_scene(load_scene(path), path)
    assert path.read_bytes() == original
