"""`gaussedit render` draws each view from its own camera, with the requested background.

The scene is small and asymmetric (three coloured clusters and a white one, off centre), so that every camera sees
it differently. With a cameras file the test knows every camera exactly and renders it directly with the renderer
(the expected PNG bytes, within 1 of 255 for rounding); with an orbit it checks that the views differ, more so for
cameras farther apart, and that pixels no Gaussian reaches hold exactly the background colour.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from gaussedit.cli.main import main
from gaussedit.io import load_scene, save_scene
from gaussedit.registry import Registry
from gaussedit.scene import Gaussians

BACKGROUND = (0.2, 0.4, 0.6)
BACKGROUND_U8 = (51, 102, 153)  # round(255 * c)


@pytest.fixture(scope="module")
def asymmetric_scene(tmp_path_factory):
    g = torch.Generator().manual_seed(4)
    centres = torch.tensor([[0.6, 0.0, 0.0], [0.0, 0.5, 0.2], [-0.4, -0.4, 0.3], [0.1, -0.2, 0.7]])
    colours = torch.tensor([[0.9, 0.1, 0.1], [0.1, 0.8, 0.2], [0.1, 0.2, 0.9], [1.0, 1.0, 1.0]])
    counts = [40, 25, 30, 10]
    means = torch.cat([c + 0.12 * torch.randn(k, 3, generator=g) for c, k in zip(centres, counts)])
    rgb = torch.cat([c.expand(k, 3) for c, k in zip(colours, counts)])
    scene = Gaussians.from_rgb(means, rgb, scales=0.06, opacities=0.9)
    path = tmp_path_factory.mktemp("render_views") / "asym.ply"
    save_scene(scene, path)
    assert load_scene(path).equal(scene)
    return scene, path


def _opencv_camera(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(4, 4) OpenCV camera-to-world matrix (x right, y down, z forward) at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=np.float64) for v in (eye, target, up))
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, down, forward], axis=1)
    c2w[:3, 3] = eye
    return c2w


def _read_png(path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.int16)


def _render_directly(scene: Gaussians, viewmat: np.ndarray, K: np.ndarray, width: int, height: int):
    renderer = Registry().create("renderer", "cpu")
    with torch.no_grad():
        img, alpha, _ = renderer.rasterize(
            scene.means, scene.quats, scene.scales, scene.opacities, scene.sh_coeffs,
            torch.tensor(viewmat, dtype=torch.float32)[None], torch.tensor(K, dtype=torch.float32)[None],
            width, height, sh_degree=0, backgrounds=torch.tensor([BACKGROUND]),
        )  # fmt: skip
    return img[0].clamp(0, 1).numpy() * 255.0, alpha[0, ..., 0].numpy()


def test_cameras_file_views_are_those_cameras(asymmetric_scene, tmp_path, capsys):
    scene, path = asymmetric_scene
    width, height, f = 48, 40, 44.0
    eyes = [(3.0, 0.0, 0.8), (2.6, 1.5, 0.8), (0.0, 3.0, 0.8), (-3.0, 0.3, -0.5)]
    c2w_cv = [_opencv_camera(e, (0.05, 0.0, 0.25)) for e in eyes]
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV <-> OpenGL camera axes
    frames = [{"file_path": f"r_{i}", "transform_matrix": (c @ flip).tolist()} for i, c in enumerate(c2w_cv)]
    cameras = tmp_path / "transforms.json"
    cameras.write_text(json.dumps({"fl_x": f, "w": width, "h": height, "frames": frames}))
    out = tmp_path / "views"
    code = main(["--quiet", "render", str(path), "--cameras", str(cameras), "--out", str(out),
                 "--background", ",".join(map(str, BACKGROUND))])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == [f"view_{i:03d}.png" for i in range(4)]
    K = np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    views = []
    for i, c2w in enumerate(c2w_cv):
        png = _read_png(out / f"view_{i:03d}.png")
        assert png.shape == (height, width, 3)
        expected, alpha = _render_directly(scene, np.linalg.inv(c2w), K, width, height)
        assert np.abs(png - expected).max() <= 0.5 + 1e-3, f"view {i} is not camera {i}'s image"
        empty = alpha == 0
        assert 0.2 < empty.mean() < 0.95  # the scene covers part of every view, and leaves background around it
        assert (png[empty] == BACKGROUND_U8).all()
        views.append(png)
    for i in range(4):
        for j in range(i + 1, 4):
            assert np.abs(views[i] - views[j]).mean() > 2.0, (i, j)  # every camera sees something else


def test_orbit_views_differ_as_their_cameras_do(asymmetric_scene, tmp_path, capsys):
    _, path = asymmetric_scene
    out = tmp_path / "orbit"
    code = main(["--quiet", "render", str(path), "--out", str(out), "--views", "8", "--size", "40", "--radius", "4",
                 "--elevation", "25", "--up", "+z", "--background", ",".join(map(str, BACKGROUND))])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    views = [_read_png(out / f"view_{i:03d}.png") for i in range(8)]

    def distance(i: int, j: int) -> float:
        return float(np.abs(views[i % 8] - views[j % 8]).mean())

    for i in range(8):
        for j in range(i + 1, 8):
            assert distance(i, j) > 1.0, (i, j)  # no two orbit views are the same picture
        # 45 degrees apart: more alike than 135 or 180 degrees apart
        assert distance(i, i + 1) < distance(i, i + 3) and distance(i, i + 1) < distance(i, i + 4), i
    for png in views:  # the scene sits in the middle: the image border is background only
        border = np.concatenate([png[:2].reshape(-1, 3), png[-2:].reshape(-1, 3), png[:, :2].reshape(-1, 3),
                                 png[:, -2:].reshape(-1, 3)])  # fmt: skip
        assert (border == BACKGROUND_U8).all()
        assert (png != BACKGROUND_U8).any(axis=-1).mean() > 0.05  # and the middle is not
