"""Stage 3 on a mock-edited sphere whose colours carry SDS-like noise: both routes bring held-out renders closer to
the mock's clean target (>= 20 % lower L1) without changing the shape; resume mid-refinement gives the same bytes."""

from __future__ import annotations

import math

import pytest
import torch

from gaussedit.cameras.orbit import orbit_views
from gaussedit.edit import EditEngine, load_edit_config, run_edit
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.edit.heldout_figures import iou
from gaussedit.scene.roi import parse_roi
from gaussedit.guidance.mock_vocab import MockTextEncoder
from gaussedit.registry import Registry
from gaussedit.scene.gaussians import Gaussians

C0 = 0.28209479177387814
ROI = "box:-0.6,-0.6,0.4,0.6,0.6,1.6"
RADIUS = 0.58
QUICK = [
    "init.enabled=false", "edit.lr.means=0.0", "edit.lr.scales=0.0", "edit.lr.rotations=0.0", "edit.lr.opacity=0.0",
    "edit.lr.sh_dc=0.0", "edit.lr.sh_rest=0.0", "edit.preview.views=2", "edit.preview.width=16",
    "edit.preview.height=16", "refine.views=12", "refine.heldout_views=2", "refine.checkpoint_every=5",
]  # fmt: skip


def noisy_sphere_scene(n: int = 2500, seed: int = 0) -> Gaussians:
    """Red Gaussians on a sphere inside the ROI (colours with strong noise) over a small ground patch."""
    g = torch.Generator().manual_seed(seed)
    k = torch.arange(n, dtype=torch.float64) + 0.5
    phi = torch.acos(1 - 2 * k / n)
    theta = math.pi * (1 + 5**0.5) * k
    dirs = torch.stack([phi.sin() * theta.cos(), phi.sin() * theta.sin(), phi.cos()], dim=1).float()
    means = torch.tensor([0.0, 0.0, 1.0]) + RADIUS * dirs
    rgb = (torch.tensor([1.0, 0.0, 0.0]) + 0.35 * torch.randn(n, 3, generator=g)).clamp(0, 1)
    xs = torch.linspace(-2, 2, 12)
    ground = torch.stack([xs.repeat_interleave(12), xs.repeat(12), torch.zeros(144)], dim=1)
    all_means = torch.cat([ground, means])
    count = len(all_means)
    spacing = math.sqrt(4 * math.pi * RADIUS**2 / n)
    return Gaussians(
        means=all_means,
        log_scales=torch.full((count, 3), math.log(0.7 * spacing)),
        quats=torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(count, 4).clone(),
        opacity_logits=torch.full((count,), 3.0),
        sh_dc=(torch.cat([torch.full((144, 3), 0.5), rgb]) - 0.5) / C0,
        sh_rest=torch.zeros(count, 0, 3),
    )


def config(route: str, iterations: int = 40, *extra: str):
    return load_edit_config(
        "mock", QUICK + [f"refine.route={route!r}", f"refine.iterations={iterations}", *extra],
        roi=ROI, prompt="a red sphere", iterations=1,
    )  # fmt: skip


def heldout_views():
    roi = parse_roi(ROI)
    return orbit_views(6, center=roi.center.float(), radius=3.2 * roi.radius_scale, elevation_deg=25.0, fov_deg=50.0,
                       width=64, height=64, azimuth_start_deg=15.0)  # fmt: skip


def clean_target(cams):
    registry = Registry()
    params = load_edit_config("mock", roi=ROI, prompt="a red sphere").guidance.params["model_params"]
    mock = registry.create("model", "mock-shape", params)
    roi = parse_roi(ROI)
    context = {"object_center": roi.center.float(), "object_half_extents": roi.half_extents.float(),
               "object_rotation": roi.rotation.float(), "background_color": torch.ones(3)}  # fmt: skip
    code = MockTextEncoder().encode(["a red sphere"] * len(cams))
    with torch.no_grad():
        images, _ = mock.denoiser.render_target(code, cams, context)
    return images


def test_gaussians_route_removes_colour_noise_and_keeps_the_shape() -> None:
    scene = noisy_sphere_scene()
    engine = EditEngine(scene, config("gaussians"))
    cams = heldout_views()
    before, alpha_before = engine.ctx.render_views(engine.ctx.edited(), cams)
    result = engine.run()
    after, alpha_after = engine.ctx.render_views(result.edited, cams)
    target = clean_target(cams)
    l1_before, l1_after = float((before - target).abs().mean()), float((after - target).abs().mean())
    assert l1_after <= 0.8 * l1_before, (l1_before, l1_after)
    assert abs(iou(alpha_after[..., 0] > 0.5, alpha_before[..., 0] > 0.5) - 1.0) <= 0.02
    report = result.report["refine"]
    assert report["heldout_l1_after"] < report["heldout_l1_before"] and len(report["loss_curve"]["loss"]) == 40
    n_out = len(result.untouched)
    assert scene_fingerprint(result.scene.subset(torch.arange(n_out))) == scene_fingerprint(
        scene.subset(torch.arange(144))
    )


