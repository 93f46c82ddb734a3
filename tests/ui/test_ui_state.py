"""The web editor without a browser: ROI count and spec string, splat conversion, path safety, run/stop/resume
orchestration with the mock pipeline, Save, and the ``gaussedit ui`` command (URL on stdout, missing viser)."""

from __future__ import annotations

import io
import math
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from gaussedit.scene.roi import OrientedBox, Sphere, format_roi_spec, parse_roi, split_scene
from gaussedit.errors import GaussEditError
from gaussedit.scene.procedural import cube_on_ground
from gaussedit.ui.paths import AllowedRoots, UnsafePathError
from gaussedit.ui.roi_model import RoiModel, euler_deg_to_wxyz, wireframe_segments, wxyz_to_euler_deg
from gaussedit.ui.splats import splat_arrays
from gaussedit.ui.state import EditForm
from gaussedit.ui.worker import EditJob, next_run_dir, wait_until
from ui_helpers import TINY

DEMO = cube_on_ground()


# ---------------------------------------------------------------------------------------------- ROI
def test_roi_count_and_spec_match_the_cli(session):
    info = session.roi_info()
    assert info.spec == DEMO.roi_spec
    assert (info.inside, info.total) == (DEMO.n_object, len(DEMO.gaussians))
    assert info.text == f"{DEMO.n_object} of {len(DEMO.gaussians)} Gaussians"
    assert info.inside == split_scene(DEMO.gaussians, parse_roi(info.spec)).n_inside

    moved = session.set_roi(replace(session.roi, center=(0.5, 0.0, 0.5625)))
    assert moved.spec == "box:-0.05,-0.55,0.025,1.05,0.55,1.1"
    assert 0 < moved.inside < DEMO.n_object
    assert moved.inside == split_scene(DEMO.gaussians, parse_roi(moved.spec)).n_inside
    assert session.roi_info() == moved


def test_rotated_box_is_an_obb_spec_and_sphere_a_sphere_spec(session):
    rotated = replace(session.roi, wxyz=euler_deg_to_wxyz(0.0, 0.0, 45.0))
    spec = rotated.spec()
    assert spec.startswith("obb:0,0,0.5625,0.55,0.55,0.5375,0.92388,0,0,0.382683")
    roi = parse_roi(spec)
    assert isinstance(roi, OrientedBox)
    assert rotated.count_inside(DEMO.gaussians.means) == int(roi.contains(DEMO.gaussians.means).sum())
    # 45° about z: the cube's corners stick out of the rotated box, so fewer than the whole cube is inside
    assert 0 < rotated.count_inside(DEMO.gaussians.means) < DEMO.n_object

    sphere = session.roi.with_shape("sphere")
    assert sphere.spec() == "sphere:0,0,0.5625,0.55"
    assert isinstance(sphere.to_roi(), Sphere)
    assert sphere.with_shape("box").half_extents == (0.55, 0.55, 0.55)
    assert RoiModel.from_roi(parse_roi(spec)).spec() == spec


def test_roi_model_round_trips_and_rejects_degenerate_boxes(session):
    for spec in ("box:-1,-1,0,1,1,2", "sphere:0,0,1,0.75", "obb:0,0,1,1,0.5,0.25,0.92388,0,0,0.382683"):
        assert RoiModel.from_roi(parse_roi(spec)).spec() == spec
    angles = (10.0, -20.0, 30.0)
    assert wxyz_to_euler_deg(euler_deg_to_wxyz(*angles)) == pytest.approx(angles, abs=1e-3)
    before = session.roi
    with pytest.raises(GaussEditError, match="no size"):
        session.set_roi(replace(before, half_extents=(0.0, 0.0, 0.0)))
    assert session.roi == before  # kept
    assert format_roi_spec(parse_roi("box:-0.30000000000000004,-0.0,0,1e-7,1,2")) == "box:-0.3,0,0,1e-07,1,2"
    assert wireframe_segments(before).shape == (12, 2, 3)
    assert wireframe_segments(before.with_shape("sphere"), 16).shape == (48, 2, 3)


def test_default_roi_sits_in_the_middle_of_a_scene():
    roi = RoiModel.around(DEMO.gaussians)
    assert roi.shape == "box" and roi.count_inside(DEMO.gaussians.means) > 0


