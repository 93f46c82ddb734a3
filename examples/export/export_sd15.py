"""Export Stable Diffusion 1.5 into the folder layout ``sd-onnx`` loads (diffusers' ONNX layout).

Run on a machine that has the weights (this is not run in CI; it needs ``diffusers`` and ``transformers``,
which gaussedit itself never imports):

    pip install diffusers transformers gaussedit-onnx
    python examples/export/export_sd15.py --model runwayml/stable-diffusion-v1-5 --out /models/sd15-onnx

The result is the layout of diffusers' ``convert_stable_diffusion_checkpoint_to_onnx.py``: ``text_encoder/``
(``input_ids`` int32), ``unet/`` (``model.onnx`` + ``weights.pb``; float ``timestep`` (B,)), ``vae_encoder/``
(``latent_sample``, drawn in the graph; gaussedit zeroes the noise and takes the mean), ``vae_decoder/``,
``tokenizer/``, ``scheduler/`` and ``model_index.json``. optimum's exporter gives the other accepted layout:

    optimum-cli export onnx --model runwayml/stable-diffusion-v1-5 /models/sd15-onnx

Pass ``--fp16`` (on a CUDA machine) for a half-precision export; ``sd-onnx`` casts at its boundary.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="runwayml/stable-diffusion-v1-5", help="diffusers model id or folder")
    parser.add_argument("--out", required=True, type=Path, help="export folder to create")
    parser.add_argument("--fp16", action="store_true", help="export in half precision (needs CUDA)")
    parser.add_argument("--opset", type=int, default=17)
    args = parser.parse_args()

    import torch
    from diffusers import StableDiffusionPipeline

    from gaussedit_onnx.export import export_module

    device = "cuda" if args.fp16 else "cpu"
    dtype = torch.float16 if args.fp16 else torch.float32
    pipe = StableDiffusionPipeline.from_pretrained(args.model, torch_dtype=dtype).to(device)
    out: Path = args.out
    length = pipe.tokenizer.model_max_length
    hidden = pipe.text_encoder.config.hidden_size
    latent = pipe.unet.config.sample_size
    channels = pipe.unet.config.in_channels

    class TextEncoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = pipe.text_encoder

        def forward(self, input_ids):
            out = self.model(input_ids.to(torch.int64), return_dict=False)
            return out[0], out[1]

    ids = torch.zeros(1, length, dtype=torch.int32, device=device)
    export_module(TextEncoder(), [ids], out / "text_encoder" / "model.onnx", input_names=["input_ids"],
                  output_names=["last_hidden_state", "pooler_output"], dynamic_axes={"input_ids": {0: "batch"}},
                  opset=args.opset)  # fmt: skip

    class UNet(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.model = pipe.unet

        def forward(self, sample, timestep, encoder_hidden_states):
            return self.model(sample, timestep, encoder_hidden_states, return_dict=False)[0]

    unet_args = [
        torch.randn(2, channels, latent, latent, device=device, dtype=dtype),
        torch.tensor([1.0, 1.0], device=device, dtype=dtype),
        torch.randn(2, length, hidden, device=device, dtype=dtype),
    ]
    export_module(UNet(), unet_args, out / "unet" / "model.onnx",
                  input_names=["sample", "timestep", "encoder_hidden_states"], output_names=["out_sample"],
                  dynamic_axes={"sample": {0: "batch", 2: "height", 3: "width"}, "timestep": {0: "batch"},
                                "encoder_hidden_states": {0: "batch", 1: "sequence"}},
                  external_data="weights.pb", opset=args.opset)  # fmt: skip

    class VaeEncoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.vae = pipe.vae

        def forward(self, sample):
            return self.vae.encode(sample, return_dict=False)[0].sample()

    class VaeDecoder(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.vae = pipe.vae

        def forward(self, latent_sample):
            return self.vae.decode(latent_sample, return_dict=False)[0]

    size = latent * pipe.vae_scale_factor
    export_module(VaeEncoder(), [torch.randn(1, 3, size, size, device=device, dtype=dtype)],
                  out / "vae_encoder" / "model.onnx", input_names=["sample"], output_names=["latent_sample"],
                  dynamic_axes={"sample": {0: "batch", 2: "height", 3: "width"}}, opset=args.opset)  # fmt: skip
    export_module(VaeDecoder(), [torch.randn(1, channels, latent, latent, device=device, dtype=dtype)],
                  out / "vae_decoder" / "model.onnx", input_names=["latent_sample"], output_names=["sample"],
                  dynamic_axes={"latent_sample": {0: "batch", 2: "height", 3: "width"}}, opset=args.opset)  # fmt: skip
    (out / "vae_decoder" / "config.json").write_text(json.dumps(dict(pipe.vae.config), default=str, indent=2))

    pipe.tokenizer.save_pretrained(out / "tokenizer")
    pipe.scheduler.save_pretrained(out / "scheduler")
    index = {"_class_name": "OnnxStableDiffusionPipeline", "source": args.model}
    (out / "model_index.json").write_text(json.dumps(index, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
