"""``gaussedit select --click/--box/--masks`` (issue 25): clicks on the views ``gaussedit render`` writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from gaussedit.cli.main import main
from gaussedit.io import save_scene
from gaussedit.scene.procedural import cube_on_ground
from gaussedit.scene.roi import parse_roi
from gaussedit.scene.selection import Selection

DEMO = cube_on_ground(face_resolution=6, ground_spacing=0.25)
ORBIT = ["--views", "4", "--size", "128"]


@pytest.fixture
def scene_file(tmp_path):
    path = tmp_path / "scene.ply"
    save_scene(DEMO.gaussians, path)
    return path


def cube_pixel(tmp_path, scene_file) -> tuple[int, int]:
    """A pixel on the cube in view_000.png as ``gaussedit render`` writes it with the same flags."""
    assert main(["render", str(scene_file), "--out", str(tmp_path / "views"), *ORBIT]) == 0
    image = torch.from_numpy(np.array(Image.open(tmp_path / "views" / "view_000.png").convert("RGB"))).float() / 255
    saturated = image.max(dim=-1).values - image.min(dim=-1).values > 0.3  # the cube: the one coloured thing
    ys, xs = torch.nonzero(saturated, as_tuple=True)
    assert len(ys) > 20
    return int(xs.float().median()), int(ys.float().median())


def test_a_click_on_a_rendered_view_selects_the_cube(tmp_path, scene_file, capsys):
    x, y = cube_pixel(tmp_path, scene_file)
    capsys.readouterr()
    out = tmp_path / "sel.safetensors"
    assert main(["select", str(scene_file), "--click", f"{x},{y}", *ORBIT, "--out", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    selection = Selection.load(out)
    inside = parse_roi(DEMO.roi_spec).contains(DEMO.gaussians.means)  # the cube's Gaussians
    assert line == f"selected {selection.count} of {len(DEMO.gaussians)} Gaussians: {out}"
    iou = float((selection.mask & inside).sum()) / float((selection.mask | inside).sum())
    assert iou >= 0.95, iou
    preview = Image.open(out.with_suffix(".png"))
    assert preview.size == (128, 128)  # the clicked view, the click marked
    assert "on view 0 (region-grow)" in selection.description


def test_masks_made_elsewhere_select_what_they_cover(tmp_path, scene_file):
    x, y = cube_pixel(tmp_path, scene_file)
    out = tmp_path / "sel.safetensors"
    assert main(["select", str(scene_file), "--click", f"{x},{y}", *ORBIT, "--out", str(out), "--preview",
                 "none"]) == 0  # fmt: skip
    from gaussedit.cameras import orbit_views  # the masks: the cube rendered white on black, per view
    from gaussedit.io.images import save_png
    from gaussedit.registry import Registry
    from gaussedit.render import render_gaussians
    from gaussedit.scene.gaussians import Gaussians, rgb_to_sh_dc
    from gaussedit.scene.stats import robust_bounds

    g = DEMO.gaussians
    rows = parse_roi(DEMO.roi_spec).contains(g.means)
    white = Gaussians(g.means, g.log_scales, g.quats, g.opacity_logits,
                      rgb_to_sh_dc(rows[:, None].float().expand(-1, 3)), g.sh_rest[:, :0])  # fmt: skip
    center, extent = robust_bounds(g)
    cams = orbit_views(4, center=center, radius=float(extent.norm()) * 1.1, elevation_deg=20.0, fov_deg=50.0,
                       width=128, height=128, up_axis="+z")  # fmt: skip
    with torch.no_grad():
        renders, _, _ = render_gaussians(Registry().create("renderer", "torch"), white, cams)
    masks = tmp_path / "masks"
    masks.mkdir()
    for i in range(4):
        save_png((renders[i, ..., :1] > 0.5).float(), masks / f"view_{i:03d}.png")
    lifted = tmp_path / "masks.safetensors"
    assert main(["select", str(scene_file), "--masks", str(masks), *ORBIT, "--out", str(lifted)]) == 0
    chosen = Selection.load(lifted).mask
    assert float((chosen & rows).sum()) / float((chosen | rows).sum()) >= 0.95
    # the same cameras as a NeRF transforms.json, the masks named after its views' images (r_0.png, ...)
    flip = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0]))  # OpenCV <-> OpenGL camera axes
    frames = [{"file_path": f"images/r_{i}", "transform_matrix": (torch.linalg.inv(cams.viewmats[i]) @ flip).tolist()}
              for i in range(4)]  # fmt: skip
    transforms = tmp_path / "transforms.json"
    transforms.write_text(json.dumps({"fl_x": float(cams.Ks[0, 0, 0]), "w": 128, "h": 128, "frames": frames}))
    named = tmp_path / "named"
    named.mkdir()
    for i in range(4):
        (named / f"r_{i}.png").write_bytes((masks / f"view_{i:03d}.png").read_bytes())
    again = tmp_path / "named.safetensors"
    assert main(["select", str(scene_file), "--masks", str(named), "--cameras", str(transforms), "--out",
                 str(again)]) == 0  # fmt: skip
    assert torch.equal(Selection.load(again).mask, chosen)


@pytest.mark.parametrize("args, message", [
    (["--click", "128,10"], "is outside view 0 (view_000) (128x128"),
    (["--click", "10,-1"], "is outside view 0"),
    (["--click", "ten,3"], "--click 'ten,3': expected X,Y"),
    (["--click", "3,4,*"], "expected X,Y"),
    (["--box", "1,2,3"], "--box '1,2,3': expected X0,Y0,X1,Y1"),
    (["--box", "10,10,5,20"], "is empty"),
    (["--click", "3,4", "--view", "4"], "--view 4: the views are 0 to 3"),
    (["--click", "3,4", "--view", "-1"], "--view -1: the views are 0 to 3"),
    (["--click", "3,4", "--threshold", "1.5"], "the lifting threshold is 1.5; expected a share in [0, 1)"),
    (["--click", "3,4", "--segmenter", "nosuch"], "nosuch"),
    (["--click", "3,4", "--segmenter-param", "colour_tolerance=-1"], "colour_tolerance"),
    (["--click", "3,4", "--segmenter-param", "oops"], "expected KEY=VALUE"),
    (["--click", "1.5,1.5"], "selects nothing there"),
    (["--click", "3,4", "--roi", "box:0,0,0,1,1,1"], "give one first region"),
    ([], "give one first region"),
    (["--masks", "MISSING"], "no such folder"),
    (["--masks", "EMPTY"], "no mask matches a view"),
    (["--masks", "SMALL"], "the mask is 32x32 but view view_000 is 128x128"),
    (["--masks", "BROKEN"], "is not a readable image"),
])  # fmt: skip
def test_bad_clicks_and_masks_are_one_line_and_write_nothing(tmp_path, scene_file, capsys, args, message):
    folders = {"MISSING": tmp_path / "missing", "EMPTY": tmp_path / "empty", "SMALL": tmp_path / "small",
               "BROKEN": tmp_path / "broken"}  # fmt: skip
    for name in ("EMPTY", "SMALL", "BROKEN"):
        folders[name].mkdir()
    Image.new("L", (32, 32), 255).save(folders["SMALL"] / "view_000.png")
    (folders["BROKEN"] / "view_001.png").write_bytes(b"not a png")
    args = [str(folders.get(a, a)) for a in args]
    before = scene_file.read_bytes()
    out = tmp_path / "sel.safetensors"
    assert main(["select", str(scene_file), *args, *ORBIT, "--out", str(out)]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and len(captured.err.strip().splitlines()) == 1, captured.err
    assert message in captured.err, captured.err
    assert not out.exists() and not out.with_suffix(".png").exists() and scene_file.read_bytes() == before


def test_a_threshold_that_is_not_a_number_is_argparses_one_line(tmp_path, scene_file, capsys):
    out = tmp_path / "sel.safetensors"
    with pytest.raises(SystemExit) as exit_info:
        main(["select", str(scene_file), "--click", "3,4", "--threshold", "nan", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2 and "expected a finite number, got 'nan'" in err[-1] and not out.exists()
