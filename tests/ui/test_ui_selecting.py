"""Selecting by clicking in the editor, without a browser (issue 25): a click on a browser camera's view selects
the demo's cube; add and remove, the ROI box combined, undo and clear; the highlight; saving; a run on the
selection leaving every other Gaussian bit-identical."""

from __future__ import annotations

import math

import pytest
import torch

from gaussedit.cameras.camera import look_at
from gaussedit.cameras.rotations import rotation_matrix_to_quaternion
from gaussedit.errors import GaussEditError
from gaussedit.scene.roi import parse_roi
from gaussedit.scene.selection import Selection
from gaussedit.ui.selecting import HIGHLIGHT_RGB
from gaussedit.ui.server_view import BrowserCamera, view_cameras
from gaussedit.ui.state import REGION_SELECTION, EditForm
from gaussedit.ui.worker import wait_until


def browser_camera(eye=(3.0, -3.0, 2.2), target=(0.0, 0.0, 0.3), width=320, height=200) -> BrowserCamera:
    """A browser's camera looking from ``eye`` at ``target`` (camera-to-world wxyz, OpenCV axes, as viser
    reports it)."""
    viewmat = look_at(torch.tensor([eye], dtype=torch.float64), torch.tensor([target], dtype=torch.float64))[0]
    wxyz = rotation_matrix_to_quaternion(viewmat[:3, :3].T[None])[0]
    return BrowserCamera(eye, tuple(wxyz.tolist()), math.radians(45.0), width, height)


def cube_rows(session) -> torch.Tensor:
    from gaussedit.scene.procedural import cube_on_ground

    return parse_roi(cube_on_ground().roi_spec).contains(session.scene.means)


def screen_pos_of(camera: BrowserCamera, point) -> tuple[float, float]:
    """Where ``point`` (3,) is on the camera's screen, in viser's [0, 1] coordinates."""
    cams = view_cameras(camera)
    p = cams.viewmats[0].double() @ torch.tensor([*point, 1.0], dtype=torch.float64)
    uvw = cams.Ks[0].double() @ p[:3]
    return float(uvw[0] / uvw[2]) / cams.width, float(uvw[1] / uvw[2]) / cams.height


def iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum()) / float((a | b).sum())


def test_a_click_on_the_cube_selects_it_and_undo_takes_it_back(session):
    tool = session.selecting
    cube = cube_rows(session)
    camera = browser_camera()
    center = session.scene.means[cube].mean(0).tolist()
    info = tool.click(camera, screen_pos_of(camera, center))
    assert iou(tool.mask, cube) >= 0.95, iou(tool.mask, cube)
    assert info.steps == 1 and info.count == int(tool.mask.sum()) and info.total == len(session.scene)
    assert f"{info.count} of {info.total} Gaussians" in info.text
    removed = tool.click(camera, screen_pos_of(camera, center), remove=True)
    assert removed.count == 0 and removed.steps == 2
    assert tool.undo().count == info.count
    assert tool.undo().steps == 0 and tool.mask is None
    with pytest.raises(GaussEditError, match="nothing to undo"):
        tool.undo()


def test_a_click_on_the_background_or_outside_is_one_line(session):
    tool = session.selecting
    with pytest.raises(GaussEditError, match="selects nothing"):
        tool.click(browser_camera(), (0.02, 0.02))  # the sky above the ground
    with pytest.raises(GaussEditError, match="outside the view"):
        tool.click(browser_camera(), (1.2, 0.5))
    assert tool.info().steps == 0  # a refused click is not a step


def test_the_roi_box_is_added_or_intersected_and_clear_is_a_step(session):
    tool = session.selecting
    inside = parse_roi(session.roi.spec()).contains(session.scene.means)
    with pytest.raises(GaussEditError, match="nothing is selected yet"):
        tool.intersect_roi(inside, "box")
    assert tool.add_roi(inside, "box").count == int(inside.sum())
    lower = session.scene.means[:, 2] < 0.5
    assert tool.intersect_roi(lower, "low").count == int((inside & lower).sum())
    assert tool.clear().count == 0 and tool.info().steps == 3
    with pytest.raises(GaussEditError, match="the selection is empty"):
        tool.selection()
    assert tool.undo().count == int((inside & lower).sum())


