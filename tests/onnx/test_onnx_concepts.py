"""Concept tokens on sd-onnx / mvdream-onnx (gaussedit_onnx.concepts): token table, K/V overrides, training parts."""

from __future__ import annotations

import copy
import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch
from onnx import helper, numpy_helper

from gaussedit.concepts import Concept, ConceptTrainingParts
from gaussedit.errors import ConfigError
from gaussedit.protocols import ConceptSupport
from gaussedit_onnx.concepts import (
    OnnxConceptSupport,
    export_fingerprint,
    find_cross_attention_projections,
    find_token_embedding,
    module_path,
)
from gaussedit_onnx.layout import find_export
from gaussedit_onnx.models import MVDreamOnnxConfig, OnnxModelConfig, load_onnx_model
from gaussedit_onnx.twin import OnnxTwin

from onnx_helpers import ring_cameras

TOKEN = "<v1>"
TO_K = "mid_block.attentions.0.transformer_blocks.0.attn2.to_k"
TO_V = "mid_block.attentions.0.transformer_blocks.0.attn2.to_v"
WITHOUT = ["", "a red horse", "a photo of a cat on a stone"]
WITH = [f"a {TOKEN} horse", TOKEN, f"a photo of a {TOKEN} on a stone"]


def load(folder: Path | str, **kw):
    return load_onnx_model(OnnxModelConfig(path=str(folder), resolution=(64, 64), **kw))


def make_concept(model, *, seed: int = 0, attention: dict | None = None, token: str = TOKEN) -> Concept:
    row = torch.randn(1, 32, generator=torch.Generator().manual_seed(seed)) * 5.0
    return Concept(token, row, category="horse", attention=attention or {}, base_model=model.fingerprint)


def modified_weights(pipe, scale: float = 0.5, seed: int = 1) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    attn2 = pipe.unet.mid_block.attentions[0].transformer_blocks[0].attn2
    return {
        TO_K: attn2.to_k.weight.detach() + scale * torch.randn(32, 32, generator=g),
        TO_V: attn2.to_v.weight.detach() + scale * torch.randn(32, 32, generator=g),
    }


def torch_unet_with(pipe, weights: dict[str, torch.Tensor]) -> torch.nn.Module:
    unet = copy.deepcopy(pipe.unet)
    state = unet.state_dict()
    state.update({f"{path}.weight": w for path, w in weights.items()})
    unet.load_state_dict(state)
    return unet.eval()


def latents(n: int = 2, seed: int = 3) -> torch.Tensor:
    return torch.randn(n, 4, 8, 8, generator=torch.Generator().manual_seed(seed))


def copy_export(pipe, tmp_path: Path) -> Path:
    return Path(shutil.copytree(pipe.folder, tmp_path / "model"))


