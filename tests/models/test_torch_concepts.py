"""Concept tokens on torch-module models: fingerprint, applying a concept (token rows and K/V weights through
functional_call, the modules untouched), and the differentiable training parts."""

from __future__ import annotations

import copy

import pytest
import torch

from gaussedit.concepts import Concept
from gaussedit.errors import ConfigError
from gaussedit.models.tiny import TinyTextEncoder, TinyUNet, TinyVAEDecoder, TinyVAEEncoder, write_tiny_clip_tokenizer
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit.models.torch_modules import (
    ModuleDenoiser,
    TorchConceptSupport,
    TorchModules,
    diffusion_model_from_modules,
    modules_fingerprint,
)
from gaussedit.protocols import ConceptSupport

ATTN2 = "mid_block.attentions.0.transformer_blocks.0.attn2"
D = 32


@pytest.fixture(scope="module")
def tokenizer(tmp_path_factory: pytest.TempPathFactory):
    return load_clip_tokenizer(write_tiny_clip_tokenizer(tmp_path_factory.mktemp("tok") / "tokenizer"))


def tiny_modules(tokenizer, **overrides) -> TorchModules:
    values = dict(
        unet=TinyUNet(),
        text_encoder=TinyTextEncoder(tokenizer.vocab_size),
        tokenizer=tokenizer,
        vae_encoder=TinyVAEEncoder(),
        vae_decoder=TinyVAEDecoder(),
        resolution=(64, 64),
        name="tiny",
    )
    values.update(overrides)
    return TorchModules(**values)


@pytest.fixture(scope="module")
def model(tokenizer):
    return diffusion_model_from_modules(tiny_modules(tokenizer))


def rand(*shape: int, seed: int = 0, scale: float = 1.0) -> torch.Tensor:
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed)) * scale


def kv_weights(seed: int = 1) -> dict[str, torch.Tensor]:
    return {f"{ATTN2}.to_k": rand(D, D, seed=seed, scale=0.5), f"{ATTN2}.to_v": rand(D, D, seed=seed + 1, scale=0.5)}


def a_concept(model, **overrides) -> Concept:
    values = dict(token="<v1>", embedding=rand(1, D, seed=7, scale=5.0), category="horse", base_model=model.fingerprint)
    values.update(overrides)
    return Concept(**values)


def test_fingerprint_is_stable_and_follows_the_weights(tokenizer, model) -> None:
    assert len(model.fingerprint) == 16 and int(model.fingerprint, 16) >= 0
    assert diffusion_model_from_modules(tiny_modules(tokenizer)).fingerprint == model.fingerprint  # same seeds
    changed = tiny_modules(tokenizer)
    with torch.no_grad():
        changed.vae_decoder.conv_out.bias[0] += 1e-3
    assert modules_fingerprint(changed) != model.fingerprint
    given = diffusion_model_from_modules(tiny_modules(tokenizer, fingerprint="export-hash"))
    assert given.fingerprint == "export-hash"
    assert isinstance(model.concepts, TorchConceptSupport) and isinstance(model.concepts, ConceptSupport)
    no_module = diffusion_model_from_modules(tiny_modules(tokenizer, text_encoder=lambda ids: torch.zeros(1, 77, D)))
    assert no_module.concepts is None


def test_token_changes_only_prompts_that_have_it(model) -> None:
    concept = a_concept(model)
    with_token = model.with_concept(concept)
    assert with_token.name == "tiny+<v1>" and with_token.concept is concept and model.concept is None
    assert with_token.fingerprint == model.fingerprint and with_token.denoiser is model.denoiser  # no K/V weights
    plain = ["a red horse", "", "photo of a dog on a stone"]
    assert torch.equal(with_token.text_encoder.encode(plain), model.text_encoder.encode(plain))  # bit-identical
    prompt = ["a <v1> horse"]
    assert not torch.allclose(with_token.text_encoder.encode(prompt), model.text_encoder.encode(prompt))
    assert model.text_encoder.tokenizer.tokenizer.token_to_id("<v1>") is None  # the base tokenizer is untouched
    # the same as a text encoder whose table really has the extra row
    module = model.text_encoder.module
    V = module.token_embedding.weight.shape[0]
    ids = with_token.text_encoder.tokenizer(prompt)
    assert int(ids[0, 2]) == V and len(set(ids[0].tolist()) & {V}) == 1
    resized = TinyTextEncoder(V + 1)
    state = dict(module.state_dict())
    state["token_embedding.weight"] = torch.cat([state["token_embedding.weight"], concept.embedding])
    resized.load_state_dict(state)
    assert torch.equal(with_token.text_encoder.encode(prompt), resized(ids)[0])


