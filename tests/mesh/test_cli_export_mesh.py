"""`gaussedit export-mesh`: a .glb from the procedural cube scene, and one-line exit-2 errors that write nothing."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import trimesh

from gaussedit.cli.main import main
from gaussedit.io import save_scene
from gaussedit.scene.procedural import DEFAULT_CUBE_RGB, cube_on_ground


@pytest.fixture(scope="module")
def cube_scene(tmp_path_factory) -> tuple[Path, str]:
    scene = cube_on_ground(face_resolution=12, ground_extent=1.5, ground_spacing=0.15)
    path = tmp_path_factory.mktemp("scene") / "cube.ply"
    save_scene(scene.gaussians, path)
    return path, scene.roi_spec


def run(capsys, *args: str) -> tuple[int, str]:
    code = main(["-q", *args])
    _, err = capsys.readouterr()
    return code, err


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_export_mesh_writes_the_cube_as_glb(cube_scene, tmp_path, capsys):
    scene, roi = cube_scene
    before = sha(scene)
    out = tmp_path / "cube.glb"
    code, err = run(capsys, "export-mesh", str(scene), "--roi", roi, str(out), "--resolution", "48", "--faces", "800")
    assert code == 0, err
    mesh = trimesh.load(out, force="mesh")
    assert mesh.is_watertight and mesh.volume > 0 and len(mesh.faces) <= 880
    # The unit cube stands 0.05 above the ground: the mesh hugs it (no ground Gaussian inside the ROI).
    np.testing.assert_allclose(mesh.bounds, [[-0.5, -0.5, 0.05], [0.5, 0.5, 1.05]], atol=0.06)
    colour = mesh.visual.vertex_colors[:, :3].mean(0) / 255.0
    np.testing.assert_allclose(colour, DEFAULT_CUBE_RGB, atol=0.02)
    assert sha(scene) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cube.glb"]


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--roi", "box:1,2,3"], "ROI"),  # malformed spec
        (["--roi", "box:10,10,10,11,11,11"], "contains none"),  # empty ROI
        (["--level", "1000"], "no surface"),
        (["--min-opacity", "0.99"], "--min-opacity"),
        (["--resolution", "2"], "resolution"),
    ],
)
def test_export_mesh_errors_are_one_line_and_write_nothing(cube_scene, tmp_path, capsys, args, needle):
    scene, roi = cube_scene
    before = sha(scene)
    argv = ["export-mesh", str(scene), str(tmp_path / "out.glb"), "--roi", roi, "--resolution", "24", *args]
    code, err = run(capsys, *argv)
    assert code == 2
    assert needle in err and err.count("\n") == 1 and err.startswith("gaussedit export-mesh: error:")
    assert list(tmp_path.iterdir()) == []
    assert sha(scene) == before


def test_export_mesh_refuses_existing_output_and_bad_suffix(cube_scene, tmp_path, capsys):
    scene, roi = cube_scene
    out = tmp_path / "out.ply"
    out.write_bytes(b"keep me")
    code, err = run(capsys, "export-mesh", str(scene), "--roi", roi, str(out), "--resolution", "24")
    assert code == 2 and "--force" in err and err.count("\n") == 1
    assert out.read_bytes() == b"keep me"
    code, err = run(capsys, "export-mesh", str(scene), "--roi", roi, str(tmp_path / "out.stl"))
    assert code == 2 and ".glb" in err and err.count("\n") == 1
    code, err = run(capsys, "export-mesh", str(scene), "--roi", roi, str(scene.with_suffix(".obj")) + "/x.obj")
    assert code == 2 and err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.ply"]
    code, err = run(capsys, "export-mesh", str(scene), "--roi", roi, str(out), "--resolution", "24", "--force")
    assert code == 0, err
    mesh = trimesh.load(out, force="mesh")
    assert mesh.is_watertight and len(mesh.visual.vertex_colors) == len(mesh.vertices)
