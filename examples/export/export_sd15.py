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

Pass ``--fp16`` for a half-precision export (traced on CUDA when there is one, else on the CPU, whose half
kernels torch >= 2.1 has for every op SD 1.5 uses); ``sd-onnx`` casts at its boundary.

**A full-size model with random weights** (no download; for memory and speed measurements such as
``benchmarks/realscale.py``): ``--random-weights`` builds the UNet (859.5M parameters), VAE (83.7M) and CLIP text
encoder (123.1M) from diffusers' and transformers' classes with Stable Diffusion 1.5's configs, seeded, and the
real CLIP BPE tokenizer from the merges file that ``open_clip_torch`` ships in its wheel (``--clip-bpe``: the
``bpe_simple_vocab_16e6.txt.gz`` from it; ``pip download --no-deps open_clip_torch`` and unzip, it pulls
torchvision otherwise):

    python examples/export/export_sd15.py --random-weights --clip-bpe bpe_simple_vocab_16e6.txt.gz --out sd15-random

Cost on a 2-core CPU: about 12 GiB of RAM at peak (the fp32 UNet and one copy of its weights while the graph is
saved) and a few minutes; the folder holds 4.0 GiB (fp32) and only files the graphs reference.
"""

from __future__ import annotations

import argparse
import gzip
import json
from pathlib import Path

# Stable Diffusion 1.5's component configs (runwayml/stable-diffusion-v1-5), for --random-weights.
SD15_UNET = dict(
    sample_size=64, in_channels=4, out_channels=4, layers_per_block=2, cross_attention_dim=768,
    attention_head_dim=8, block_out_channels=(320, 640, 1280, 1280), norm_num_groups=32,
    down_block_types=("CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"),
    up_block_types=("UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"),
)  # fmt: skip
SD15_VAE = dict(
    in_channels=3, out_channels=3, latent_channels=4, sample_size=512, layers_per_block=2,
    block_out_channels=(128, 256, 512, 512), norm_num_groups=32, scaling_factor=0.18215,
    down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4,
)  # fmt: skip
SD15_TEXT = dict(
    vocab_size=49408, hidden_size=768, intermediate_size=3072, num_hidden_layers=12, num_attention_heads=12,
    max_position_embeddings=77, hidden_act="quick_gelu", projection_dim=768, bos_token_id=0, eos_token_id=2,
)  # fmt: skip
SD15_SCHEDULER = dict(
    beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear", num_train_timesteps=1000,
    skip_prk_steps=True, set_alpha_to_one=False, steps_offset=1, prediction_type="epsilon",
)  # fmt: skip


def write_clip_tokenizer(bpe_gz: Path, folder: Path) -> None:
    """CLIP's tokenizer files (vocab.json, merges.txt, configs) from OpenAI's ``bpe_simple_vocab_16e6.txt.gz``.

    The vocabulary is built as CLIP's own ``SimpleTokenizer`` builds it: the 256 byte symbols, the same with
    ``</w>``, one token per merge (the first 48,894 merges of the file), then the two special tokens: 49,408.
    """
    from gaussedit.models.tokenizer import clip_vocab_from_merges, write_clip_tokenizer_files

    lines = gzip.open(bpe_gz, "rt", encoding="utf-8").read().split("\n")
    merges = [tuple(line.split()) for line in lines[1 : 49152 - 256 - 2 + 1] if line.strip()]
    write_clip_tokenizer_files(folder, clip_vocab_from_merges(merges), merges)


class RandomPipeline:
    """SD 1.5's modules with seeded random weights, shaped like ``StableDiffusionPipeline`` for the export."""

    def __init__(self, seed: int, dtype, device: str, tokenizer_folder: Path) -> None:
        import torch
        from diffusers import AutoencoderKL, PNDMScheduler, UNet2DConditionModel
        from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

        torch.manual_seed(seed)
        self.unet = UNet2DConditionModel(**SD15_UNET).to(device, dtype).eval()
        self.vae = AutoencoderKL(**SD15_VAE).to(device, dtype).eval()
        self.text_encoder = CLIPTextModel(CLIPTextConfig(**SD15_TEXT)).to(device, dtype).eval()
        self.tokenizer = CLIPTokenizer.from_pretrained(str(tokenizer_folder))
        self.scheduler = PNDMScheduler(**SD15_SCHEDULER)
        self.vae_scale_factor = 2 ** (len(self.vae.config.block_out_channels) - 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="runwayml/stable-diffusion-v1-5", help="diffusers model id or folder")
    parser.add_argument("--out", required=True, type=Path, help="export folder to create")
    parser.add_argument("--fp16", action="store_true", help="export in half precision (CUDA if present, else CPU)")
    parser.add_argument("--opset", type=int, default=17)
    parser.add_argument("--random-weights", action="store_true",
                        help="SD 1.5's architecture with seeded random weights (no download; see the docstring)")
    parser.add_argument("--clip-bpe", type=Path, help="bpe_simple_vocab_16e6.txt.gz (open_clip_torch's wheel)")
    parser.add_argument("--seed", type=int, default=0, help="weight seed of --random-weights")
    args = parser.parse_args()

    import torch

    from gaussedit_onnx.export import export_module

    device = "cuda" if torch.cuda.is_available() else "cpu"
    dtype = torch.float16 if args.fp16 else torch.float32
    out: Path = args.out
    if args.random_weights:
        if args.clip_bpe is None:
            parser.error("--random-weights needs --clip-bpe (the BPE merges file from open_clip_torch's wheel)")
        write_clip_tokenizer(args.clip_bpe, out / "tokenizer")
        pipe = RandomPipeline(args.seed, dtype, device, out / "tokenizer")
    else:
        from diffusers import StableDiffusionPipeline

        pipe = StableDiffusionPipeline.from_pretrained(args.model, torch_dtype=dtype).to(device)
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

    if not args.random_weights:
        pipe.tokenizer.save_pretrained(out / "tokenizer")
    pipe.scheduler.save_pretrained(out / "scheduler")
    source = f"random weights (seed {args.seed}), SD 1.5 configs" if args.random_weights else args.model
    index = {"_class_name": "OnnxStableDiffusionPipeline", "source": source}
    (out / "model_index.json").write_text(json.dumps(index, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
