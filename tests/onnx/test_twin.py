"""The torch twin of ONNX graphs (gaussedit_onnx.twin) against onnxruntime and torch originals, on small SD-like
modules (UNet block, CLIP-like text encoder, VAE-encoder-like sampler) exported at test time with the legacy
TorchScript exporter (opset 17, as diffusers / optimum do). The per-op semantics: test_twin_ops.py.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F
from onnx import TensorProto as TP
from onnx_helpers import export

from gaussedit.errors import ConfigError
import gaussedit_onnx.twin as twin_module
from gaussedit_onnx.ops import OPS
from gaussedit_onnx.twin import OnnxTwin, TwinMismatchError, relative_difference
from gaussedit_onnx.twin_check import check_twin


# ---------------------------------------------------------------------------------------------------- tiny UNet


class TinyUNet(nn.Module):
    """An SD-UNet-like block: timestep embedding, resnet, stride-2 down, self/cross attention, GEGLU, up, skip."""

    def __init__(self, ch: int = 8, ctx_dim: int = 12, heads: int = 2) -> None:
        super().__init__()
        self.ch, self.heads = ch, heads
        self.time1, self.time2 = nn.Linear(ch, 16), nn.Linear(16, ch)
        self.conv_in = nn.Conv2d(4, ch, 3, padding=1)
        self.norm1 = nn.GroupNorm(4, ch)
        self.conv1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.down = nn.Conv2d(ch, ch, 3, stride=2, padding=1)
        self.ln0 = nn.LayerNorm(ch)
        self.self_qkv = nn.Linear(ch, 3 * ch, bias=False)
        self.ln1 = nn.LayerNorm(ch)
        self.to_q = nn.Linear(ch, ch, bias=False)
        self.to_k = nn.Linear(ctx_dim, ch, bias=False)
        self.to_v = nn.Linear(ctx_dim, ch, bias=False)
        self.to_out = nn.Linear(ch, ch)
        self.ln2 = nn.LayerNorm(ch)
        self.ff_in, self.ff_out = nn.Linear(ch, 4 * ch), nn.Linear(2 * ch, ch)
        self.up = nn.Conv2d(2 * ch, ch, 3, padding=1)
        self.norm_out = nn.GroupNorm(4, ch)
        self.conv_out = nn.Conv2d(ch, 4, 3, padding=1)

    def heads_first(self, x: torch.Tensor) -> torch.Tensor:
        b, n, c = x.shape
        return x.reshape(b, n, self.heads, c // self.heads).transpose(1, 2)

    def forward(self, sample: torch.Tensor, timestep: torch.Tensor, encoder_hidden_states: torch.Tensor
                ) -> torch.Tensor:
        b = sample.shape[0]
        half = self.ch // 2
        exponent = -math.log(10000.0) * torch.arange(half, dtype=torch.float32) / half
        emb = timestep.expand(b)[:, None].float() * torch.exp(exponent)[None, :]
        emb = torch.cat([torch.sin(emb), torch.cos(emb)], dim=-1)
        emb = torch.cat([emb[:, half:], emb[:, :half]], dim=-1).to(sample.dtype)  # flip_sin_to_cos
        temb = self.time2(F.silu(self.time1(emb)))

        h = self.conv_in(sample)
        skip = h
        h = self.conv1(F.silu(self.norm1(h))) + temb[:, :, None, None]
        h = self.down(h)
        _, c, hh, ww = h.shape
        x = h.permute(0, 2, 3, 1).reshape(b, hh * ww, c)
        q, k, v = (self.heads_first(t) for t in self.self_qkv(self.ln0(x)).chunk(3, dim=-1))
        x = x + F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, -1, c)
        q = self.heads_first(self.to_q(self.ln1(x)))
        k = self.heads_first(self.to_k(encoder_hidden_states))
        v = self.heads_first(self.to_v(encoder_hidden_states))
        attn = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(c // self.heads), dim=-1)
        x = x + self.to_out((attn @ v).transpose(1, 2).reshape(b, -1, c))
        a, g = self.ff_in(self.ln2(x)).chunk(2, dim=-1)
        x = x + self.ff_out(a * F.gelu(g))
        x = F.gelu(x, approximate="tanh")
        h = x.reshape(b, hh, ww, c).permute(0, 3, 1, 2)
        h = F.interpolate(h, scale_factor=2.0, mode="nearest")
        h = self.up(torch.cat([h, skip], dim=1))
        return self.conv_out(F.silu(self.norm_out(h)))


def unet_inputs(batch: int, ts_dtype: torch.dtype, seed: int = 0, dtype: torch.dtype = torch.float32
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    sample = torch.randn(batch, 4, 8, 8, generator=g).to(dtype)
    timestep = torch.tensor([417], dtype=ts_dtype) if ts_dtype == torch.int64 else torch.tensor([417.0], dtype=dtype)
    context = torch.randn(batch, 5, 12, generator=g).to(dtype)
    return sample, timestep, context


UNET_IO = dict(input_names=["sample", "timestep", "encoder_hidden_states"], output_names=["out_sample"],
               dynamic_axes={"sample": {0: "batch"}, "encoder_hidden_states": {0: "batch"},
                             "out_sample": {0: "batch"}})


@pytest.fixture(scope="module", params=[torch.float32, torch.int64], ids=["float-timestep", "int64-timestep"])
def unet(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> tuple[nn.Module, Path, Any]:
    torch.manual_seed(0)
    module = TinyUNet().eval()
    path = export(module, unet_inputs(2, request.param), tmp_path_factory.mktemp("unet") / "unet.onnx", **UNET_IO)
    return module, path, request.param


@pytest.fixture(scope="module")
def unet_fp32(tmp_path_factory: pytest.TempPathFactory) -> tuple[nn.Module, Path]:
    """The UNet block with a float timestep (for the tests that need one export only)."""
    torch.manual_seed(0)
    module = TinyUNet().eval()
    path = export(module, unet_inputs(2, torch.float32), tmp_path_factory.mktemp("unet") / "unet.onnx", **UNET_IO)
    return module, path


def feeds_of(names: list[str], tensors: tuple[torch.Tensor, ...]) -> dict[str, np.ndarray]:
    return {n: t.numpy() for n, t in zip(names, tensors)}


def test_unet_twin_matches_onnxruntime_torch_and_gradients(unet: tuple[nn.Module, Path, Any]) -> None:
    module, path, ts_dtype = unet
    model = onnx.load(str(path))
    ops = {n.op_type for n in model.graph.node}
    assert {"InstanceNormalization", "Resize", "Softmax", "LayerNormalization", "Erf", "Tanh", "Sin", "Cos"} <= ops
    twin = OnnxTwin(model, name="unet")
    assert twin.input_names == UNET_IO["input_names"] and twin.output_names == ["out_sample"]
    inputs = unet_inputs(3, ts_dtype, seed=1)  # a batch size the export did not see
    assert check_twin(twin, path, feeds_of(twin.input_names, inputs), rtol=1e-5) <= 1e-5

    sample, timestep, context = (t.clone() for t in inputs)
    sample.requires_grad_(True)
    context.requires_grad_(True)
    (out,) = twin(sample, timestep, encoder_hidden_states=context)
    weights = torch.randn(out.shape, generator=torch.Generator().manual_seed(5))
    (out * weights).sum().backward()

    ref_sample, ref_context = inputs[0].clone().requires_grad_(True), inputs[2].clone().requires_grad_(True)
    ref = module(ref_sample, inputs[1], ref_context)
    (ref * weights).sum().backward()
    assert relative_difference(out, ref) <= 1e-5
    assert relative_difference(sample.grad, ref_sample.grad) <= 1e-5
    assert relative_difference(context.grad, ref_context.grad) <= 1e-5


def test_unet_fp16_export_evaluates_in_float32(tmp_path: Path) -> None:
    torch.manual_seed(0)
    module = TinyUNet().eval().half()
    path = export(module, unet_inputs(2, torch.float32, dtype=torch.float16), tmp_path / "unet16.onnx", **UNET_IO)
    model = onnx.load(str(path))
    assert any(i.data_type == TP.FLOAT16 for i in model.graph.initializer)
    assert any(n.op_type == "Cast" and n.attribute[0].i == TP.FLOAT16 for n in model.graph.node)
    twin = OnnxTwin(model, name="unet16", compute_dtype=torch.float32)
    assert all(p.dtype == torch.float32 for p in twin.parameters())
    feeds = feeds_of(twin.input_names, unet_inputs(2, torch.float32, seed=3, dtype=torch.float16))
    (out,) = twin(**feeds)
    assert out.dtype == torch.float32
    assert check_twin(twin, model, feeds, rtol=1e-2) <= 1e-2


def test_mismatch_names_the_first_wrong_node(unet_fp32: tuple[nn.Module, Path]) -> None:
    _, path = unet_fp32
    model = onnx.load(str(path))

    def wrong_sigmoid(node: Any, inputs: list[Any], ctx: Any) -> list[torch.Tensor]:
        return [torch.sigmoid(inputs[0]) * 1.1]

    twin = OnnxTwin(model, name="unet", ops={**OPS, "Sigmoid": wrong_sigmoid})
    first_sigmoid = next(n.name for n in model.graph.node if n.op_type == "Sigmoid")
    with pytest.raises(TwinMismatchError, match="Sigmoid") as info:
        check_twin(twin, path, feeds_of(twin.input_names, unet_inputs(2, torch.float32)), rtol=1e-5)
    message = str(info.value)
    assert repr(first_sigmoid) in message and "\n" not in message
    assert "0.1 on onnxruntime's own inputs" in message  # the node itself is wrong by 10 %, not rounding


def test_initializers_set_get_and_trainable(unet_fp32: tuple[nn.Module, Path]) -> None:
    module, path = unet_fp32
    model = onnx.load(str(path))
    inputs = unet_inputs(2, torch.float32, seed=2)
    twin = OnnxTwin(model)
    names = twin.initializer_names()
    assert "conv_out.bias" in names and "conv_out.weight" in names
    assert all(not p.requires_grad for p in twin.parameters())
    (before,) = twin(*inputs)
    bias = twin.get_initializer("conv_out.bias")
    twin.set_initializer("conv_out.bias", bias.detach() + 1.0)
    (after,) = twin(*inputs)
    torch.testing.assert_close(after, before + 1.0, rtol=0, atol=1e-5)
    with pytest.raises(ConfigError, match="shape"):
        twin.set_initializer("conv_out.bias", np.zeros(3, dtype=np.float32))
    with pytest.raises(ConfigError, match="initializer_names"):
        twin.get_initializer("no.such.weight")

    trainable = OnnxTwin(model, trainable=True)
    assert all(p.requires_grad for p in trainable.params.values())
    (out,) = trainable(*inputs)
    out.square().mean().backward()
    module.zero_grad()
    module(*inputs).square().mean().backward()
    grad = trainable.get_initializer("conv_out.weight").grad
    assert grad is not None
    assert relative_difference(grad, module.conv_out.weight.grad) <= 1e-5


def test_inputs_are_checked(unet_fp32: tuple[nn.Module, Path]) -> None:
    _, path = unet_fp32
    twin = OnnxTwin(onnx.load(str(path)))
    sample, timestep, context = unet_inputs(1, torch.float32)
    with pytest.raises(ConfigError, match="missing input.*encoder_hidden_states"):
        twin(sample, timestep)
    with pytest.raises(ConfigError, match="unknown input"):
        twin(sample, timestep, context, text_embeds=context)
    with pytest.raises(ConfigError, match="both by position and by keyword"):
        twin(sample, timestep, context, sample=sample)
    (by_numpy,) = twin(sample.numpy(), timestep.numpy(), context.numpy())
    (by_tensor,) = twin(encoder_hidden_states=context, timestep=timestep, sample=sample)
    assert torch.equal(by_numpy, by_tensor)


# ---------------------------------------------------------------------------------------------------- tiny CLIP


class TinyCLIP(nn.Module):
    """A CLIP-like text encoder: token + position embeddings, causal self-attention, quick-GELU MLP, pooled EOS."""

    def __init__(self, mask_style: str, vocab: int = 50, dim: int = 16, max_pos: int = 12, heads: int = 2) -> None:
        super().__init__()
        self.mask_style, self.heads = mask_style, heads
        self.tok, self.pos = nn.Embedding(vocab, dim), nn.Embedding(max_pos, dim)
        self.register_buffer("position_ids", torch.arange(max_pos)[None], persistent=False)
        self.ln1, self.ln2, self.final = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv, self.proj = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        self.fc1, self.fc2 = nn.Linear(dim, 4 * dim), nn.Linear(4 * dim, dim)

    def causal_mask(self, t: int, dtype: torch.dtype) -> torch.Tensor:
        if self.mask_style == "triu":
            return torch.full((t, t), float("-inf")).triu(1)
        mask = torch.full((t, t), torch.finfo(dtype).min)  # transformers' _make_causal_mask
        cond = torch.arange(mask.size(-1))
        return mask.masked_fill(cond < (cond + 1).view(mask.size(-1), 1), 0)

    def forward(self, input_ids: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, t = input_ids.shape
        x = self.tok(input_ids) + self.pos(self.position_ids[:, :t])
        mask = self.causal_mask(t, x.dtype)[None, None].expand(b, 1, t, t)
        d = x.shape[-1] // self.heads
        q, k, v = (z.reshape(b, t, self.heads, d).transpose(1, 2) for z in self.qkv(self.ln1(x)).chunk(3, dim=-1))
        w = torch.softmax(q @ k.transpose(-1, -2) * d**-0.5 + mask, dim=-1)
        x = x + self.proj((w @ v).transpose(1, 2).reshape(b, t, -1))
        h = self.fc1(self.ln2(x))
        x = x + self.fc2(h * torch.sigmoid(1.702 * h))
        last = self.final(x)
        pooled = last[torch.arange(b), input_ids.to(torch.int).argmax(dim=-1)]
        return last, pooled


@pytest.mark.parametrize(("ids_dtype", "mask_style"), [(torch.int64, "triu"), (torch.int32, "finfo")])
def test_clip_text_encoder(tmp_path: Path, ids_dtype: torch.dtype, mask_style: str) -> None:
    torch.manual_seed(0)
    module = TinyCLIP(mask_style).eval()
    ids = torch.tensor([[1, 7, 3, 49, 0, 0], [1, 5, 49, 0, 0, 0]], dtype=ids_dtype)
    path = export(module, (ids,), tmp_path / "clip.onnx", ["input_ids"], ["last_hidden_state", "pooler_output"],
                  {"input_ids": {0: "batch", 1: "sequence"}, "last_hidden_state": {0: "batch", 1: "sequence"},
                   "pooler_output": {0: "batch"}})
    twin = OnnxTwin(onnx.load(str(path)), name="text_encoder", trainable=True)
    assert twin.find_nodes("Gather", input_name="input_ids"), "the token-embedding Gather reads input_ids"
    test_ids = torch.tensor([[1, 9, 4, 4, 49, 0, 0, 0], [1, 2, 3, 49, 0, 0, 0, 0], [1, 49, 0, 0, 0, 0, 0, 0]],
                            dtype=ids_dtype)
    assert check_twin(twin, path, {"input_ids": test_ids.numpy()}, rtol=1e-5) <= 1e-5
    last, pooled = twin(test_ids)
    ref_last, ref_pooled = module(test_ids)
    assert relative_difference(last, ref_last) <= 1e-5 and relative_difference(pooled, ref_pooled) <= 1e-5
    (last.sum() + pooled.square().sum()).backward()
    (ref_last.sum() + ref_pooled.square().sum()).backward()
    token_weight = next(n for n in twin.initializer_names() if "tok" in n)
    assert relative_difference(twin.get_initializer(token_weight).grad, module.tok.weight.grad) <= 1e-5


# ---------------------------------------------------------------------------------------------------- tiny VAE


class TinyVAEEncoder(nn.Module):
    """Encoder whose export samples the posterior in the graph, as diffusers' VAE-encoder export does."""

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 8, 3, stride=2, padding=1)
        self.norm = nn.GroupNorm(2, 8)
        self.conv2 = nn.Conv2d(8, 8, 3, padding=1)

    def moments(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, logvar = self.conv2(F.silu(self.norm(self.conv1(x)))).chunk(2, dim=1)
        return mean, logvar.clamp(-30.0, 20.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean, logvar = self.moments(x)
        return mean + torch.exp(0.5 * logvar) * torch.randn_like(mean)


def test_vae_encoder_sampling_gives_the_mean(tmp_path: Path) -> None:
    torch.manual_seed(0)
    module = TinyVAEEncoder().eval()
    path = export(module, (torch.randn(1, 3, 16, 16),), tmp_path / "vae_encoder.onnx", ["sample"], ["latent_sample"],
                  {"sample": {0: "batch"}, "latent_sample": {0: "batch"}})
    model = onnx.load(str(path))
    assert any(n.op_type == "RandomNormalLike" for n in model.graph.node)
    twin = OnnxTwin(model, name="vae_encoder")
    x = torch.randn(2, 3, 16, 16, generator=torch.Generator().manual_seed(1))
    values = twin.run({"sample": x}, keep_all=True)
    final = next(n for n in twin.nodes if twin.output_names[0] in n.outputs)
    assert final.op_type == "Add"
    assert torch.equal(values[twin.output_names[0]], values[final.inputs[0]])  # mean + std * 0, exactly
    with torch.no_grad():
        assert relative_difference(values[twin.output_names[0]], module.moments(x)[0]) <= 1e-6
    before = model.SerializeToString()
    assert check_twin(twin, model, {"sample": x.numpy()}, rtol=1e-5) <= 1e-5  # onnxruntime's copy derandomized
    assert check_twin(twin, path, {"sample": x.numpy()}, rtol=1e-5) <= 1e-5
    assert model.SerializeToString() == before


def test_check_twin_of_a_model_too_large_for_one_protobuf(unet_fp32: tuple[nn.Module, Path],
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """Above the protobuf limit, onnxruntime's edited copies go through a temporary file with external data."""
    _, path = unet_fp32
    model = onnx.load(str(path))
    before = model.SerializeToString()
    monkeypatch.setattr(twin_module, "_PROTOBUF_LIMIT", 0)
    feeds = feeds_of(UNET_IO["input_names"], unet_inputs(2, torch.float32, seed=4))
    wrong = OnnxTwin(model, ops={**OPS, "Erf": lambda node, inputs, ctx: [torch.erf(inputs[0]) + 0.01]})
    with pytest.raises(TwinMismatchError, match=r"\(Erf\)"):
        check_twin(wrong, model, feeds, rtol=1e-5)
    assert model.SerializeToString() == before
