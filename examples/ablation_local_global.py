"""Ablation of GaussEdit's adaptive global-local optimization: local-only (p = 1) against adaptive p.

Both runs edit the demo scene (a cube on a ground plane) into "a red sphere" with the ``mock`` pipeline and the
same seed; only ``edit.p_local`` differs. Figures on held-out views (fixed orbits the training sampler never
draws exactly):

* scene PSNR (dB): renders of the whole edited scene G_all against the mock's estimate of the edited scene (its
  sphere composited, depth-aware, over renders of the untouched Gaussians G_n), i.e. how well the edit fits into
  the scene it lives in;
* object IoU: silhouette of the edited Gaussians G_e alone against the mock's sphere;
* background-coloured floaters: the share of G_e's opacity carried by Gaussians farther than 10% of the sphere's
  radius outside its surface; local renders over a white background cannot tell white floaters from
  background, renders of the whole scene can.

    .venv/bin/python examples/ablation_local_global.py [--iterations 300] [--p 0.5] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import time

import torch

from gaussedit.cameras.orbit import orbit_views
from gaussedit.edit import EditEngine, load_edit_config
from gaussedit.edit.heldout_figures import iou
from gaussedit.scene.procedural import cube_on_ground


def held_out_cameras(engine: EditEngine, size: int = 64):
    roi = engine.ctx.roi
    return [
        orbit_views(8, center=roi.center.float(), radius=radius * roi.radius_scale, elevation_deg=elevation,
                    fov_deg=50.0, width=size, height=size, azimuth_start_deg=22.5)  # fmt: skip
        for elevation, radius in ((5.0, 3.0), (30.0, 3.0), (15.0, 4.0))
    ]


@torch.no_grad()
def figures(engine: EditEngine) -> dict[str, float]:
    """Scene PSNR, object IoU and floater share of the engine's current G_e on held-out views."""
    model = engine.ctx.guidance.model
    prompt = engine.ctx.prompts.local.text
    scene, edited = engine.ctx.scene(), engine.ctx.edited()
    mse, ious = [], []
    for cams in held_out_cameras(engine):
        codes = model.text_encoder.encode([prompt] * len(cams))
        context = engine.ctx.context_for("global", cams)
        target, _ = model.denoiser.render_target(codes, cams, context)
        renders, _ = engine.ctx.render_views(scene, cams)
        mse.append(((renders - target) ** 2).mean())
        local = dict(engine.ctx.roi_tensors, background_color=torch.zeros(3))
        _, target_alpha = model.denoiser.render_target(codes, cams, local)
        _, alphas = engine.ctx.rasterize([edited.render_inputs()], cams)
        ious.append(iou(alphas[..., 0] > 0.5, target_alpha[..., 0] > 0.5))
    radius = float(engine.ctx.roi.half_extents.min())
    distance = (edited.means - engine.ctx.roi.center.float()).norm(dim=1)
    opacity = torch.sigmoid(edited.opacity_logits)
    outside = distance > 1.1 * radius
    return {
        "scene_psnr_db": -10 * math.log10(float(torch.stack(mse).mean())),
        "object_iou": sum(ious) / len(ious),
        "floater_opacity_share": float(opacity[outside].sum() / opacity.sum()),
    }


def run(p_local: float, iterations: int, seed: int) -> tuple[dict[str, float], float]:
    demo = cube_on_ground()
    config = load_edit_config(
        "mock",
        [f"edit.p_local={p_local}", f"edit.timesteps.milestones=[{max(1, iterations // 2)}]", "edit.log_every=0"],
        roi=demo.roi_spec,
        prompt="a red sphere",
        seed=seed,
        iterations=iterations,
    )
    engine = EditEngine(demo.gaussians, config)
    t0 = time.perf_counter()
    engine.run()
    return figures(engine), time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--p", type=float, default=0.5, help="p_local of the adaptive run (default 0.5)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rows = [("local-only (p = 1)", 1.0), (f"adaptive (p = {args.p:g})", args.p)]
    print(f"{'run':<22}{'scene PSNR dB':>15}{'object IoU':>12}{'floater share':>15}{'seconds':>9}")
    for name, p in rows:
        f, seconds = run(p, args.iterations, args.seed)
        print(
            f"{name:<22}{f['scene_psnr_db']:>15.2f}{f['object_iou']:>12.3f}{f['floater_opacity_share']:>15.3f}"
            f"{seconds:>9.1f}"
        )


if __name__ == "__main__":
    main()