# ---------------------------------------------------------------------------------------------- splats
def test_splat_arrays_follow_the_scene_conventions():
    from gaussedit.scene.gaussians import Gaussians

    angle = math.radians(90)
    quats = torch.tensor([[1.0, 0, 0, 0], [math.cos(angle / 2), 0, 0, math.sin(angle / 2)]]) * 2  # unnormalised
    g = Gaussians.from_rgb(
        torch.tensor([[0.0, 0, 0], [1, 2, 3]]), torch.tensor([[1.0, 0, 0], [0.2, 0.4, 0.6]]),
        scales=torch.tensor([[0.1, 0.2, 0.3], [0.1, 0.2, 0.3]]), opacities=torch.tensor([0.25, 0.75]), quats=quats,
    )  # fmt: skip
    a = splat_arrays(g)
    assert a.centers.dtype == np.float32 and a.opacities.shape == (2, 1) and len(a) == 2
    np.testing.assert_allclose(a.covariances[0], np.diag([0.01, 0.04, 0.09]), atol=1e-6)
    np.testing.assert_allclose(a.covariances[1], np.diag([0.04, 0.01, 0.09]), atol=1e-6)  # x and y swapped
    np.testing.assert_allclose(a.rgbs, [[1, 0, 0], [0.2, 0.4, 0.6]], atol=1e-5)
    np.testing.assert_allclose(a.opacities[:, 0], [0.25, 0.75], atol=1e-5)
    assert len(splat_arrays(g.subset(torch.zeros(2, dtype=torch.bool)))) == 0


# ---------------------------------------------------------------------------------------------- paths
@pytest.fixture
def roots(tmp_path):
    ws, data, outside = tmp_path / "ws", tmp_path / "data", tmp_path / "secret"
    for d in (ws / "sub", data, outside):
        d.mkdir(parents=True)
    (ws / "sub" / "a.toml").write_text("x")
    (data / "c.safetensors").write_text("x")
    (outside / "key.toml").write_text("x")
    (ws / "link.toml").symlink_to(outside / "key.toml")
    (ws / "linkdir").symlink_to(outside, target_is_directory=True)
    (ws / "inside-link.toml").symlink_to(ws / "sub" / "a.toml")
    return AllowedRoots([("workspace", ws, True), ("data", data, False), ("data", outside, True)])


def test_paths_resolve_only_inside_the_roots(roots, tmp_path):
    assert [r.label for r in roots.roots] == ["workspace", "data", "data-2"]
    assert roots.resolve("workspace/sub/a.toml") == (tmp_path / "ws" / "sub" / "a.toml").resolve()
    assert roots.resolve("workspace\\sub\\.\\a.toml") == roots.resolve("workspace/sub/a.toml")
    assert roots.resolve("workspace/inside-link.toml") == roots.resolve("workspace/sub/a.toml")
    refused = {
        "../secret/key.toml": "'..'",
        "workspace/../secret/key.toml": "'..'",
        "workspace/sub/%2e%2e": "does not exist",
        str(tmp_path / "secret" / "key.toml"): "absolute",
        "~/x.ply": "absolute",
        "C:/x.ply": "absolute",
        "nowhere/x.ply": "not an opened folder",
        "workspace/link.toml": "outside",
        "workspace/linkdir/key.toml": "outside",
        "": "no file name",
        "workspace/missing.ply": "does not exist",
    }
    for name, why in refused.items():
        with pytest.raises(UnsafePathError, match=re.escape(why)):
            roots.resolve(name)
    assert issubclass(UnsafePathError, GaussEditError)


def test_paths_for_writing(roots, tmp_path):
    assert roots.resolve("workspace/new.ply", must_exist=False, for_write=True) == (tmp_path / "ws/new.ply").resolve()
    for name, why in {"data/x.ply": "read-only", "workspace/nope/x.ply": "does not exist",
                      "workspace": "not a file name", "workspace/sub": "is a folder",
                      "workspace/linkdir/new.ply": "outside", "workspace/link.toml": "outside"}.items():  # fmt: skip
        with pytest.raises(UnsafePathError, match=why):
            roots.resolve(name, must_exist=False, for_write=True)


