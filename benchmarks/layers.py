"""Layer benchmark (issue 26): how large is an edit's layer next to its ``edited.ply``, and what do apply and
rebase cost next to writing the scene?

    .venv/bin/python benchmarks/layers.py                 # shared/data/splat/plant.splat, a 50k-Gaussian edit
    .venv/bin/python benchmarks/layers.py --roi box:... --iterations 4
    .venv/bin/python benchmarks/layers.py --synthetic 1000000 --repeat 1  # a capture-sized scene at SH degree 3

Runs a tiny mock edit of the shared plant (113,648 Gaussians) in a box holding more than 50,000 of them, so that
initialization keeps 50,000 (the paper's FPS count), writing ``edited.ply`` and ``layer.safetensors``; then, in
this process, times ``load_layer`` + ``EditLayer.apply`` + ``save_scene`` against ``load_scene(edited.ply)`` +
``save_scene`` (the baseline: copying the edit's scene), and the rebase of the layer onto the source (rows found by
their digests). Prints the sizes, their ratio and the times; checks that the applied scene has the bytes of
``edited.ply``. It prints; it never asserts anything about time.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PLANT = ROOT.parent / "shared" / "data" / "splat" / "plant.splat"
ROI = "box:-0.4,-0.2,-0.4,0.4,0.6,0.4"
TINY = ["edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
        "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024", "edit.preview.views=2",
        "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=1", "edit.preview.turntable=false",
        "edit.checkpoint_every=0", "edit.log_every=0"]  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default=str(PLANT))
    parser.add_argument("--roi", default=ROI)
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--synthetic", type=int, metavar="N",
                        help="instead of --scene: N random Gaussians at SH degree 3 in a unit cube (a capture's size), "
                        "the ROI a box holding about 50,000 of them")  # fmt: skip
    args = parser.parse_args()

    from gaussedit.cli.main import main as gaussedit
    from gaussedit.io import load_scene, save_scene
    from gaussedit.io.layer_file import load_layer

    with tempfile.TemporaryDirectory() as tmp:
        if args.synthetic:
            args.scene, args.roi = _synthetic(args.synthetic, Path(tmp) / "synthetic.ply")
        run = Path(tmp) / "run"
        sets = [a for item in TINY for a in ("--set", item)]
        code = gaussedit(["--quiet", "edit", args.scene, "--config", "mock", "--roi", args.roi, "--prompt",
                          "a red sphere", "--iterations", str(args.iterations), "--out", str(run), *sets])  # fmt: skip
        if code != 0:
            raise SystemExit(f"the edit failed (exit {code})")
        layer_file, scene_file = run / "layer.safetensors", run / "edited.ply"
        layer = load_layer(layer_file)
        source = load_scene(args.scene)
        print(f"scene {args.scene}: {len(source)} Gaussians (SH degree {source.sh_degree}); roi {args.roi}: "
              f"{layer.removed_count} removed, {layer.added_count} added")  # fmt: skip
        lsize, fsize = layer_file.stat().st_size, scene_file.stat().st_size
        print(f"layer.safetensors {lsize / 2**20:.2f} MiB, edited.ply {fsize / 2**20:.2f} MiB: "
              f"{100 * lsize / fsize:.1f} % (issue target <= 5 %)")
        floor = layer.added_count * sum(t[0].numel() * t.element_size() for _, t in layer.added.tensors())
        print(f"the added Gaussians alone, stored exactly: {floor / 2**20:.2f} MiB ({100 * floor / fsize:.1f} % of "
              "edited.ply)")
        applied, copied, rebased = [], [], []
        for i in range(args.repeat):
            t0 = time.perf_counter()
            save_scene(load_layer(layer_file).apply(load_scene(args.scene)), Path(tmp) / f"applied{i}.ply")
            applied.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            save_scene(load_scene(scene_file), Path(tmp) / f"copied{i}.ply")
            copied.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            layer.rebased_keep(source)
            rebased.append(time.perf_counter() - t0)
        same = (Path(tmp) / "applied0.ply").read_bytes() == scene_file.read_bytes()
        a, c, r = (statistics.median(x) for x in (applied, copied, rebased))
        print(f"apply (load source + layer, apply, write): median {a:.3f} s; copy of edited.ply (load, write): "
              f"{c:.3f} s; ratio {a / c:.2f}; applied bytes equal edited.ply: {same}")
        print(f"rebase (find the {layer.removed_count} removed rows by digest in the source): median {r:.3f} s")


def _synthetic(n: int, path: Path) -> tuple[str, str]:
    """N seeded random Gaussians (SH degree 3) in [-1, 1]³ saved to ``path``; a centred box holding ~50,000."""
    import torch

    from gaussedit.io import save_scene
    from gaussedit.scene.gaussians import Gaussians

    g = torch.Generator().manual_seed(0)
    scene = Gaussians(torch.rand(n, 3, generator=g) * 2 - 1, torch.full((n, 3), -4.0), torch.randn(n, 4, generator=g),
                      torch.zeros(n), torch.rand(n, 3, generator=g) - 0.5, torch.randn(n, 15, 3, generator=g) * 0.1)  # fmt: skip
    save_scene(scene, path)
    half = (50_000 / n) ** (1 / 3)  # a cube holding that share of the unit cube's volume
    return str(path), f"box:{-half:.4f},{-half:.4f},{-half:.4f},{half:.4f},{half:.4f},{half:.4f}"


if __name__ == "__main__":
    main()