def test_kv_weights_change_the_unet_like_loaded_weights(model) -> None:
    concept = a_concept(model, attention=kv_weights())
    applied = model.with_concept(concept)
    noisy = rand(2, 4, 8, 8, seed=3)
    t = torch.tensor([10, 500])
    cond = model.text_encoder.encode(["a red horse", "a cube"])
    with torch.no_grad():
        base = model.denoiser.predict_noise(noisy, t, cond)
        eps = applied.denoiser.predict_noise(noisy, t, cond)
        again = model.denoiser.predict_noise(noisy, t, cond)
        loaded = copy.deepcopy(model.denoiser.unet)
        for path, w in concept.attention.items():
            loaded.get_submodule(path).weight.copy_(w)
        reference = ModuleDenoiser(loaded, alphas_cumprod=model.denoiser.alphas_cumprod).predict_noise(noisy, t, cond)
    assert not torch.allclose(eps, base, atol=1e-4)
    assert torch.equal(again, base)  # the base model's UNet is untouched
    assert torch.equal(eps, reference)


@pytest.mark.parametrize(
    "change, needle",
    [
        ("unknown-layer", "attention layer 'mid_block.attentions.0.transformer_blocks.0.attn9.to_k' is not a module"),
        ("shape", "attention layer 'mid_block.attentions.0.transformer_blocks.0.attn2.to_v' has shape (16, 32)"),
        ("rows", "has 2 embedding rows"),
        ("width", "16-channel embeddings"),
        ("known-token", "is already in 'tiny''s vocabulary"),
        ("twice", "already has concept '<v1>'"),
    ],
)
def test_apply_errors(model, change: str, needle: str) -> None:
    overrides = {}
    if change == "unknown-layer":
        overrides["attention"] = {f"{ATTN2}.to_k": rand(D, D), ATTN2.replace("attn2", "attn9") + ".to_k": rand(D, D)}
    elif change == "shape":
        overrides["attention"] = {f"{ATTN2}.to_k": rand(D, D), f"{ATTN2}.to_v": rand(16, D)}
    elif change == "rows":
        overrides["embedding"] = rand(2, D)
    elif change == "width":
        overrides["embedding"] = rand(1, 16)
    elif change == "known-token":
        overrides["token"] = "<|endoftext|>"
    target = model.with_concept(a_concept(model)) if change == "twice" else model
    with pytest.raises(ConfigError) as exc:
        target.with_concept(a_concept(model, **overrides))
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_training_parts_are_consistent_and_differentiable(model) -> None:
    parts = model.concepts.training_parts(model, "<v1>", 1)
    weight = model.text_encoder.module.token_embedding.weight
    V = weight.shape[0]
    assert parts.token_ids.tolist() == [V] and parts.tokenizer.tokenizer.token_to_id("<v1>") == V
    assert torch.equal(parts.base_table, weight.detach()) and parts.base_table.shape == (V, D)
    assert sorted(parts.attention) == [f"{ATTN2}.to_k", f"{ATTN2}.to_v"]
    assert all(w.shape == (D, D) and not w.requires_grad for w in parts.attention.values())
    assert parts.resolution == (64, 64) and parts.schedule["num_train_timesteps"] == 1000
    horse = model.text_encoder.tokenizer.tokenizer.token_to_id("horse</w>")
    assert torch.equal(parts.init_rows("horse"), weight.detach()[[horse]])
    pieces = model.text_encoder.tokenizer.tokenizer.encode("zebra", special_tokens=False)
    ids = [i for i, m in zip(pieces.ids, pieces.mask) if m]
    assert len(ids) > 1 and torch.allclose(parts.init_rows("zebra"), weight.detach()[ids].mean(0, keepdim=True))
    images = torch.rand(1, 3, 64, 64, requires_grad=True) * 2 - 1
    latents = parts.encode_images(images)
    assert latents.shape == (1, 4, 8, 8) and not latents.requires_grad

    # the same conditioning and noise prediction as the applied concept
    concept = a_concept(model, attention=kv_weights())
    applied = model.with_concept(concept)
    prompt = ["a <v1> horse"]
    table = torch.cat([parts.base_table, concept.embedding])
    cond = parts.encode_text(parts.tokenizer(prompt), table)
    assert torch.equal(cond, applied.text_encoder.encode(prompt))
    noisy, t = rand(1, 4, 8, 8, seed=5), torch.tensor([300])
    with torch.no_grad():
        eps = parts.predict_noise(noisy, t, cond, concept.attention)
        assert torch.equal(eps, applied.denoiser.predict_noise(noisy, t, cond))

    # gradients reach the new row and the K/V weights
    row = torch.nn.Parameter(parts.init_rows("horse"))
    weights = {k: torch.nn.Parameter(v.clone()) for k, v in parts.attention.items()}
    cond = parts.encode_text(parts.tokenizer(prompt), torch.cat([parts.base_table, row]))
    parts.predict_noise(noisy, t, cond, weights).square().mean().backward()
    assert row.grad is not None and torch.isfinite(row.grad).all() and row.grad.abs().sum() > 0
    assert all(w.grad is not None and w.grad.abs().sum() > 0 for w in weights.values())
    frozen = [*model.denoiser.unet.parameters(), *model.text_encoder.module.parameters()]
    assert all(p.grad is None for p in frozen)  # the model's own parameters take no gradient


