"""3DGS training-output folders as SCENE (gaussedit.io.training_output, gaussedit.io.scene_source) and in every
command that takes a scene."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from gaussedit.cameras import orbit_views
from gaussedit.cli.main import main
from gaussedit.io import detect_format, load_scene, save_scene
from gaussedit.io.scene_source import detect_scene_up, resolve_scene_source
from gaussedit.io.training_output import find_training_output, training_output_of_file
from gaussedit.scene.procedural import cube_on_ground

ROI = "box:-0.55,-0.55,0.025,0.55,0.55,1.1"
CAMERA_UP = "+x"  # not the scene's own (+z): where the cameras win, the up axis says so


def inria_cameras(cams) -> list[dict]:
    """camera_to_JSON's layout: camera-to-world rotation, camera centre, focal lengths in pixels."""
    c2w = torch.linalg.inv(cams.viewmats.double())
    return [{"id": i, "img_name": f"{i:05d}", "width": cams.width, "height": cams.height,
             "position": c2w[i, :3, 3].tolist(), "rotation": c2w[i, :3, :3].tolist(),
             "fx": float(cams.Ks[i, 0, 0]), "fy": float(cams.Ks[i, 1, 1])} for i in range(len(cams))]  # fmt: skip


def make_training_output(root: Path, *, cameras: bool = True, cfg_args: str | None = None) -> dict:
    """A fake trainer folder: iterations 500, 7000 and 30000 (different scenes; 30000 must win over 7000 although
    it sorts first as text), a stray folder and an iteration without a ply."""
    base = cube_on_ground(face_resolution=4, ground_spacing=0.25)
    scenes = {}
    for n, count in ((500, 100), (7000, 200), (30000, len(base.gaussians))):
        folder = root / "point_cloud" / f"iteration_{n}"
        folder.mkdir(parents=True)
        scenes[n] = base.gaussians.subset(torch.arange(count))
        save_scene(scenes[n], folder / "point_cloud.ply")
    (root / "point_cloud" / "iteration_40000").mkdir()  # no point_cloud.ply: not an iteration
    (root / "point_cloud" / "iteration_x").mkdir()
    save_scene(scenes[500], root / "input.ply")
    cams = orbit_views(6, center=[0.0, 0.0, 0.5], radius=4.0, elevation_deg=20.0, fov_deg=60.0, width=48,
                       height=36, up_axis=CAMERA_UP)  # fmt: skip
    if cameras:
        (root / "cameras.json").write_text(json.dumps(inria_cameras(cams)))
    if cfg_args is not None:
        (root / "cfg_args").write_text(cfg_args)
    return {"scenes": scenes, "cameras": cams, "roi": base.roi_spec}


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_highest_iteration_numerically(tmp_path):
    made = make_training_output(tmp_path / "run", cfg_args="Namespace(sh_degree=0, source_path='/data/x y', "
                                "white_background=True, eval=False)")  # fmt: skip
    out = find_training_output(tmp_path / "run")
    assert out.iteration == 30000 and out.iterations == (500, 7000, 30000)
    assert out.scene_file == tmp_path / "run/point_cloud/iteration_30000/point_cloud.ply"
    assert out.cameras_file == tmp_path / "run/cameras.json"
    assert out.source_path == Path("/data/x y") and out.white_background is True
    assert detect_format(tmp_path / "run") == "ply"
    assert load_scene(tmp_path / "run").equal(made["scenes"][30000])
    inner = training_output_of_file(tmp_path / "run/point_cloud/iteration_7000/point_cloud.ply")
    assert inner.iteration == 7000 and inner.cameras_file == out.cameras_file
    assert training_output_of_file(tmp_path / "run/input.ply") is None


def test_the_cameras_give_the_up_axis(tmp_path):
    make_training_output(tmp_path / "run")
    source = resolve_scene_source(tmp_path / "run")
    assert source.cameras == tmp_path / "run/cameras.json" and source.training.iteration == 30000
    up = detect_scene_up(source, load_scene(source.file))
    assert (up.axis, up.source) == (CAMERA_UP, "cameras") and up.confidence > 0.9
    assert "cameras.json" in up.detail
    # a file inside the folder has the same cameras; a copy elsewhere has none: the scene's own estimate (+z)
    inner = resolve_scene_source(tmp_path / "run/point_cloud/iteration_7000/point_cloud.ply")
    assert inner.cameras == source.cameras
    alone = tmp_path / "alone.ply"
    alone.write_bytes(source.file.read_bytes())
    up = detect_scene_up(alone, load_scene(alone))
    assert (up.axis, up.source) == ("+z", "scene")
    assert detect_scene_up(source, None, override="-y").source == "user"


