"""COLMAP sparse models, text and binary, written by the tests' own writer (conftest.py)."""

from __future__ import annotations

import logging
import struct

import numpy as np
import pytest
import torch

from gaussedit.cameras import batch_views, group_views_by_size, load_colmap, read_colmap_model
from gaussedit.cameras.colmap import read_cameras_binary, read_images_binary, read_images_text
from gaussedit.cameras.rotations import quaternion_to_rotation_matrix
from gaussedit.errors import CameraFormatError


@pytest.mark.parametrize("fmt", ["text", "binary"])
def test_reads_back_what_was_written(tmp_path, colmap_model, colmap_writer, fmt):
    folder = colmap_writer[fmt](colmap_model, tmp_path / "sparse" / "0")
    model = read_colmap_model(folder)
    assert model.path == folder
    assert sorted(model.cameras) == [1, 2, 7]
    for cid, (name, w, h, params) in colmap_model.cameras.items():
        cam = model.cameras[cid]
        assert (cam.model, cam.width, cam.height, cam.params) == (name, w, h, params)
    assert [im.name for im in model.images] == ["a.jpg", "b.jpg", "c.jpg", "d.jpg"]  # sorted by name
    written = {im[4]: im for im in colmap_model.images}
    for im in model.images:
        iid, q, t, cid, _, _ = written[im.name]
        assert (im.image_id, im.qvec, im.tvec, im.camera_id) == (iid, q, t, cid)
    pts = model.points
    assert pts is not None and len(pts) == 2
    assert pts.ids.tolist() == [10, 11]
    np.testing.assert_array_equal(pts.xyz, [[0.1, 0.2, 0.3], [-1.0, 2.0, 0.5]])
    np.testing.assert_array_equal(pts.rgb, [[255, 0, 10], [1, 2, 3]])
    assert pts.rgb.dtype == np.uint8


def test_text_and_binary_agree(tmp_path, colmap_model, colmap_writer):
    a = read_colmap_model(colmap_writer["text"](colmap_model, tmp_path / "t"))
    b = read_colmap_model(colmap_writer["binary"](colmap_model, tmp_path / "b"))
    assert a.cameras == b.cameras and a.images == b.images
    va, vb = a.views(), b.views()
    for x, y in zip(va, vb):
        assert x.name == y.name and torch.equal(x.viewmat, y.viewmat) and torch.equal(x.K, y.K)


def test_views_are_opencv_world_to_camera(tmp_path, colmap_model, colmap_writer):
    views = load_colmap(colmap_writer["binary"](colmap_model, tmp_path / "m"))
    by_name = {v.name: v for v in views}
    b = by_name["b.jpg"]
    R = quaternion_to_rotation_matrix(torch.tensor([0.5, 0.5, 0.5, 0.5], dtype=torch.float64))
    assert torch.allclose(b.viewmat[:3, :3].double(), R, atol=1e-7)
    assert torch.allclose(b.viewmat[:3, 3], torch.tensor([-1.0, 0.5, 5.0]))
    assert torch.equal(b.viewmat[3], torch.tensor([0.0, 0.0, 0.0, 1.0]))
    # A world point projects with x_cam = R X + t and K (distortion ignored).
    X = torch.tensor([0.3, -0.2, 0.1], dtype=torch.float64)
    x_cam = R @ X + torch.tensor([-1.0, 0.5, 5.0], dtype=torch.float64)
    uv = (b.K.double() @ x_cam)[:2] / x_cam[2]
    expected = torch.stack([50.0 * x_cam[0] / x_cam[2] + 31.5, 51.0 * x_cam[1] / x_cam[2] + 23.5])
    assert torch.allclose(uv, expected, atol=1e-4)
    a = by_name["a.jpg"]  # SIMPLE_RADIAL: f, cx, cy
    assert torch.equal(a.K, torch.tensor([[30.0, 0, 16.0], [0, 30.0, 16.5], [0, 0, 1]]))
    assert a.size == (32, 32)


def test_batching_by_size(tmp_path, colmap_model, colmap_writer):
    views = load_colmap(colmap_writer["text"](colmap_model, tmp_path / "m"))
    with pytest.raises(CameraFormatError, match="2 image sizes") as info:
        batch_views(views)
    assert "\n" not in str(info.value)
    cset = batch_views(views, size=(64, 48))
    assert cset.names == ("b.jpg", "c.jpg", "d.jpg")
    assert len(cset.cameras) == 3 and cset.cameras.width == 64
    groups = group_views_by_size(views)
    assert list(groups) == [(64, 48), (32, 32)]  # most common first
    assert groups[(32, 32)].names == ("a.jpg",)
    with pytest.raises(CameraFormatError, match="no view has image size 10x10"):
        batch_views(views, size=(10, 10))


def test_image_paths_found_next_to_sparse(tmp_path, colmap_model, colmap_writer):
    folder = colmap_writer["binary"](colmap_model, tmp_path / "proj" / "sparse" / "0")
    (tmp_path / "proj" / "images").mkdir()
    (tmp_path / "proj" / "images" / "a.jpg").write_bytes(b"")
    views = {v.name: v for v in load_colmap(tmp_path / "proj")}  # project folder: finds sparse/0
    assert views["a.jpg"].image_path == tmp_path / "proj" / "images" / "a.jpg"
    assert views["b.jpg"].image_path is None
    assert read_colmap_model(folder).path == folder