def test_training_parts_errors(tokenizer, model) -> None:
    with pytest.raises(ConfigError, match="one-row concepts"):
        model.concepts.training_parts(model, "<v1>", 2)
    with pytest.raises(ConfigError, match="already in 'tiny''s vocabulary"):
        model.concepts.training_parts(model, "<|startoftext|>", 1)
    with pytest.raises(ConfigError, match="initial word '' has no tokens"):
        model.concepts.training_parts(model, "<v1>", 1).init_rows("")
    odd = diffusion_model_from_modules(tiny_modules(tokenizer, token_embedding="embeddings.tokens"))
    with pytest.raises(ConfigError, match="has no module 'embeddings.tokens'; set TorchModules.token_embedding"):
        odd.concepts.training_parts(odd, "<v1>", 1)
    wide = diffusion_model_from_modules(tiny_modules(tokenizer, text_encoder=TinyTextEncoder(tokenizer.vocab_size + 3)))
    with pytest.raises(ConfigError, match=r"id \d+, but the embedding table has \d+ rows"):
        wide.with_concept(a_concept(wide))


def test_a_published_delta_applies_to_the_unet(tmp_path, model) -> None:
    from gaussedit.concepts.files import load_concept

    weights = kv_weights(seed=11)
    torch.save({"unet": {f"{k}.weight": w for k, w in weights.items()}, "modifier_token": {"<new1>": rand(D, seed=12)}},
               tmp_path / "delta.bin")  # fmt: skip
    applied = model.with_concept(load_concept(tmp_path, token="<v1>", category="horse"))
    assert applied.name == "tiny+<v1>"
    noisy, t = rand(1, 4, 8, 8, seed=5), torch.tensor([300])
    cond = applied.text_encoder.encode(["a <v1> horse"])
    with torch.no_grad():
        eps = applied.denoiser.predict_noise(noisy, t, cond)
        loaded = copy.deepcopy(model.denoiser.unet)
        for path, w in weights.items():
            loaded.get_submodule(path).weight.copy_(w)
        reference = ModuleDenoiser(loaded, alphas_cumprod=model.denoiser.alphas_cumprod).predict_noise(noisy, t, cond)
    assert torch.equal(eps, reference)