def test_paths_listing_and_names_never_leave_the_roots(roots, tmp_path):
    tomls = roots.list_files([".toml"])
    assert tomls == ["workspace/inside-link.toml", "workspace/sub/a.toml", "data-2/key.toml"]
    assert roots.list_files([".safetensors"]) == ["data/c.safetensors"]
    assert roots.name_of(tmp_path / "ws" / "sub" / "a.toml") == "workspace/sub/a.toml"
    assert roots.name_of(tmp_path / "ws") == "workspace"
    with pytest.raises(UnsafePathError):
        roots.name_of("/etc/passwd")
    with pytest.raises(GaussEditError, match="not a folder"):
        AllowedRoots([("x", tmp_path / "missing", True)])


def test_session_names_and_messages_hide_server_paths(session, tmp_path):
    assert session.scene_name == "workspace/demo-scene.ply"
    assert session.redact(f"error: {session.workspace}/runs/x") == "error: workspace/runs/x"
    assert session.pipelines()[:2] == ["mock", "mock-concept"]
    assert session.concept_files() == ["(none)"]
    with pytest.raises(UnsafePathError):
        session.job(EditForm("a red sphere", str(tmp_path / "x.toml"), 10, 5))
    with pytest.raises(UnsafePathError):
        session.job(EditForm("a red sphere", "mock", 10, 5, concept="../x.safetensors"))
    with pytest.raises(GaussEditError, match="prompt is empty"):
        session.job(EditForm("  ", "mock", 10, 5))
    session.set_roi(replace(session.roi, center=(10.0, 10.0, 10.0)))
    with pytest.raises(GaussEditError, match="holds none"):
        session.job(EditForm("a red sphere", "mock", 10, 5))


def test_job_arguments(tmp_path):
    job = EditJob(Path("/s.ply"), "mock", "box:0,0,0,1,1,1", "a red sphere", 30, preview_every=5, category="horse",
                  concept=Path("/c.safetensors"), seed=2, overrides=("edit.batch_size=2", "edit.checkpoint_every=7"))
    args = job.edit_args(Path("/runs/run-0001"))
    assert args[:12] == ["edit", "/s.ply", "--config", "mock", "--roi", "box:0,0,0,1,1,1", "--prompt", "a red sphere",
                         "--iterations", "30", "--out", "/runs/run-0001"]  # fmt: skip
    sets = [args[i + 1] for i, a in enumerate(args) if a == "--set"]
    assert sets == ["edit.batch_size=2", "edit.checkpoint_every=7", 'prompt.category="horse"',
                    'concept.path="/c.safetensors"', "edit.checkpoint_every=5"]  # the preview period wins
    assert args[args.index("--seed") + 1] == "2"
    with pytest.raises(GaussEditError):
        EditJob(Path("/s.ply"), "mock", "box:0,0,0,1,1,1", "x", 0)
    (tmp_path / "run-0001").mkdir()
    (tmp_path / "run-0002.log").write_text("")
    assert next_run_dir(tmp_path).name == "run-0003"


# ---------------------------------------------------------------------------------------------- save
def test_save_writes_any_supported_format_inside_the_roots(session, tmp_path):
    from gaussedit.io import SUPPORTED_WRITE, load_scene

    for fmt in SUPPORTED_WRITE:
        name = session.save(f"workspace/out-{fmt}", fmt)
        assert name == f"workspace/out-{fmt}.{fmt}"
        assert len(load_scene(session.workspace / f"out-{fmt}.{fmt}")) == len(DEMO.gaussians)
    with pytest.raises(GaussEditError, match="exists"):
        session.save("workspace/out-ply.ply", "ply")
    assert session.save("workspace/out-ply.ply", "ply", overwrite=True) == "workspace/out-ply.ply"
    for name, fmt, why in [("workspace/demo-scene.ply", "ply", "input scene"), ("../x.ply", "ply", "'..'"),
                           (str(tmp_path / "x.ply"), "ply", "absolute"), ("workspace/x.gif", "gif", "cannot write")]:
        with pytest.raises(GaussEditError, match=re.escape(why)):
            session.save(name, fmt, overwrite=True)
    assert not (tmp_path / "x.ply").exists()


