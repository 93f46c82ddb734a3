"""Benchmark of one SDS step with the UNet on three backends: onnxruntime, the torch twin, the original module.

The same tiny Stable-Diffusion-shaped pipeline (``gaussedit.models.tiny``, exported with
``gaussedit_onnx.export.export_tiny_pipeline``) runs one full SDS step: encode B renders with the VAE (with
gradient), noise, one classifier-free-guidance UNet call on 2B latents, the loss and its backward to the renders.
Only the UNet backend changes between the three rows:

* ``onnxruntime``: ``sd-onnx``'s UNet (an onnxruntime session; no gradient is needed through the UNet in SDS);
* ``twin``: :class:`gaussedit_onnx.twin.OnnxTwin` of the exported UNet graph, evaluated op by op in torch;
* ``torch``: the original torch module the graph was exported from (the baseline of the ratios).

The VAE encoder is the original torch module in every row, so the figures isolate the UNet. Each row is timed
after a warm-up, interleaved round by round to share the machine's drift; the median is printed with the ratio to
the torch row of the same run. Prints figures; asserts nothing.

    .venv/bin/python benchmarks/guidance.py [--steps 10] [--size 256] [--batch 4] [--width 64] [--threads 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import tempfile
import time
from pathlib import Path

import torch

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.guidance.sds import ScoreDistillation, SDSConfig
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit.models.torch_modules import ModuleDenoiser, TorchModules, diffusion_model_from_modules
from gaussedit.protocols import Prompt
from gaussedit_onnx.export import export_module, export_tiny_pipeline
from gaussedit_onnx.graph import load_model
from gaussedit_onnx.networks import OnnxUNet
from gaussedit_onnx.session import OnnxSession
from gaussedit_onnx.twin import OnnxTwin


def cameras(n: int, size: int) -> Cameras:
    angles = torch.arange(n, dtype=torch.float32) * (2 * torch.pi / n)
    eyes = torch.stack([2 * angles.cos(), 2 * angles.sin(), torch.full_like(angles, 0.5)], dim=1)
    return Cameras(
        look_at(eyes, torch.zeros(n, 3)), intrinsics_from_fov(50.0, size, size).expand(n, 3, 3).clone(), size, size
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=10, help="timed SDS steps per backend")
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--size", type=int, default=256, help="image size (latents are size / 8)")
    parser.add_argument("--batch", type=int, default=4, help="renders per step (the UNet sees 2x with CFG)")
    parser.add_argument("--width", type=int, default=64, help="UNet feature channels")
    parser.add_argument("--threads", type=int, default=2, help="torch and onnxruntime intra-op threads")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    with tempfile.TemporaryDirectory(prefix="gaussedit-bench-") as tmp:
        pipe = export_tiny_pipeline(Path(tmp) / "model", layout="optimum", resolution=args.size)
        from gaussedit.models.tiny import TinyUNet

        unet = TinyUNet(width=args.width, groups=8, seed=1).eval()  # a wider UNet than the export's default
        latent = args.size // 8
        export_module(
            unet, [torch.randn(2, 4, latent, latent), torch.full((2,), 500), torch.randn(2, 77, 32)],
            Path(tmp) / "unet.onnx", input_names=["sample", "timestep", "encoder_hidden_states"],
            output_names=["out_sample"], dynamic_axes={"sample": {0: "batch"}, "timestep": {0: "batch"},
                                                       "encoder_hidden_states": {0: "batch"}},
        )  # fmt: skip
        modules = TorchModules(
            unet=unet, text_encoder=pipe.text_encoder, tokenizer=load_clip_tokenizer(pipe.folder / "tokenizer"),
            vae_encoder=pipe.vae_encoder, vae_decoder=pipe.vae_decoder, resolution=(args.size, args.size),
        )  # fmt: skip
        model = diffusion_model_from_modules(modules)
        alphas = model.denoiser.alphas_cumprod
        session = OnnxSession(Path(tmp) / "unet.onnx", label="unet.onnx", intra_op_threads=args.threads)
        twin = OnnxTwin(load_model(Path(tmp) / "unet.onnx", label="unet.onnx"), name="unet")
        backends = {
            "onnxruntime": OnnxUNet(session, alphas_cumprod=alphas),
            "twin": ModuleDenoiser(lambda *a: twin(*a)[0], alphas_cumprod=alphas),
            "torch": model.denoiser,
        }
        images = torch.rand(args.batch, args.size, args.size, 3, generator=torch.Generator().manual_seed(0))
        cams = cameras(args.batch, args.size)
        guidances = {
            name: ScoreDistillation(dataclasses.replace(model, denoiser=denoiser), SDSConfig(cfg_scale=7.5))
            for name, denoiser in backends.items()
        }

        def step(guidance: ScoreDistillation, seed: int) -> float:
            x = images.clone().requires_grad_(True)
            t0 = time.perf_counter()
            out = guidance.compute(x, Prompt("a red horse"), cams, timestep_range=(0.02, 0.98),
                                   generator=torch.Generator().manual_seed(seed))  # fmt: skip
            out.loss.backward()
            return time.perf_counter() - t0

        for name, guidance in guidances.items():
            for i in range(args.warmup):
                step(guidance, i)
        times: dict[str, list[float]] = {name: [] for name in guidances}
        for i in range(args.steps):
            for name, guidance in guidances.items():
                times[name].append(step(guidance, 100 + i))

    base = statistics.median(times["torch"])
    print(f"SDS step, UNet backends: {args.batch} renders at {args.size}² (UNet batch {2 * args.batch} with CFG, "
          f"{args.size // 8}² latents, width {args.width}), {args.threads} threads, {args.steps} steps each")  # fmt: skip
    print(f"{'backend':<12} {'median ms':>10} {'min ms':>8} {'max ms':>8} {'x torch':>8}")
    for name, values in times.items():
        med = statistics.median(values)
        print(
            f"{name:<12} {1000 * med:>10.1f} {1000 * min(values):>8.1f} {1000 * max(values):>8.1f} {med / base:>8.2f}"
        )


if __name__ == "__main__":
    main()