# ---------------------------------------------------------------------------------------------- token table
@pytest.mark.parametrize("layout", ["diffusers", "optimum"])
def test_token_changes_only_prompts_with_it_in_onnxruntime_and_twin(tiny_export, layout) -> None:
    pipe = tiny_export(layout=layout)
    base = load(pipe.folder)
    ids_dtype = base.text_encoder.session.inputs["input_ids"].dtype
    assert ids_dtype == (np.int32 if layout == "diffusers" else np.int64)
    assert isinstance(base.concepts, OnnxConceptSupport) and isinstance(base.concepts, ConceptSupport)
    vocab = base.text_encoder.tokenizer.vocab_size
    concept = make_concept(base)
    model = base.with_concept(concept)

    assert model.concept is concept and base.concept is None
    assert model.fingerprint == base.fingerprint and model.codec is base.codec and model.concepts is base.concepts
    assert model.denoiser is base.denoiser  # no attention weights: the same UNet
    assert model.name == f"{base.name}+{TOKEN}" and model.text_encoder is not base.text_encoder
    assert base.text_encoder.tokenizer.vocab_size == vocab  # the base tokenizer is untouched
    assert model.text_encoder.tokenizer.tokenizer.token_to_id(TOKEN) == vocab

    # onnxruntime: bit-identical without the token, changed with it
    assert torch.equal(model.text_encoder.encode(WITHOUT), base.text_encoder.encode(WITHOUT))
    ort_with = model.text_encoder.encode(WITH)
    assert (ort_with - base.text_encoder.encode(WITH)).abs().amax(dim=(1, 2)).min() > 1e-3

    # the twin with the extended table: the same
    parts = base.concepts.training_parts(base, TOKEN, 1)
    table = torch.cat([parts.base_table, concept.embedding])
    ids_without, ids_with = parts.tokenizer(WITHOUT), parts.tokenizer(WITH)
    assert (ids_with == vocab).any(dim=1).all() and not (ids_without == vocab).any()
    assert torch.equal(parts.encode_text(ids_without, table), parts.encode_text(ids_without, parts.base_table))
    twin_with = parts.encode_text(ids_with, table)
    base_ids = base.text_encoder.tokenizer(WITH)
    assert (twin_with - parts.encode_text(base_ids, parts.base_table)).abs().amax(dim=(1, 2)).min() > 1e-3
    # onnxruntime with the concept equals the twin
    torch.testing.assert_close(twin_with, ort_with, rtol=0, atol=1e-5)


def test_find_token_embedding_by_structure_and_its_error(tiny_export) -> None:
    pipe = tiny_export(layout="diffusers")
    assert find_token_embedding(onnx.load(str(pipe.folder / "text_encoder" / "model.onnx"))) == "token_embedding.weight"
    ids = helper.make_tensor_value_info("input_ids", onnx.TensorProto.INT64, [1, 4])
    out = helper.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [1, 4])
    graph = helper.make_graph([helper.make_node("Cast", ["input_ids"], ["y"], to=onnx.TensorProto.FLOAT)], "g", [ids],
                              [out])
    with pytest.raises(ConfigError, match="Gather.*input_ids"):
        find_token_embedding(helper.make_model(graph))
    unet = onnx.load(str(pipe.folder / "unet" / "model.onnx"), load_external_data=False)
    with pytest.raises(ConfigError, match="no graph input 'input_ids'"):
        find_token_embedding(unet)


def test_concept_errors_width_vocabulary_second_concept(tiny_export) -> None:
    base = load(tiny_export(layout="diffusers").folder)
    with pytest.raises(ConfigError, match="width 16.*32"):
        base.with_concept(Concept(TOKEN, torch.randn(1, 16)))
    with pytest.raises(ConfigError, match="2 embedding rows"):
        base.with_concept(Concept(TOKEN, torch.randn(2, 32)))
    with pytest.raises(ConfigError, match="already in the vocabulary"):
        base.with_concept(Concept("<|endoftext|>", torch.randn(1, 32)))
    model = base.with_concept(make_concept(base))
    with pytest.raises(ConfigError, match="one concept at a time"):
        model.with_concept(make_concept(base, token="<v2>"))
    with pytest.raises(ConfigError, match="rows is 2"):
        base.concepts.training_parts(base, TOKEN, 2)


# ---------------------------------------------------------------------------------------------- K/V projections
def test_kv_weights_change_the_unet_like_the_torch_module(tiny_export) -> None:
    pipe = tiny_export(layout="diffusers")
    base = load(pipe.folder)
    projections = find_cross_attention_projections(
        onnx.load(str(pipe.folder / "unet" / "model.onnx"), load_external_data=False)
    )
    assert set(projections) == {TO_K, TO_V}
    assert all(p.layout == "in_out" and p.direct and (p.out_features, p.in_features) == (32, 32)
               for p in projections.values())
    weights = modified_weights(pipe)
    model = base.with_concept(make_concept(base, attention=weights))
    assert model.denoiser is not base.denoiser and model.denoiser.session is not base.denoiser.session

    cond = model.text_encoder.encode([f"a {TOKEN} horse", "a red horse"])
    noisy, ts = latents(), torch.tensor([100, 700])
    out = model.denoiser.predict_noise(noisy, ts, cond)
    base_out = base.denoiser.predict_noise(noisy, ts, cond)
    assert (out - base_out).abs().amax(dim=(1, 2, 3)).min() > 1e-3  # both prompts: the weights apply to every one
    with torch.no_grad():
        reference = torch_unet_with(pipe, weights)(noisy, ts.to(torch.float32), cond)
    torch.testing.assert_close(out, reference, rtol=1e-5, atol=1e-5)