# ---------------------------------------------------------------------------------------------- runs
def _poll_until(session, predicate, timeout=180.0):
    seen = []

    def check():
        r = session.poll()
        seen.append(r)
        return predicate(r)

    assert wait_until(check, timeout, 0.1), (seen[-1] if seen else None, session.current_run and
                                             session.current_run.last_message())  # fmt: skip
    return seen


@pytest.mark.slow
def test_run_previews_stop_keeps_the_checkpoint_resume_finishes(session):
    import json

    from gaussedit.io import load_scene

    assert session.poll().state == "idle"
    assert session.run(EditForm("a red sphere", "mock", 100000, 3)) == "workspace/runs/run-0001"
    with pytest.raises(GaussEditError, match="still going"):
        session.run(EditForm("a red sphere", "mock", 12, 4))
    seen = _poll_until(session, lambda r: r.preview is not None)  # the first checkpoint, shown as the preview
    starting = [r.status for r in seen if r.state == "running" and r.preview is None]
    assert starting and all(re.match(r"run-0001: starting \(\d+ s\): \S", st) for st in starting), starting
    assert any("initialization:" in st or "ROI box:" in st for st in starting), starting  # what the run logged
    assert re.fullmatch(r"step \d+ of 100000", seen[-1].preview_label) and seen[-1].state == "running"
    assert len(seen[-1].preview) == len(DEMO.gaussians)  # G_n then G_e (the FPS init keeps all 1536 here)

    session.stop()
    seen = _poll_until(session, lambda r: r.state == "stopped")
    run = session.current_run
    assert run.returncode == 130
    stopped = seen[-1].progress.step
    assert stopped >= 3 and "the checkpoint is kept" in seen[-1].status
    assert "--resume" in run.last_message()
    with pytest.raises(GaussEditError, match="no run is going"):
        session.stop()

    total = stopped + 4
    session.resume(total)
    seen = _poll_until(session, lambda r: r.state == "done" and r.progress.done and r.preview is None)
    labels = [r.preview_label for r in seen if r.preview is not None]
    assert labels[-1] == f"final (step {total})"
    fractions = [r.progress.fraction for r in seen]
    assert fractions == sorted(fractions) and fractions[-1] == 1.0
    assert seen[-1].status.startswith("run-0001: done") and str(session.workspace) not in seen[-1].status
    report = json.loads((run.run_dir / "report.json").read_text())
    assert report["iterations"]["resumed_from"] == stopped and report["iterations"]["total"] == total

    final = [r.preview for r in seen if r.preview is not None][-1]
    edited = load_scene(run.run_dir / "edited.ply")
    np.testing.assert_array_equal(final.centers, splat_arrays(edited).centers)
    assert session.save("workspace/result.ply", "ply") == "workspace/result.ply"
    assert load_scene(session.workspace / "result.ply").equal(edited)
    assert session.result_label == f"final (step {total})"
    with pytest.raises(GaussEditError, match=f"already finished its {total} iterations; raise Iterations"):
        session.resume(total)  # resuming a finished run used to say nothing


def test_a_failed_run_shows_its_one_line_error(session, tmp_path):
    bad = session.workspace / "bad.toml"
    bad.write_text("this is not = = toml")
    session.run(EditForm("a red sphere", "workspace/bad.toml", 5, 5))
    seen = _poll_until(session, lambda r: r.state == "failed", timeout=60)
    assert "error" in seen[-1].status and str(session.workspace) not in seen[-1].status
    with pytest.raises(GaussEditError, match="no checkpoint"):
        session.resume()