def test_distortion_is_ignored_with_a_warning(tmp_path, colmap_model, colmap_writer, caplog):
    folder = colmap_writer["text"](colmap_model, tmp_path / "m")
    with caplog.at_level(logging.WARNING, logger="gaussedit.cameras.colmap"):
        read_colmap_model(folder)
    warned = [r.getMessage() for r in caplog.records if "distortion" in r.getMessage()]
    assert len(warned) == 1 and "SIMPLE_RADIAL" in warned[0]  # the OPENCV camera has zero distortion


def test_binary_preferred_and_points_optional(tmp_path, colmap_model, colmap_writer):
    folder = colmap_writer["text"](colmap_model, tmp_path / "m")
    colmap_model.images = colmap_model.images[:1]
    colmap_writer["binary"](colmap_model, folder)
    assert [im.name for im in read_colmap_model(folder).images] == ["c.jpg"]
    (folder / "points3D.bin").unlink()
    assert read_colmap_model(folder).points is None
    assert read_colmap_model(folder, read_points=False).points is None


# ---------------------------------------------------------------------------------------------- malformed
def _one_line_error(fn, match):
    with pytest.raises(CameraFormatError, match=match) as info:
        fn()
    assert "\n" not in str(info.value)
    return str(info.value)


@pytest.mark.parametrize(
    "cameras_txt, match",
    [
        ("1 PINHOLE 64 48 60 60 32\n", "takes 4 parameters, got 3"),
        ("1 PINHOLE 64 48 60 sixty 32 24\n", "'sixty'; expected a number"),
        ("1 FISHEYE_X 64 48 1 2 3\n", "unknown camera model 'FISHEYE_X'"),
        ("1 OPENCV_FISHEYE 64 48 1 1 1 1 0 0 0 0\n", "not supported"),
        ("1 PINHOLE 0 48 60 60 32 24\n", "must be positive"),
        ("1 PINHOLE 64\n", "got 3 fields"),
        ("1 PINHOLE 64 48 -60 60 32 24\n", "focal lengths must be positive"),
    ],
)
def test_malformed_cameras_text(tmp_path, colmap_model, colmap_writer, cameras_txt, match):
    folder = colmap_writer["text"](colmap_model, tmp_path / "m")
    (folder / "cameras.txt").write_text("# header\n" + cameras_txt)
    msg = _one_line_error(lambda: read_colmap_model(folder), match)
    assert "cameras.txt:2" in msg  # names the file and line


@pytest.mark.parametrize(
    "images_txt, match",
    [
        ("1 1 0 0 0 0 0 1 a.jpg\n\n", "got 9 fields"),
        ("1 0 0 0 0 0 0 0 1 a.jpg\n\n", "zero quaternion"),
        ("1 1 0 0 0 0 0 x 1 a.jpg\n\n", "'x'; expected a number"),
        ("1 1 0 0 0 0 0 0 5 a.jpg\n\n", "uses camera 5"),
    ],
)
def test_malformed_images_text(tmp_path, colmap_model, colmap_writer, images_txt, match):
    folder = colmap_writer["text"](colmap_model, tmp_path / "m")
    (folder / "images.txt").write_text(images_txt)
    _one_line_error(lambda: read_colmap_model(folder), match)


def test_images_text_blank_point_lines(tmp_path):
    path = tmp_path / "images.txt"
    path.write_text("# c\n1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 1 2 3 1 b.png\n1.0 2.0 -1\n\n")
    images = read_images_text(path)
    assert [im.name for im in images] == ["a.png", "b.png"]
    assert images[1].tvec == (1.0, 2.0, 3.0)


def test_truncated_and_corrupt_binary(tmp_path, colmap_model, colmap_writer):
    folder = colmap_writer["binary"](colmap_model, tmp_path / "m")
    data = (folder / "images.bin").read_bytes()
    (folder / "images.bin").write_bytes(data[:-30])
    _one_line_error(lambda: read_images_binary(folder / "images.bin"), "truncated|past the end")
    (folder / "images.bin").write_bytes(data + b"\x00\x01")
    _one_line_error(lambda: read_images_binary(folder / "images.bin"), "unexpected bytes")
    (folder / "images.bin").write_bytes(struct.pack("<Q", 10**12) + data[8:])
    _one_line_error(lambda: read_images_binary(folder / "images.bin"), "header says")
    cams = (folder / "cameras.bin").read_bytes()
    (folder / "cameras.bin").write_bytes(cams[:20])
    _one_line_error(lambda: read_cameras_binary(folder / "cameras.bin"), "truncated")
    bad_model = struct.pack("<Q", 1) + struct.pack("<iiQQ", 1, 42, 8, 8) + struct.pack("<3d", 1, 2, 3)
    (folder / "cameras.bin").write_bytes(bad_model)
    _one_line_error(lambda: read_cameras_binary(folder / "cameras.bin"), "unknown model id 42")
    (folder / "points3D.bin").write_bytes(b"\x01")
    (folder / "cameras.bin").write_bytes(cams)
    (folder / "images.bin").write_bytes(data)
    _one_line_error(lambda: read_colmap_model(folder), "truncated")
    assert read_colmap_model(folder, read_points=False).images


def test_missing_model(tmp_path):
    _one_line_error(lambda: read_colmap_model(tmp_path), "no COLMAP model found")
    (tmp_path / "cameras.txt").write_bytes(b"\xff\xfe\x00binary")
    (tmp_path / "images.txt").write_text("")
    _one_line_error(lambda: read_colmap_model(tmp_path), r"not UTF-8 text .*; a binary COLMAP model must be named .bin")
