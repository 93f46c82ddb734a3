"""The editor's layers, without a browser (issue 26): each finished run adds its edit as a layer; the next run
edits the scene the shown layers give; hiding, moving, removing and saving layers; the later edits' Gaussians kept
bit for bit when an earlier one is hidden."""

from __future__ import annotations

import pytest
import torch

from gaussedit.errors import GaussEditError
from gaussedit.io import load_scene
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.layer import row_digests
from gaussedit.ui.roi_model import RoiModel
from gaussedit.ui.state import EditForm
from gaussedit.ui.worker import wait_until

GROUND_CORNER = "box:0.9,0.9,-0.2,2.1,2.1,0.2"  # a patch of the demo's ground, away from the cube


def finish(session, form: EditForm):
    session.run(form)
    run = session.current_run
    assert wait_until(lambda: run.state() in ("done", "failed"), 240), run.last_message()
    assert run.state() == "done", run.last_message()
    assert wait_until(lambda: session.poll().layers_changed or len(session.layers.layers) > 0, 30)
    return run


def test_runs_become_layers_and_hiding_one_keeps_the_others(session, tmp_path):
    from gaussedit.scene.roi import parse_roi

    assert session.layers.text().startswith("no layers yet")
    first = finish(session, EditForm("a red sphere", "mock", 4, 4))
    assert len(session.layers.layers) == 1 and session.layers.layers[0].name == "run-0001: a red sphere"
    edited_first = load_scene(first.run_dir / "edited.ply")
    assert scene_fingerprint(session.current) == scene_fingerprint(edited_first)
    assert session.result_label == "final (step 4)" and not session.showing_preview

    session.set_roi(RoiModel.from_roi(parse_roi(GROUND_CORNER)))
    job = session.job(EditForm("a blue cone", "mock", 4, 4))
    assert job.scene.parent == session.workspace / "layers"  # the next run edits the shown layers' scene
    assert scene_fingerprint(load_scene(job.scene)) == scene_fingerprint(session.current)
    second = finish(session, EditForm("a blue cone", "mock", 4, 4))
    assert [e.name for e in session.layers.layers] == ["run-0001: a red sphere", "run-0002: a blue cone"]
    assert scene_fingerprint(session.current) == scene_fingerprint(load_scene(second.run_dir / "edited.ply"))

    assert session.layer_action("toggle", 0) == "hid run-0001: a red sphere"
    assert session.result_label == "1 of 2 layers"
    current, layer_two = session.current, session.layers.layers[1].layer
    tail = current.subset(slice(len(current) - layer_two.added_count, None))
    assert torch.equal(row_digests(tail), row_digests(layer_two.added))  # the second edit, bit for bit
    base_rows = set(row_digests(session.scene).tolist()) - set(layer_two.removed_digests.tolist())
    assert base_rows <= set(row_digests(current).tolist())  # the cube is back as it was
    assert session.roi_info().total == len(current)

    assert session.layer_action("up", 1) == "moved run-0002: a blue cone to place 1"
    with pytest.raises(GaussEditError, match="already first"):
        session.layer_action("up", 0)
    assert session.layer_action("toggle", 1) == "showing run-0001: a red sphere"
    both = {scene_fingerprint(session.current)}
    assert session.layer_action("remove", 0).startswith("removed run-0002")
    assert scene_fingerprint(session.current) == scene_fingerprint(edited_first)  # only the first edit is left
    assert both and session.layers.labels() == ["1. run-0001: a red sphere"]

    assert session.layer_action("save", 0, name="workspace/first") == "saved run-0001: a red sphere as " \
                                                                       "workspace/first.safetensors"  # fmt: skip
    assert (session.workspace / "first.safetensors").read_bytes() == (first.run_dir / "layer.safetensors").read_bytes()
    with pytest.raises(GaussEditError, match="exists; tick Overwrite"):
        session.layer_action("save", 0, name="workspace/first.safetensors")
    with pytest.raises(GaussEditError, match="layer 5 does not exist"):
        session.layer_action("toggle", 4)


def test_layers_are_not_changed_while_a_run_goes_and_the_selection_follows_the_scene(session):
    from gaussedit.scene.roi import parse_roi

    finish(session, EditForm("a red sphere", "mock", 4, 4))
    inside = parse_roi(session.roi.spec()).contains(session.current.means)
    session.selecting.add_roi(inside, "box")
    assert session.selecting.info().count == int(inside.sum())
    session.run(EditForm("a red sphere", "mock", 100000, 50))
    try:
        with pytest.raises(GaussEditError, match="a run is still going"):
            session.layer_action("toggle", 0)
    finally:
        session.stop()
        assert wait_until(lambda: not session.current_run.running, 60)
    session.layer_action("toggle", 0)
    assert session.selecting.mask is None and session.selecting.scene is session.current  # cleared with the scene
