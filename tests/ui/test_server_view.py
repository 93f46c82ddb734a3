"""The server-rendered view (gaussedit/ui/server_view.py): browser cameras, the adaptive scale, the frames."""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gaussedit.scene.procedural import cube_on_ground
from gaussedit.ui.worker import wait_until

DEMO = cube_on_ground()

def test_a_browser_camera_becomes_the_same_opencv_camera_as_look_at():
    from gaussedit.cameras.camera import look_at
    from gaussedit.cameras.rotations import rotation_matrix_to_quaternion
    from gaussedit.ui.server_view import BrowserCamera, view_cameras

    eye = torch.tensor([[2.0, -3.0, 1.5]], dtype=torch.float64)
    viewmat = look_at(eye, torch.zeros(1, 3, dtype=torch.float64))[0]
    wxyz = rotation_matrix_to_quaternion(viewmat[:3, :3].T[None])[0]  # camera-to-world, as viser reports it
    camera = BrowserCamera(tuple(eye[0].tolist()), tuple(wxyz.tolist()), math.radians(50.0), 640, 360)
    cams = view_cameras(camera, scale=0.5)
    assert (cams.width, cams.height) == (320, 180)
    np.testing.assert_allclose(cams.viewmats[0].numpy(), viewmat.numpy(), atol=1e-6)
    focal = 90.0 / math.tan(math.radians(25.0))  # half of 180 px over tan(fov_y / 2)
    np.testing.assert_allclose(cams.Ks[0].numpy(), [[focal, 0, 160], [0, focal, 90], [0, 0, 1]], rtol=1e-6)


def test_the_render_scale_follows_the_frame_time():
    from gaussedit.ui.server_view import AdaptiveScale

    scale = AdaptiveScale(target_seconds=0.2, scale=0.5)
    assert scale.update(0.8, 0.5) == 0.25  # four times too slow: half the side (damped to at most ÷2)
    assert scale.update(0.2, 0.25) == 0.25  # on target: stays
    for _ in range(10):
        scale.update(0.01, scale.scale)  # far quicker: grows, by at most ×1.5 a frame, up to full size
    assert scale.scale == 1.0
    for _ in range(20):
        scale.update(100.0, scale.scale)
    assert scale.scale == scale.minimum


def test_a_moving_camera_is_rendered_smaller_and_a_still_one_at_full_size():
    import time as clock

    from gaussedit.registry import Registry
    from gaussedit.ui.server_view import AdaptiveScale, BrowserCamera, ServerRenderer

    renderer = ServerRenderer(Registry().create("renderer", "torch", {}), scale=AdaptiveScale(scale=0.5))
    camera = BrowserCamera((3.0, -3.0, 2.0), _look_at_origin_wxyz((3.0, -3.0, 2.0)), math.radians(50), 200, 120)
    moving = renderer.frame(DEMO.gaussians, camera, moving=True, camera_time=clock.monotonic())
    assert moving.shape == (60, 100, 3) and renderer.stats.scale == 0.5 and renderer.stats.frames == 1
    still = renderer.frame(DEMO.gaussians, camera, moving=False, camera_time=clock.monotonic())
    assert still.shape == (120, 200, 3) and renderer.stats.scale == 1.0 and renderer.stats.frames == 2


def test_the_server_view_renders_what_the_view_shows(tmp_path):
    """In process: switching View renders the scene at a browser's camera into that page's background, at the
    adaptive scale while the camera moves, then once more at full size; the splats are hidden meanwhile."""
    pytest.importorskip("viser")
    from gaussedit.ui.app import start
    from gaussedit.ui.server_view import VIEW_MODES, BrowserCamera
    from gaussedit.ui.state import UiConfig

    editor = start(UiConfig(workspace=tmp_path / "ws", port=0, view="rendered"))
    sent = []

    class FakeClient:  # the part of viser's ClientHandle the view uses
        client_id = 7
        scene = SimpleNamespace(set_background_image=lambda image, **kw: sent.append(image))

    try:
        assert editor.view.value == VIEW_MODES[1] and not editor._splats.visible
        editor.server.get_clients = lambda: {7: FakeClient()}
        camera = SimpleNamespace(position=(3.0, -3.0, 2.0), wxyz=_look_at_origin_wxyz((3.0, -3.0, 2.0)),
                                 fov=math.radians(50), image_width=200, image_height=120)  # fmt: skip
        editor._camera_moved(7, camera)
        def full() -> bool:  # the full-size frame sent and its line written (the line follows the image)
            shown = bool(sent) and sent[-1] is not None and sent[-1].shape == (120, 200, 3)
            return shown and editor.server_view_text.value.startswith("200x120 ")

        assert wait_until(full, 60), editor.server_view_text.value  # (reduced while it may move,) then full size
        assert sent[-1].dtype == np.uint8 and all(image.shape[1] <= 200 for image in sent)
        assert (sent[-1] < 200).any(axis=2).mean() > 0.05  # the scene is in it, not only the white background
        assert re.match(r"200x120 \(scale 1\.00\) in \d+ ms, \d+ ms after the camera moved; frame \d+$",
                        editor.server_view_text.value), editor.server_view_text.value  # fmt: skip
        editor.view.value = VIEW_MODES[0]
        assert wait_until(lambda: sent[-1] is None and editor._splats.visible, 10)  # back to the browser's splats
        assert BrowserCamera((0, 0, 0), (1, 0, 0, 0), 1.0, 2, 2).width == 2
    finally:
        editor.close()


def _look_at_origin_wxyz(eye):
    from gaussedit.cameras.camera import look_at
    from gaussedit.cameras.rotations import rotation_matrix_to_quaternion

    viewmat = look_at(torch.tensor([eye], dtype=torch.float64), torch.zeros(1, 3, dtype=torch.float64))[0]
    return tuple(rotation_matrix_to_quaternion(viewmat[:3, :3].T[None])[0].tolist())
