"""Published concept files and a learned token on the tiny ONNX model: the UNet output changes on prompts with the
token, every other prompt's conditioning stays bit-identical, through onnxruntime and the twin alike."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from gaussedit.concepts.files import load_concept
from gaussedit.concepts.learn import LearnConfig, learn_concept
from gaussedit_onnx.models import OnnxModelConfig, load_onnx_model

ATTN2 = "mid_block.attentions.0.transformer_blocks.0.attn2"
OTHER = ["a red horse", "photo of a horse", ""]


def rand(*shape: int, seed: int) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed))


def unet_output(model, prompt: str) -> torch.Tensor:
    g = torch.Generator().manual_seed(0)
    noisy = torch.randn(2, 4, 8, 8, generator=g)
    cond = model.text_encoder.encode([prompt]).expand(2, -1, -1)
    return model.denoiser.predict_noise(noisy, torch.tensor([100, 700]), cond)


def load(pipe):
    return load_onnx_model(OnnxModelConfig(path=str(pipe.folder), resolution=(64, 64)))


def write_published(folder: Path, kind: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    k, v = rand(32, 32, seed=1) * 0.3, rand(32, 32, seed=2) * 0.3
    if kind == "adobe":
        delta = {
            "unet": {f"{ATTN2}.to_k.weight": k, f"{ATTN2}.to_v.weight": v},
            "modifier_token": {"<new1>": rand(32, seed=3)},
        }
        torch.save(delta, folder / "delta.bin")
        return folder / "delta.bin"
    weights = {
        f"{ATTN2}.processor.to_k_custom_diffusion.weight": k,
        f"{ATTN2}.processor.to_v_custom_diffusion.weight": v,
    }
    save_file(weights, folder / "pytorch_custom_diffusion_weights.safetensors")
    save_file({"<new1>": rand(1, 32, seed=3)}, folder / "<new1>.safetensors")
    return folder


def test_published_files_change_the_unet_on_prompts_with_the_token(tiny_export, tmp_path: Path) -> None:
    pipe = tiny_export(layout="optimum")
    base = load(pipe)
    for kind in ("adobe", "diffusers"):
        concept = load_concept(write_published(tmp_path / kind, kind), category="horse")
        personal = base.with_concept(concept)
        assert not torch.allclose(unet_output(personal, "a <new1> horse"), unet_output(base, "a <new1> horse"))
        assert torch.equal(personal.text_encoder.encode(OTHER), base.text_encoder.encode(OTHER))


@pytest.mark.smoke
def test_a_token_learned_on_the_tiny_model(tiny_export) -> None:
    pipe = tiny_export(layout="diffusers")
    base = load(pipe)
    image = torch.rand(3, 64, 64, generator=torch.Generator().manual_seed(1))
    concept = learn_concept(base, [image], "horse", LearnConfig(steps=3, lr=0.05))
    assert concept.base_model == base.fingerprint and len(concept.attention) == 2
    personal = base.with_concept(concept)
    # onnxruntime: other prompts bit-identical, the token's prompt changed
    assert torch.equal(personal.text_encoder.encode(OTHER), base.text_encoder.encode(OTHER))
    with_token = personal.text_encoder.encode(["a <v1> horse"])
    assert not torch.equal(with_token, base.text_encoder.encode(["a <v1> horse"]))
    # the twin (training parts) agrees
    parts = base.concepts.training_parts(base, "<v1>", 1)
    table = torch.cat([parts.base_table, concept.embedding])
    twin = parts.encode_text(parts.tokenizer(["a <v1> horse", *OTHER]), table)
    torch.testing.assert_close(twin[:1], with_token, rtol=1e-5, atol=1e-5)
    assert torch.equal(
        parts.encode_text(parts.tokenizer(OTHER), table), parts.encode_text(parts.tokenizer(OTHER), parts.base_table)
    )
