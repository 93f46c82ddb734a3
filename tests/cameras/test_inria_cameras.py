"""INRIA 3DGS cameras.json (gaussedit.cameras.inria): the camera_to_JSON convention, dispatch, bad files."""

from __future__ import annotations

import json

import pytest
import torch

from gaussedit.cameras import load_camera_set, load_camera_views, load_cameras, load_inria_views, orbit_views
from gaussedit.errors import CameraFormatError


def inria_entries(cams) -> list[dict]:
    """What graphdeco-inria/gaussian-splatting's camera_to_JSON writes for OpenCV world-to-camera cameras:
    ``rotation`` = the camera-to-world rotation, ``position`` = the camera centre, focal lengths in pixels."""
    c2w = torch.linalg.inv(cams.viewmats.double())
    return [
        {"id": i, "img_name": f"{i:05d}", "width": cams.width,
         "height": cams.height, "position": c2w[i, :3, 3].tolist(), "rotation": c2w[i, :3, :3].tolist(),
         "fy": float(cams.Ks[i, 1, 1]), "fx": float(cams.Ks[i, 0, 0])}
        for i in range(len(cams))
    ]  # fmt: skip


@pytest.fixture
def cams():
    return orbit_views(5, center=[0.5, 0.0, 0.2], radius=3.0, elevation_deg=15.0, fov_deg=55.0, width=40,
                       height=30, up_axis="-y")  # fmt: skip


def test_round_trip_of_known_cameras(tmp_path, cams):
    path = tmp_path / "cameras.json"
    path.write_text(json.dumps(inria_entries(cams)))
    loaded = load_cameras(path)
    assert (len(loaded), loaded.width, loaded.height) == (5, 40, 30)
    assert torch.allclose(loaded.viewmats.double(), cams.viewmats.double(), atol=1e-5)
    assert torch.allclose(loaded.Ks.double(), cams.Ks.double(), atol=1e-4)  # principal point: the image centre
    assert load_camera_set(path).names == ("00000", "00001", "00002", "00003", "00004")
    assert torch.equal(load_cameras(tmp_path).viewmats, loaded.viewmats)  # a folder holding cameras.json
    assert len(load_camera_views(tmp_path)) == 5


def test_the_convention_on_one_hand_made_camera(tmp_path):
    # identity camera-to-world rotation at (0, 0, -5): it looks along +z at the origin, 5 units ahead
    entry = {"id": 0, "img_name": "a", "width": 20, "height": 10, "position": [0, 0, -5],
             "rotation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "fx": 10.0, "fy": 11.0, "cx": 9.0}  # fmt: skip
    (tmp_path / "c.json").write_text(json.dumps([entry]))
    view = load_inria_views(tmp_path / "c.json")[0]
    assert torch.allclose(view.viewmat, torch.tensor([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 5], [0, 0, 0, 1]]))
    assert view.K.tolist() == [[10.0, 0.0, 9.0], [0.0, 11.0, 5.0], [0.0, 0.0, 1.0]]
    assert view.name == "a" and view.image_path is None


def test_mixed_sizes_pick_one(tmp_path, cams):
    entries = inria_entries(cams)
    entries[0]["width"], entries[0]["height"] = 80, 60
    path = tmp_path / "cameras.json"
    path.write_text(json.dumps(entries))
    with pytest.raises(CameraFormatError, match="image sizes"):
        load_cameras(path)
    assert len(load_cameras(path, size=(40, 30))) == 4
    assert len(load_camera_views(path)) == 5
    single = tmp_path / "one.json"
    single.write_text(json.dumps(entries[1:]))
    assert load_cameras(single, size=(80, 60)).width == 80  # one size: resized


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda e: e.pop("fx"), "camera 1 has no 'fx'"),
        (lambda e: e.update(fy=-3), "'fy' is -3; expected a positive focal length"),
        (lambda e: e.update(width=12.5), "'width' is 12.5; expected a positive whole pixel count"),
        (lambda e: e.update(position=[0, 1]), "'position' must be a 3 list of numbers"),
        (lambda e: e.update(rotation=[[2, 0, 0], [0, 1, 0], [0, 0, 1]]), "not orthonormal"),
        (lambda e: e.update(rotation=[[-1, 0, 0], [0, 1, 0], [0, 0, 1]]), "determinant"),
        (lambda e: e.update(fx="big"), "'fx' is 'big'; expected a finite number"),
        (lambda e: e.update(position=[0, float("nan"), 0]), "non-finite"),
    ],
)
def test_bad_entries_are_one_line_errors(tmp_path, cams, mutate, message):
    entries = inria_entries(cams)
    mutate(entries[1])
    path = tmp_path / "cameras.json"
    path.write_text(json.dumps(entries))
    with pytest.raises(CameraFormatError, match=message) as info:
        load_cameras(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_bad_files(tmp_path):
    path = tmp_path / "cameras.json"
    path.write_text("[")
    with pytest.raises(CameraFormatError, match="not valid JSON"):
        load_inria_views(path)
    path.write_text("[]")
    with pytest.raises(CameraFormatError, match="non-empty list"):
        load_cameras(path)
    path.write_text("[1]")
    with pytest.raises(CameraFormatError, match="camera 0 is a int"):
        load_cameras(path)
    path.write_bytes(b"[\xff]")
    with pytest.raises(CameraFormatError, match="not UTF-8"):
        load_inria_views(path)