def test_fp16_kv_weights_are_not_baked_away_by_onnxruntime(tiny_export, monkeypatch) -> None:
    pipe = tiny_export(layout="diffusers", dtype="fp16")
    base = load(pipe.folder)
    weights = modified_weights(pipe)
    model = base.with_concept(make_concept(base, attention=weights))
    cond = model.text_encoder.encode(["a red horse", f"a {TOKEN} horse"])
    noisy, ts = latents(), torch.tensor([100, 700])
    with torch.no_grad():
        reference = torch_unet_with(pipe, weights)(noisy, ts.to(torch.float32), cond)
    out = model.denoiser.predict_noise(noisy, ts, cond)
    assert float((out - reference).norm() / reference.norm()) < 1e-2
    # onnxruntime's CPU fp16 fusion turns the fp16 weights into fp32 constants: with it on, the override is lost
    monkeypatch.setattr("gaussedit_onnx.concepts.BAKING_OPTIMIZERS", ())
    with pytest.raises(ConfigError, match="did not change onnxruntime's output"):
        base.with_concept(make_concept(base, attention=weights))


def _transpose_to_k(folder: Path) -> None:
    """Rewrite the UNet so to_k reads Transpose(W (out, in)) instead of a folded Wᵀ initializer."""
    path = folder / "unet" / "model.onnx"
    model = onnx.load(str(path))
    node = next(n for n in model.graph.node if n.name.endswith("attn2/to_k/MatMul"))
    init = next(t for t in model.graph.initializer if t.name == node.input[1])
    weight = numpy_helper.to_array(init)
    model.graph.initializer.remove(init)
    model.graph.initializer.append(numpy_helper.from_array(np.ascontiguousarray(weight.T), "to_k_weight"))
    index = list(model.graph.node).index(node)
    model.graph.node.insert(index, helper.make_node("Transpose", ["to_k_weight"], ["to_k_weight_t"], name="wt",
                                                    perm=[1, 0]))
    node.input[1] = "to_k_weight_t"
    onnx.save_model(model, str(path), save_as_external_data=True, all_tensors_to_one_file=True, location="weights.pb",
                    size_threshold=0)


def test_kv_weight_behind_a_transpose_node_is_replaced(tiny_export, tmp_path) -> None:
    pipe = tiny_export(layout="diffusers")
    folder = copy_export(pipe, tmp_path)
    _transpose_to_k(folder)
    base = load(folder)
    projection = base.concepts.attention_map().projections[TO_K]
    assert projection.layout == "out_in" and not projection.direct and projection.initializer == "to_k_weight"
    weights = modified_weights(pipe)
    model = base.with_concept(make_concept(base, attention={TO_K: weights[TO_K]}))
    cond = model.text_encoder.encode(["a red horse"])
    noisy, ts = latents(1), torch.tensor([300])
    with torch.no_grad():
        reference = torch_unet_with(pipe, {TO_K: weights[TO_K]})(noisy, ts.to(torch.float32), cond)
    torch.testing.assert_close(model.denoiser.predict_noise(noisy, ts, cond), reference, rtol=1e-5, atol=1e-5)