def test_mesh_route_refines_vertex_colours(tmp_path) -> None:
    from gaussedit.mesh.raster import rasterize_mesh, shade_vertex_colors

    scene = noisy_sphere_scene()
    engine = EditEngine(scene, config("mesh", 40, "refine.mesh_resolution=48", "refine.mesh_lr=0.05"),
                        out_dir=tmp_path / "run")  # fmt: skip
    result = engine.run()
    stage = engine.ctx.refine_stage
    cams = heldout_views()
    fragments = rasterize_mesh(stage.vertices, stage.faces, cams)
    background = torch.ones(3)
    before = shade_vertex_colors(fragments, stage.vertex_colors, background)
    after = shade_vertex_colors(fragments, stage.color.detach(), background)
    target = clean_target(cams)
    l1_before, l1_after = float((before - target).abs().mean()), float((after - target).abs().mean())
    assert l1_after <= 0.8 * l1_before, (l1_before, l1_after)
    _, alphas = engine.ctx.render_views(result.edited, cams)
    assert iou(fragments.mask, alphas[..., 0] > 0.5) > 0.8  # the mesh has the Gaussians' shape (geometry stays fixed)
    assert (tmp_path / "run" / "edited_mesh.glb").is_file()
    assert result.report["export"]["mesh"].endswith("edited_mesh.glb")


@pytest.mark.parametrize("route", ["gaussians", "mesh"])
def test_resume_in_the_middle_of_refinement_gives_the_same_bytes(tmp_path, route: str, capsys) -> None:
    from gaussedit.cli.main import main
    from gaussedit.io import save_scene

    scene_file = tmp_path / "scene.ply"
    save_scene(noisy_sphere_scene(n=800), scene_file)
    extra = ["refine.mesh_resolution=32"] if route == "mesh" else []
    straight = run_edit(scene_file, config(route, 10, *extra), out_dir=tmp_path / "straight")

    import gaussedit.refine.stage as stage_module

    original = stage_module.RefineStage.iteration

    def interrupt_after_six(self, k):
        if k == 6:
            raise KeyboardInterrupt
        return original(self, k)

    stage_module.RefineStage.iteration = interrupt_after_six
    try:
        from gaussedit.edit import EditInterrupted

        with pytest.raises(EditInterrupted):
            run_edit(scene_file, config(route, 10, *extra), out_dir=tmp_path / "split")
    finally:
        stage_module.RefineStage.iteration = original
    assert main(["--quiet", "edit", "--resume", str(tmp_path / "split")]) == 0, capsys.readouterr().err
    assert (tmp_path / "split" / "edited.ply").read_bytes() == (tmp_path / "straight" / "edited.ply").read_bytes()
    if route == "mesh":
        assert (tmp_path / "split" / "edited_mesh.glb").read_bytes() == (
            tmp_path / "straight" / "edited_mesh.glb"
        ).read_bytes()
    assert straight.report["refine"]["iterations"] == 10


def test_refine_needs_a_refiner() -> None:
    from gaussedit.errors import ConfigError

    with pytest.raises(ConfigError, match="needs a \\[refiner\\] section"):
        load_edit_config("mock", ["refiner=false", "refine.iterations=5"], roi=ROI, prompt="a red sphere")


def test_export_mesh_in_a_pipeline_and_nothing_written_for_a_degenerate_edit(tmp_path) -> None:
    from gaussedit.mesh import MeshError

    scene = noisy_sphere_scene(n=800)
    extra = ["export.mesh=true", "export.resolution=48", "refine.iterations=0"]
    result = run_edit(scene, config("gaussians", 0, *extra), out_dir=tmp_path / "run")
    assert (tmp_path / "run" / "edited_mesh.glb").is_file() and result.report["refine"] is None
    # all Gaussians transparent: no surface -> one-line error before any output file
    faint = noisy_sphere_scene(n=800)
    faint.opacity_logits[144:] = -9.0
    with pytest.raises(MeshError) as exc:
        run_edit(faint, config("gaussians", 0, *extra), out_dir=tmp_path / "faint")
    assert "\n" not in str(exc.value)
    assert not (tmp_path / "faint" / "edited.ply").exists() and not (tmp_path / "faint" / "edited_mesh.glb").exists()
