"""Acceptance: a cube on a ground plane, ROI = the cube, prompt "a red sphere" with the 3D mock, via the CLI.

On held-out views (fixed orbits at elevations the random training sampler never draws exactly, azimuths between
the preview ones) the edited Gaussians' silhouette (alpha > 0.5 of G_e rendered alone) must have IoU >= 0.85 with
the sphere's, and their mean colour must be within 0.1 of red; every Gaussian outside the ROI must be unchanged
bit for bit in the output file.

"The sphere's silhouette" is the exact sphere (centred in the ROI, diameter = the ROI's smallest extent),
ray-cast from the same held-out cameras. The mock draws its target without gsplat's 0.3 px² low-pass dilation
so that its silhouette is the mesh's (IoU about 0.92 with the exact sphere at 64 px); the edited object, rendered
with the dilation, must still match the exact sphere. The IoU with the mock's own drawing is reported too.
"""

from __future__ import annotations

import json
import math

import pytest
import torch

from gaussedit.cameras.orbit import orbit_views
from gaussedit.cli.main import main
from gaussedit.edit.heldout_figures import iou, mean_object_colour, sphere_silhouette
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.edit import load_edit_config
from gaussedit.scene.roi import parse_roi
from gaussedit.io import load_scene
from gaussedit.registry import Registry
from gaussedit.render import render_gaussians

ITERATIONS = 200


@pytest.mark.slow
def test_cube_becomes_a_red_sphere(demo_scene, demo_scene_file, tmp_path, capsys):
    out = tmp_path / "run"
    code = main([
        "--quiet", "edit", str(demo_scene_file), "--config", "mock", "--roi", demo_scene.roi_spec,
        "--prompt", "a red sphere", "--iterations", str(ITERATIONS), "--seed", "0", "--out", str(out),
        "--set", f"edit.timesteps.milestones=[{ITERATIONS // 2}]",
    ])  # fmt: skip
    assert code == 0, capsys.readouterr().err

    # Gaussians outside the ROI: the first rows of the output, bit for bit.
    scene = load_scene(demo_scene_file)
    roi = parse_roi(demo_scene.roi_spec)
    inside = roi.contains(scene.means)
    edited_all = load_scene(out / "edited.ply")
    n_out = int((~inside).sum())
    assert n_out == demo_scene.n_ground
    # (SHA-256 over every field's and extra's raw bytes)
    assert scene_fingerprint(edited_all.subset(torch.arange(n_out))) == scene_fingerprint(scene.subset(~inside))
    edited = edited_all.subset(torch.arange(n_out, len(edited_all)))
    assert len(edited) == demo_scene.n_object

    registry = Registry()
    renderer = registry.create("renderer", "cpu")
    mock = registry.create("model", "mock-shape", load_edit_config("mock").guidance.params["model_params"])
    context = {
        "object_center": roi.center.float(), "object_half_extents": roi.half_extents.float(),
        "object_rotation": roi.rotation.float(), "background_color": torch.zeros(3),
    }  # fmt: skip
    sphere_radius = float(roi.half_extents.min())
    figures = []
    for elevation in (5.0, 35.0):
        cams = orbit_views(
            8, center=roi.center.float(), radius=3.0 * roi.radius_scale, elevation_deg=elevation, fov_deg=50.0,
            width=64, height=64, azimuth_start_deg=22.5,
        )  # fmt: skip
        with torch.no_grad():
            renders, alphas, _ = render_gaussians(renderer, edited, cams, backgrounds=torch.zeros(8, 3))
            _, target_alpha = mock.denoiser.render_target(mock.text_encoder.encode(["a red sphere"] * 8), cams, context)
        silhouette = alphas[..., 0] > 0.5
        mock_sphere = target_alpha[..., 0] > 0.5
        ideal = sphere_silhouette(cams, roi.center, sphere_radius)
        colour = mean_object_colour(renders, alphas)
        figures.append({
            "elevation": elevation,
            "iou_mock_sphere": iou(silhouette, mock_sphere),
            "iou_ideal_sphere": iou(silhouette, ideal),
            "iou_mock_vs_ideal": iou(mock_sphere, ideal),
            "colour": colour.tolist(),
            "colour_error": float((colour - torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)).norm()),
        })  # fmt: skip
    print(json.dumps(figures, indent=1))
    for f in figures:
        assert f["iou_ideal_sphere"] >= 0.85, f
        assert f["iou_mock_sphere"] >= 0.85, f
        assert f["colour_error"] <= 0.1, f
        assert not any(math.isnan(c) for c in f["colour"])

    report = json.loads((out / "report.json").read_text())
    assert report["counts"]["inside_roi"] == demo_scene.n_object
    assert report["iterations"]["local_steps"] + report["iterations"]["global_steps"] == ITERATIONS
    assert report["iterations"]["local_steps"] > 0 and report["iterations"]["global_steps"] > 0
    assert report["loss_curve"]["loss"][-1] < report["loss_curve"]["loss"][0]
