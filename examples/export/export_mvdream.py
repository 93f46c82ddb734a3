"""Export MVDream (``sd-v2.1-base-4view``) into the folder layout ``mvdream-onnx`` loads.

Run on a machine that has the weights (not run in CI). It needs MVDream's own package (bytedance/MVDream,
``pip install git+https://github.com/bytedance/MVDream``) and a diffusers download of Stable Diffusion 2.1 base for
the tokenizer files (MVDream's OpenCLIP tokenizer is the same CLIP BPE with "!" as pad token):

    python examples/export/export_mvdream.py --out /models/mvdream-onnx \
        --tokenizer /path/to/stable-diffusion-2-1-base/tokenizer

Layout written (the optimum-style VAE: ``latent_parameters`` = mean and log-variance):

* ``unet/model.onnx`` + ``model.onnx_data``: inputs ``sample`` (B, 4, 32, 32), ``timestep`` (B,) int64,
  ``encoder_hidden_states`` (B, 77, 1024), ``camera`` (B, 16); output ``out_sample``; 4 frames per sample are
  baked into the graph (B must be a multiple of 4);
* ``text_encoder/`` (OpenCLIP ViT-H, penultimate layer, ``input_ids`` int64), ``vae_encoder/``, ``vae_decoder/``
  (with ``config.json``: scaling factor 0.18215), ``tokenizer/``, ``scheduler/scheduler_config.json``
  (MVDream's training schedule: scaled_linear 0.00085 to 0.012, 1000 steps, ε-prediction).

The camera input follows MVDream's ``get_camera`` (docs/models.md); gaussedit computes it from its own cameras.
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

FRAMES = 4


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="sd-v2.1-base-4view", help="MVDream model name or checkpoint")
    parser.add_argument("--out", required=True, type=Path, help="export folder to create")
    parser.add_argument("--tokenizer", required=True, type=Path, help="an SD 2.1 base tokenizer/ folder to copy")
    parser.add_argument("--opset", type=int, default=17)
    args = parser.parse_args()

    import torch
    from mvdream.model_zoo import build_model

    from gaussedit_onnx.export import export_module

    model = build_model(args.model).eval()
    out: Path = args.out

    class UNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.unet = model.model.diffusion_model

        def forward(self, sample, timestep, encoder_hidden_states, camera):
            return self.unet(sample, timestep, context=encoder_hidden_states, camera=camera, num_frames=FRAMES)

    unet_args = [torch.randn(FRAMES, 4, 32, 32), torch.full((FRAMES,), 500, dtype=torch.int64),
                 torch.randn(FRAMES, 77, 1024), torch.randn(FRAMES, 16)]  # fmt: skip
    export_module(UNet(), unet_args, out / "unet" / "model.onnx",
                  input_names=["sample", "timestep", "encoder_hidden_states", "camera"], output_names=["out_sample"],
                  dynamic_axes={n: {0: "batch"} for n in ("sample", "timestep", "encoder_hidden_states", "camera")},
                  external_data="model.onnx_data", opset=args.opset)  # fmt: skip

    class TextEncoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.embedder = model.cond_stage_model

        def forward(self, input_ids):
            return self.embedder.encode_with_transformer(input_ids.to(torch.int64))

    export_module(TextEncoder(), [torch.zeros(1, 77, dtype=torch.int64)], out / "text_encoder" / "model.onnx",
                  input_names=["input_ids"], output_names=["last_hidden_state"],
                  dynamic_axes={"input_ids": {0: "batch"}}, external_data="model.onnx_data", opset=args.opset)  # fmt: skip

    vae = model.first_stage_model

    class VaeEncoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.vae = vae

        def forward(self, sample):
            return self.vae.quant_conv(self.vae.encoder(sample))

    class VaeDecoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.vae = vae

        def forward(self, latent_sample):
            return self.vae.decode(latent_sample)

    export_module(VaeEncoder(), [torch.randn(1, 3, 256, 256)], out / "vae_encoder" / "model.onnx",
                  input_names=["sample"], output_names=["latent_parameters"],
                  dynamic_axes={"sample": {0: "batch", 2: "height", 3: "width"}}, opset=args.opset)  # fmt: skip
    export_module(VaeDecoder(), [torch.randn(1, 4, 32, 32)], out / "vae_decoder" / "model.onnx",
                  input_names=["latent_sample"], output_names=["sample"],
                  dynamic_axes={"latent_sample": {0: "batch", 2: "height", 3: "width"}}, opset=args.opset)  # fmt: skip
    vae_config = {"scaling_factor": 0.18215, "sample_size": 256, "latent_channels": 4}
    for name in ("vae_encoder", "vae_decoder"):
        (out / name / "config.json").write_text(json.dumps(vae_config, indent=2))

    shutil.copytree(args.tokenizer, out / "tokenizer", dirs_exist_ok=True)
    scheduler = {"_class_name": "DDIMScheduler", "num_train_timesteps": 1000, "beta_start": 0.00085,
                 "beta_end": 0.012, "beta_schedule": "scaled_linear", "prediction_type": "epsilon"}  # fmt: skip
    (out / "scheduler").mkdir(parents=True, exist_ok=True)
    (out / "scheduler" / "scheduler_config.json").write_text(json.dumps(scheduler, indent=2))
    (out / "model_index.json").write_text(json.dumps({"_class_name": "MVDreamPipeline", "source": args.model}))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