def test_the_selection_is_highlighted_only_while_the_input_is_shown(session):
    from gaussedit.scene.gaussians import sh_dc_to_rgb

    assert session.shown_scene is session.scene  # nothing selected: the scene as it is
    inside = parse_roi(session.roi.spec()).contains(session.scene.means)
    session.selecting.add_roi(inside, "box")
    shown = sh_dc_to_rgb(session.shown_scene.sh_dc)
    original = sh_dc_to_rgb(session.scene.sh_dc).clamp(0, 1)
    assert torch.allclose(shown[~inside], original[~inside], atol=1e-6)
    orange = torch.tensor(HIGHLIGHT_RGB)
    assert bool(((shown[inside] - orange).norm(dim=-1) < (original[inside] - orange).norm(dim=-1)).all())
    assert torch.equal(session.result.sh_dc, session.scene.sh_dc)  # Save writes the scene untinted


def test_save_selection_writes_a_selection_file_of_the_scene(session, tmp_path):
    with pytest.raises(GaussEditError, match="the selection is empty"):
        session.save_selection("workspace/sel.safetensors")
    inside = parse_roi(session.roi.spec()).contains(session.scene.means)
    session.selecting.add_roi(inside, "box")
    assert session.save_selection("workspace/sel") == f"saved workspace/sel.safetensors ({int(inside.sum())} of " \
                                                      f"{len(session.scene)} Gaussians)"  # fmt: skip
    loaded = Selection.load(session.workspace / "sel.safetensors")
    assert torch.equal(loaded.mask, inside) and "gaussedit ui (region-grow)" in loaded.description
    with pytest.raises(GaussEditError, match="exists; tick Overwrite"):
        session.save_selection("workspace/sel.safetensors")
    with pytest.raises(GaussEditError, match=r"\.safetensors"):
        session.save_selection("workspace/sel.ply")
    with pytest.raises(GaussEditError):
        session.save_selection("../outside.safetensors")


def test_a_run_on_the_selection_edits_only_the_selected_gaussians(session):
    from gaussedit.io import load_scene

    cube = cube_rows(session)
    top = cube & (session.scene.means[:, 2] > 0.6)  # part of the cube: a selection no box of the ROI panel makes
    session.selecting.add_roi(top, "top")
    with pytest.raises(GaussEditError, match="edit region"):
        session.job(EditForm("a red sphere", "mock", 4, 4, region="elsewhere"))
    job = session.job(EditForm("a red sphere", "mock", 4, 4, region=REGION_SELECTION))
    assert job.roi.startswith("select:") and job.roi.endswith(".safetensors")
    name = session.run(EditForm("a red sphere", "mock", 4, 4, region=REGION_SELECTION))
    run = session.current_run
    assert wait_until(lambda: run.state() in ("done", "failed"), 240), run.last_message()
    assert run.state() == "done", run.last_message()
    edited = load_scene(run.run_dir / "edited.ply")
    untouched = ~top
    n_out = int(untouched.sum())
    assert name == "workspace/runs/run-0001"
    for field in ("means", "log_scales", "quats", "opacity_logits", "sh_dc"):  # G_n first, bit for bit
        assert torch.equal(getattr(edited, field)[:n_out], getattr(session.scene, field)[untouched]), field


def test_an_unknown_segmenter_is_one_line_before_anything_else(tmp_path, capsys):
    pytest.importorskip("viser", reason="viser is not installed (pip install gaussedit[ui])")
    from gaussedit.cli.main import main

    assert main(["ui", "--segmenter", "no-such-segmenter", "--workspace", str(tmp_path / "ws")]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "no-such-segmenter" in err[0] and captured.out == "", (err, captured.out)