def test_cfg_args_source_path_cameras_when_there_is_no_cameras_json(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "transforms.json").write_text(json.dumps({
        "camera_angle_x": 0.8, "w": 16, "h": 16,
        "frames": [{"transform_matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 3], [0, 0, 0, 1]]}],
    }))  # fmt: skip
    make_training_output(tmp_path / "run", cameras=False, cfg_args=f"Namespace(source_path={str(data)!r})")
    source = resolve_scene_source(tmp_path / "run")
    assert source.cameras == data
    up = detect_scene_up(source, None)
    assert (up.axis, up.source) == ("+y", "cameras")  # an OpenGL camera with identity pose: image up is world +y


def test_info_convert_render_and_export_mesh_take_the_folder(tmp_path, capsys):
    made = make_training_output(tmp_path / "run")
    folder = str(tmp_path / "run")
    code, out, err = run(capsys, "info", folder, "--json")
    assert code == 0, err
    info = json.loads(out)
    assert info["count"] == len(made["scenes"][30000])
    assert info["training_output"]["iteration"] == 30000
    assert info["up_axis"]["axis"] == CAMERA_UP and info["up_axis"]["source"] == "cameras"
    assert info["cameras"].endswith("cameras.json")
    code, out, err = run(capsys, "info", folder)
    assert code == 0 and "up axis" in out and "iteration 30000" in out
    code, _, err = run(capsys, "convert", folder, str(tmp_path / "out.splat"))
    assert code == 0, err
    assert len(load_scene(tmp_path / "out.splat")) == len(made["scenes"][30000])
    code, _, err = run(capsys, "render", folder, "--cameras", folder, "--out", str(tmp_path / "views"))
    assert code == 0, err
    assert len(list((tmp_path / "views").glob("view_*.png"))) == 6  # cameras.json's six views
    code, _, err = run(capsys, "export-mesh", folder, str(tmp_path / "m.ply"), "--roi", ROI, "--resolution", "12")
    assert code == 0, err
    assert (tmp_path / "m.ply").is_file()
    code, _, err = run(capsys, "eval", folder, folder, "--prompt-original", "a cube", "--prompt-edit", "a cube",
                       "--views", "1", "--size", "16", "--out", str(tmp_path / "eval"))  # fmt: skip
    assert code == 0, err
    assert json.loads((tmp_path / "eval/eval.json").read_text())["original"]["gaussians"] == info["count"]


@pytest.mark.parametrize(
    "layout, message",
    [("empty", "is a folder but not a 3DGS training output"),
     ("no-iteration", "point_cloud/ holds no iteration_N/point_cloud.ply")],
)  # fmt: skip
@pytest.mark.parametrize("command", ["info", "render", "convert", "edit", "export-mesh", "eval"])
def test_a_folder_that_is_not_a_training_output(tmp_path, capsys, layout, message, command):
    folder = tmp_path / "work" / "notrun"
    folder.mkdir(parents=True)
    if layout == "no-iteration":
        (folder / "point_cloud" / "iteration_10").mkdir(parents=True)
    argv = {
        "info": ["info", str(folder)],
        "render": ["render", str(folder), "--out", str(tmp_path / "work/views")],
        "convert": ["convert", str(folder), str(tmp_path / "work/o.ply")],
        "edit": ["edit", str(folder), "--config", "mock", "--roi", ROI, "--prompt", "a ball", "--out",
                 str(tmp_path / "work/run")],
        "export-mesh": ["export-mesh", str(folder), str(tmp_path / "work/m.glb"), "--roi", ROI],
        "eval": ["eval", str(folder), str(folder), "--prompt-original", "a", "--prompt-edit", "b", "--out",
                 str(tmp_path / "work/eval")],
    }[command]  # fmt: skip
    before = snapshot(tmp_path / "work")
    code, _, err = run(capsys, *argv)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"gaussedit {command}: error: ") and message in lines[0]
    assert "expected a scene file, a 3DGS training-output folder" in lines[0]
    assert snapshot(tmp_path / "work") == before
    assert sorted(p.name for p in (tmp_path / "work").iterdir()) == ["notrun"]


def test_edit_a_training_output_previews_from_its_cameras(tmp_path, capsys):
    made = make_training_output(tmp_path / "run")
    out = tmp_path / "edit"
    code, _, err = run(
        capsys, "-q", "edit", str(tmp_path / "run"), "--config", "mock", "--roi", made["roi"], "--prompt", "a ball",
        "--iterations", "2", "--out", str(out), "--set", "edit.resolution=[16, 16]", "--set", "view_sampler.width=16",
        "--set", "view_sampler.height=16", "--set", "guidance.model_params.resolution=[16, 16]",
        "--set", "guidance.model_params.num_points=256", "--set", "init.num_points=200", "--set", "edit.batch_size=1",
        "--set", "edit.preview.views=3", "--set", "edit.preview.width=32", "--set", "edit.preview.turntable=false",
    )  # fmt: skip
    assert code == 0, err
    report = json.loads((out / "report.json").read_text())
    assert report["up_axis"]["axis"] == CAMERA_UP and report["up_axis"]["source"] == "cameras"
    assert report["up_axis"]["preview_cameras"].endswith("cameras.json")
    assert report["config"]["view_sampler"]["params"]["up_axis"] == CAMERA_UP
    assert report["scene"]["path"].endswith("iteration_30000/point_cloud.ply")  # what --resume reloads
    assert "turntable" not in report["outputs"] and not (out / "turntable.mp4").exists()
    from PIL import Image

    with Image.open(out / "before.png") as im:  # 3 of the 48x36 cameras at width 32: 32x24 each, 2 px padding
        assert im.size == (3 * 32 + 2 * 2, 24)


def test_a_broken_cameras_json_is_skipped_with_a_warning(tmp_path, capsys):
    make_training_output(tmp_path / "run")
    (tmp_path / "run/cameras.json").write_text("[{")
    up = detect_scene_up(tmp_path / "run", load_scene(tmp_path / "run"))
    assert (up.axis, up.source) == ("+z", "scene")
    code, out, err = run(capsys, "info", str(tmp_path / "run"), "--json")
    assert code == 0 and json.loads(out)["up_axis"]["source"] == "scene"
    assert "ignoring the cameras that came with the scene" in " ".join(err.split())
