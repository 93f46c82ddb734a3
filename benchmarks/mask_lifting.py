"""Mask lifting benchmark: lifting masks on V views costs how many forward renders of those views?

    .venv/bin/python benchmarks/mask_lifting.py                    # shared/data/splat/plant.splat, 8 views at 512²
    .venv/bin/python benchmarks/mask_lifting.py --views 4 --size 256 --repeat 5

Loads the scene (default the shared plant, 113,648 Gaussians), places V orbit views around it, makes one mask per
view (a disc over the middle third of the image), then times, in this one process and alternating: (a) one forward
render of the V views (the renderer's plain RGB render, no gradient: the baseline), (b)
``gaussedit.render.mask_lifting.mask_weights`` on them (per view the renderer's ``mask_weights`` capability: for
``cpu`` one projection and one forward-only weights pass, no colours and no backward; a renderer without it, a
forward and a backward of constant colours; plus the unoccluded footprint from that projection). Prints the medians and minima and the ratio b/a; the issue's target
is at most 2. It prints; it never asserts anything about time.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
PLANT = ROOT.parent / "shared" / "data" / "splat" / "plant.splat"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default=str(PLANT))
    parser.add_argument("--views", type=int, default=8)
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--renderer", default="cpu")
    args = parser.parse_args()

    from gaussedit.cameras.orbit import orbit_views
    from gaussedit.io import load_scene
    from gaussedit.io.scene_source import detect_scene_up
    from gaussedit.registry import Registry
    from gaussedit.render import render_gaussians
    from gaussedit.render.mask_lifting import mask_weights
    from gaussedit.scene.stats import robust_bounds

    scene = load_scene(args.scene)
    renderer = Registry().create("renderer", args.renderer)
    up = detect_scene_up(Path(args.scene), scene)
    center, extent = robust_bounds(scene)
    cams = orbit_views(args.views, center=center, radius=float(extent.norm()) * 1.1, elevation_deg=20.0,
                       fov_deg=50.0, width=args.size, height=args.size, up_axis=up.axis)  # fmt: skip
    yy, xx = torch.meshgrid(torch.arange(args.size), torch.arange(args.size), indexing="ij")
    disc = (((xx - args.size / 2) ** 2 + (yy - args.size / 2) ** 2) <= (args.size / 6) ** 2).float()
    masks = disc.expand(args.views, args.size, args.size)

    def forward() -> None:
        with torch.no_grad():
            for v in range(len(cams)):
                render_gaussians(renderer, scene, cams[v])

    def lifting() -> None:
        mask_weights(renderer, scene, cams, masks)

    forward(), lifting()  # warm-up: kernels loaded, caches filled
    times: dict[str, list[float]] = {"forward": [], "lifting": []}
    for _ in range(args.repeat):
        for name, fn in (("forward", forward), ("lifting", lifting)):
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    fwd, lift = statistics.median(times["forward"]), statistics.median(times["lifting"])
    print(f"scene {args.scene}: {len(scene)} Gaussians; {args.views} views at {args.size}x{args.size}; "
          f"renderer {args.renderer}; {torch.get_num_threads()} torch threads")
    print(f"forward render of the views: median {fwd:.3f} s (min {min(times['forward']):.3f})")
    print(f"mask lifting (mask_weights):  median {lift:.3f} s (min {min(times['lifting']):.3f})")
    print(f"ratio lifting / forward: {lift / fwd:.2f} (target <= 2)")


if __name__ == "__main__":
    main()