# ---------------------------------------------------------------------------------------------- command
def test_ui_without_viser_is_one_line_with_the_install_hint(monkeypatch, capsys):
    from gaussedit.cli.main import main

    monkeypatch.setitem(sys.modules, "viser", None)  # import viser -> ImportError
    assert main(["ui"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "pip install gaussedit[ui]" in lines[0] and lines[0].startswith("gaussedit ui: error:")


def test_ui_refuses_bad_flags_in_one_line(capsys, tmp_path):
    pytest.importorskip("viser")
    from gaussedit.cli.main import main

    assert main(["ui", "--iterations", "0", "--workspace", str(tmp_path)]) == 2
    assert main(["ui", str(tmp_path / "missing.ply"), "--port", "0", "--workspace", str(tmp_path)]) == 2
    assert main(["ui", "--roi", "box:1,2", "--port", "0", "--workspace", str(tmp_path)]) == 2
    assert main(["ui", "--port", "70000", "--workspace", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 4 and all(line.startswith("gaussedit ui: error:") for line in err)


@pytest.mark.parametrize("args, message", [
    (["--config", "nosuch"], "unknown pipeline 'nosuch'"),
    (["--config", "missing.toml"], "pipeline file 'missing.toml' does not exist"),
    (["--set", "edit.iteratons=3"], "edit.iteratons: unknown key; did you mean 'iterations'"),
])  # fmt: skip
def test_ui_refuses_a_bad_pipeline_before_serving(capsys, tmp_path, monkeypatch, args, message):
    """``gaussedit ui --config nosuch`` used to start and run mock: now one line, exit 2, nothing created."""
    pytest.importorskip("viser")
    from gaussedit.cli.main import main

    monkeypatch.chdir(tmp_path)
    assert main(["ui", *args, "--port", "0", "--workspace", str(tmp_path / "ws")]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1, captured
    assert captured.err.startswith("gaussedit ui: error:") and message in captured.err
    assert not (tmp_path / "ws").exists()


def test_ui_config_file_outside_the_opened_folders_is_opened_read_only(tmp_path):
    """``--config FILE``: the form starts on that file, named inside its folder, which is opened read-only."""
    from gaussedit.ui.state import UiConfig, UiSession

    folder = tmp_path / "my-pipelines"
    folder.mkdir()
    (folder / "short.toml").write_text('extends = "mock"\n[edit]\niterations = 3\n')
    s = UiSession.open(UiConfig(workspace=tmp_path / "ws", pipeline=str(folder / "short.toml")))
    try:
        assert s.config.pipeline == "my-pipelines/short.toml" and s.config.pipeline in s.pipelines()
        assert not s.roots.root("my-pipelines").writable
        job = s.job(EditForm("a red sphere", s.config.pipeline, 3, 3))
        assert Path(job.pipeline) == (folder / "short.toml").resolve()
    finally:
        s.close(timeout=30)


@pytest.mark.smoke
@pytest.mark.slow
def test_ui_prints_its_url_on_stdout_and_serves_the_page(tmp_path):
    pytest.importorskip("viser")
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONFAULTHANDLER": "1"}  # SIGABRT dumps every thread's stack
    proc = subprocess.Popen(
        [sys.executable, "-m", "gaussedit", "ui", "--port", "0", "--workspace", str(tmp_path / "ws")],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        url = proc.stdout.readline().strip()
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+", url), (url, proc.poll())
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(url, timeout=5) as response:
                    assert response.status == 200 and b"<html" in response.read().lower()
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.2)
        proc.send_signal(2)  # Ctrl-C
        try:
            out, err = proc.communicate(timeout=120)  # generous: a loaded CI machine, not a speed check
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # faulthandler: where every thread is stuck
            _, err = proc.communicate(timeout=30)
            pytest.fail(f"gaussedit ui did not stop within 120 s of a Ctrl-C; its threads:\n{err[-6000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert out == ""  # nothing after the URL: viser's banner and messages went to stderr


def test_a_ctrl_c_right_after_the_url_is_a_clean_stop(monkeypatch):
    """The page is served once the URL is out, so a Ctrl-C may come at once: exit 0 and the editor closed."""
    from gaussedit.ui import app

    class FakeEditor:
        url, closed = "http://127.0.0.1:1", False

        def close(self):
            self.closed = True

    class CtrlCAfterTheUrl(io.StringIO):
        def flush(self):  # the URL has been written: the user presses Ctrl-C now
            raise KeyboardInterrupt

    editor, stream = FakeEditor(), CtrlCAfterTheUrl()
    monkeypatch.setattr(app, "start", lambda config: editor)
    assert app.serve(SimpleNamespace(host="127.0.0.1"), out=stream) == 0
    assert editor.closed and stream.getvalue() == "http://127.0.0.1:1\n"


def test_the_page_wiring_without_a_browser(tmp_path):
    """The viser app in process: fields drive the ROI (count, spec, gizmo), typed key by key; refusals show under
    the fields and buttons; Save reports under its button."""
    pytest.importorskip("viser")
    from gaussedit.ui.app import FIELD_SETTLE_SECONDS, POLL_SECONDS, start
    from gaussedit.ui.state import UiConfig

    def typed(field, text):  # as a person types: the page sends every prefix; the editor reads it once still
        for i in range(1, len(text) + 1):
            field.value = text[:i]
        time.sleep(FIELD_SETTLE_SECONDS + 3 * POLL_SECONDS)

    editor = start(UiConfig(workspace=tmp_path / "ws", port=0))
    try:
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+", editor.url)
        assert wait_until(lambda: editor.inside.value == "1536 of 4036 Gaussians", 10)
        assert [f.value for f in (*editor.center, *editor.size)] == ["0", "0", "0.5625", "0.55", "0.55", "0.5375"]
        typed(editor.center[0], "0.5")  # the field's callback moves the ROI
        assert wait_until(lambda: editor.spec.value == "box:-0.05,-0.55,0.025,1.05,0.55,1.1", 10), editor.spec.value
        assert editor.inside.value != "1536 of 4036 Gaussians" and editor.center[0].value == "0.5"
        np.testing.assert_allclose(editor._roi_node.position, (0.5, 0.0, 0.5625))
        typed(editor.center[1], "-0.25")  # "-" on the way is refused for a moment, then -0.25 arrives
        assert wait_until(lambda: editor.spec.value == "box:-0.05,-0.8,0.025,1.05,0.3,1.1", 10), editor.spec.value
        assert editor.roi_message.content == "" and editor.center[1].value == "-0.25"
        typed(editor.size[0], "-1")  # refused, with the reason under the fields; the ROI stays
        assert editor.roi_message.content.startswith("**error:** Half size X: -1 is at or below 0")
        assert editor.session.roi.half_extents[0] == 0.55
        typed(editor.size[0], "0.55")
        assert editor.roi_message.content == ""
        typed(editor.angles[2], "500")  # refused as a whole: not read as "5", then "50" on the way
        assert "Rotate Z (deg): 500 is above 180; type a number from -180 to 180" in editor.roi_message.content
        assert editor.session.roi.wxyz == (1.0, 0.0, 0.0, 0.0)
        typed(editor.angles[2], "30")
        assert wait_until(lambda: editor.spec.value.startswith("obb:0.5,-0.25,0.5625,"), 10), editor.spec.value
        editor.shape.value = "sphere"
        assert wait_until(lambda: editor.spec.value == "sphere:0.5,-0.25,0.5625,0.55", 10), editor.spec.value
        assert editor.radius.visible and not editor.size[0].visible and editor.radius.value == "0.55"
        typed(editor.iterations, "12.5")
        editor.run_button.value = True  # press Run: refused under the button, no run started
        assert editor.run_message.content.startswith("**error:** Iterations: '12.5' is not a whole number")
        assert editor.session.current_run is None
        editor.save_name.value = "workspace/copy"
        editor.save_button.value = True  # press Save (viser runs a button's callbacks on every assignment)
        assert editor.save_message.content == "saved workspace/copy.ply (input scene)"
        editor.save_name.value = "../copy.ply"
        editor.save_button.value = True
        assert editor.save_message.content.startswith("**error:** ") and "'..'" in editor.save_message.content
        assert editor.status.value.startswith("ready")
    finally:
        editor.close()
    assert (tmp_path / "ws" / "copy.ply").is_file()


def test_a_failed_run_is_notified_once(tmp_path):
    pytest.importorskip("viser")
    from gaussedit.ui.app import start
    from gaussedit.ui.state import UiConfig

    editor = start(UiConfig(workspace=tmp_path / "ws", port=0, overrides=TINY))
    notes = []
    editor._notify = lambda title, body: notes.append((title, body))
    try:
        (tmp_path / "ws" / "bad.toml").write_text("this is not = = toml")
        editor.rescan_button.value = True
        editor.pipeline.value = "workspace/bad.toml"
        editor.iterations.value = "3"
        editor.run_button.value = True
        assert wait_until(lambda: notes, 90), editor.status.value
        time.sleep(1.0)  # later polls see the same failed state: no second notification
        assert len(notes) == 1 and notes[0][0] == "Run failed" and "failed" in notes[0][1]
        assert str(tmp_path) not in notes[0][1]  # the folder's label, not its server path
    finally:
        editor.close()