def test_unmappable_kv_layers_are_one_error(tiny_export, tmp_path) -> None:
    pipe = tiny_export(layout="diffusers")
    base = load(pipe.folder)
    weights = modified_weights(pipe)
    bogus = {
        "up_blocks.1.attentions.0.transformer_blocks.0.attn2.to_k": weights[TO_K],
        "down_blocks.9.attentions.0.transformer_blocks.0.attn2.to_k": weights[TO_K],
        TO_V: weights[TO_V],
    }
    with pytest.raises(ConfigError, match=r"'down_blocks\.9\.attentions.*dynamo=False.*docs/concepts\.md") as info:
        base.with_concept(make_concept(base, attention=bogus))
    assert "up_blocks" not in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ConfigError, match=r"\(32, 16\).*\(32, 32\)"):
        base.with_concept(make_concept(base, attention={TO_K: torch.randn(32, 16)}))

    folder = copy_export(pipe, tmp_path)  # node names without module scopes
    path = folder / "unet" / "model.onnx"
    model = onnx.load(str(path), load_external_data=False)
    for i, node in enumerate(model.graph.node):
        node.name = f"{node.op_type}_{i}"
    onnx.save_model(model, str(path))
    renamed = load(folder)
    with pytest.raises(ConfigError, match=r"'mid_block\.attentions\.0.*attn2\.to_k'.*without module scopes.*"
                                          r"docs/concepts\.md"):
        renamed.with_concept(make_concept(renamed, attention=weights))
    assert module_path("MatMul_3") is None
    assert module_path("/unet/mid_block/attentions.0/transformer_blocks.0/attn2/to_k/MatMul") == TO_K


# ---------------------------------------------------------------------------------------------- training parts
@pytest.mark.parametrize("variant", [dict(layout="diffusers"), dict(layout="optimum", scalar_timestep=True)],
                         ids=["diffusers", "optimum-scalar-timestep"])
def test_training_parts_gradients_and_equality_with_onnxruntime(tiny_export, variant) -> None:
    pipe = tiny_export(**variant)
    base = load(pipe.folder)
    parts = base.concepts.training_parts(base, TOKEN, 1)
    assert isinstance(parts, ConceptTrainingParts)
    vocab = base.text_encoder.tokenizer.vocab_size
    assert parts.token_ids.tolist() == [vocab] and parts.base_table.shape == (vocab, 32)
    assert parts.base_table.dtype == torch.float32 and parts.tokenizer.tokenizer.token_to_id(TOKEN) == vocab
    assert parts.resolution == (64, 64) and parts.schedule["num_train_timesteps"] == 1000
    attn2 = pipe.unet.mid_block.attentions[0].transformer_blocks[0].attn2
    assert set(parts.attention) == {TO_K, TO_V}
    assert torch.equal(parts.attention[TO_K], attn2.to_k.weight.detach())
    assert torch.equal(parts.attention[TO_V], attn2.to_v.weight.detach())

    horse = base.text_encoder.tokenizer(["horse"])[0, 1]
    init = parts.init_rows("horse")
    assert init.shape == (1, 32) and torch.equal(init[0], parts.base_table[horse])

    row = init.clone().requires_grad_(True)
    cond = parts.encode_text(parts.tokenizer([f"a {TOKEN} horse", "a red horse"]), torch.cat([parts.base_table, row]))
    cond[0].square().sum().backward()
    assert torch.isfinite(row.grad).all() and row.grad.abs().sum() > 0

    weights = {path: w.clone().requires_grad_(True) for path, w in parts.attention.items()}
    noisy, ts = latents(), torch.tensor([700, 100])
    eps = parts.predict_noise(noisy, ts, cond.detach(), weights)
    eps.square().sum().backward()
    for w in weights.values():
        assert torch.isfinite(w.grad).all() and w.grad.abs().sum() > 0

    with torch.no_grad():
        eps = parts.predict_noise(noisy, ts, cond, parts.attention)
    torch.testing.assert_close(eps, base.denoiser.predict_noise(noisy, ts, cond.detach()), rtol=1e-5, atol=1e-5)

    images = torch.rand(1, 3, 64, 64) * 2 - 1
    encoded = parts.encode_images(images.requires_grad_(True))
    assert encoded.shape == (1, 4, 8, 8) and not encoded.requires_grad
    assert base.concepts.training_parts(base, TOKEN, 1).attention.keys() == parts.attention.keys()  # twins cached


# ---------------------------------------------------------------------------------------------- twin overrides
def test_twin_overrides_replace_initializers_for_one_call(tiny_export) -> None:
    model = onnx.load(str(tiny_export(layout="diffusers").folder / "text_encoder" / "model.onnx"))
    twin = OnnxTwin(model, name="text_encoder")
    stored = twin.get_initializer("token_embedding.weight").detach().clone()
    ids = torch.tensor([[586, 5, 588, 587]], dtype=torch.int32)
    plain = torch.tensor([[586, 5, 6, 587]], dtype=torch.int32)
    before = twin.run({"input_ids": plain})["last_hidden_state"]
    row = torch.randn(1, 32, requires_grad=True)
    table = torch.cat([stored, row])
    out = twin.run({"input_ids": ids}, overrides={"token_embedding.weight": table})["last_hidden_state"]
    (out * torch.randn(out.shape, generator=torch.Generator().manual_seed(0))).sum().backward()
    assert row.grad is not None and row.grad.abs().sum() > 0
    assert torch.equal(twin.get_initializer("token_embedding.weight"), stored)
    assert torch.equal(twin.run({"input_ids": plain})["last_hidden_state"], before)
    with pytest.raises(ConfigError, match="no initializer"):
        twin.run({"input_ids": plain}, overrides={"nope": table})
    with pytest.raises(ConfigError, match="same rank"):
        twin.run({"input_ids": plain}, overrides={"token_embedding.weight": table[0]})


# ---------------------------------------------------------------------------------------------- fingerprint, MVDream
def test_fingerprint_stable_and_sensitive_to_weights(tiny_export, tmp_path) -> None:
    pipe = tiny_export(layout="optimum")
    first, second = load(pipe.folder), load(pipe.folder)
    assert len(first.fingerprint) == 16 and first.fingerprint == second.fingerprint
    folder = copy_export(pipe, tmp_path)
    assert export_fingerprint(find_export(folder)) == first.fingerprint  # a copy is the same export
    weights = folder / "unet" / "model.onnx_data"
    data = bytearray(weights.read_bytes())
    data[len(data) // 2] ^= 0xFF
    weights.write_bytes(bytes(data))
    assert export_fingerprint(find_export(folder)) != first.fingerprint
    other = tiny_export(layout="diffusers")
    assert export_fingerprint(find_export(other.folder)) != first.fingerprint


def test_mvdream_takes_concepts(tiny_export) -> None:
    pipe = tiny_export(layout="diffusers", multiview=True)
    base = load_onnx_model(MVDreamOnnxConfig(path=str(pipe.folder), resolution=(64, 64)), multiview=True,
                           what="mvdream-onnx")
    assert isinstance(base.concepts, OnnxConceptSupport) and base.fingerprint
    model = base.with_concept(make_concept(base, attention=modified_weights(pipe)))
    cond = model.text_encoder.encode([f"a {TOKEN} horse"] * 4)
    noisy, ts = latents(4), torch.full((4,), 500)
    context = {"object_center": torch.zeros(3), "object_rotation": torch.eye(3), "up_axis": "+z"}
    kwargs = dict(cameras=ring_cameras(4), context=context)
    out = model.denoiser.predict_noise(noisy, ts, cond, **kwargs)
    assert (out - base.denoiser.predict_noise(noisy, ts, cond, **kwargs)).abs().max() > 1e-3
    with pytest.raises(ConfigError, match="camera-conditioned"):
        base.concepts.training_parts(base, TOKEN, 1)
