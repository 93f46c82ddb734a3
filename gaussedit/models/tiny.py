"""Tiny Stable-Diffusion-shaped torch modules and CLIP tokenizer files, for tests, benchmarks and plugin authors.

They have the real models' call conventions, input/output shapes and module paths (``...attn2.to_k``), so code
written for real exports (ONNX export and loading, torch twins, concept tokens, SDS) can be exercised in
seconds without weights. Weights come from a seeded generator: the same seed builds the same bytes.

* :class:`TinyUNet`: ``forward(sample (B, 4, h, w), timestep (B,) or (), encoder_hidden_states (B, L, D)
  [, camera (B, 16)])`` -> (B, 4, h, w): conv-in, a timestep (and camera) embedding, a ResNet block, a stride-2
  downsample, a transformer block (self-attention ``attn1``, cross-attention ``attn2``, GEGLU-free GELU MLP),
  nearest upsample with a skip connection, conv-out. With ``frames`` > 1 ``attn1`` attends across the frames of
  each sample, as MVDream's multi-view attention does.
* :class:`TinyTextEncoder`: CLIP's text transformer in miniature: ``forward(input_ids (B, L))`` ->
  (last_hidden_state (B, L, D), pooler_output (B, D)); causal mask, final layer norm, pooled at the end token
  (the largest id, as CLIP's original pooling).
* :class:`TinyVAEEncoder` / :class:`TinyVAEDecoder`: 8x down/up-sampling VAE halves; the encoder returns the
  posterior moments (B, 2·4, h, w).
* :class:`OrthogonalEncoder` / :class:`OrthogonalDecoder`: a per-pixel linear map 3 -> 4 with orthonormal columns
  and its exact inverse (no resampling), for tests where the decoder must invert the encoder exactly.
* :func:`write_tiny_clip_tokenizer`: a CLIP BPE vocabulary (all 256 byte symbols, with and without ``</w>``, a
  merge chain per given word, CLIP's special tokens) as ``vocab.json`` / ``merges.txt`` / configs.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Iterable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gaussedit.models.tokenizer import bytes_to_unicode, write_clip_tokenizer_files

TINY_WORDS = (
    "a", "an", "the", "of", "on", "in", "with", "photo", "horse", "dog", "cat", "stone", "stands", "red", "blue",
    "green", "sphere", "cube", "chair", "scene", "front", "side", "back", "view", "overhead",
)  # fmt: skip
"""Words that get a single token in the tiny vocabulary (others split into byte pieces)."""


def tiny_clip_vocab(words: Iterable[str] = TINY_WORDS) -> tuple[dict[str, int], list[tuple[str, str]]]:
    """(vocab, merges) of a tiny CLIP BPE: bytes, bytes + ``</w>``, one merge chain per word, then specials."""
    symbols = list(bytes_to_unicode().values())
    tokens = symbols + [s + "</w>" for s in symbols]
    merges: list[tuple[str, str]] = []
    seen = set(tokens)
    byte_map = bytes_to_unicode()
    for word in words:
        pieces = [byte_map[b] for b in word.lower().encode("utf-8")]
        pieces[-1] += "</w>"
        current = pieces[0]
        for piece in pieces[1:]:
            merged = current + piece
            if merged not in seen:
                merges.append((current, piece))
                tokens.append(merged)
                seen.add(merged)
            current = merged
    tokens += ["<|startoftext|>", "<|endoftext|>"]
    return {t: i for i, t in enumerate(tokens)}, merges


def write_tiny_clip_tokenizer(
    folder: str | Path, *, words: Iterable[str] = TINY_WORDS, max_length: int = 77, pad_token: str = "<|endoftext|>"
) -> Path:
    """Write ``vocab.json``, ``merges.txt``, ``tokenizer_config.json`` and ``special_tokens_map.json``.

    ``pad_token`` "<|endoftext|>" is SD 1.x's choice, "!" SD 2.x's. Returns the folder.
    """
    vocab, merges = tiny_clip_vocab(words)
    return write_clip_tokenizer_files(folder, vocab, merges, max_length=max_length, pad_token=pad_token)


def seeded_(module: nn.Module, seed: int, scale: float = 1.0) -> nn.Module:
    """Re-initialise every parameter from one seeded generator (normal, std scale/sqrt(fan-in); norms at 1/0)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in module.named_parameters():
            if p.ndim == 1 and ("norm" in name or name.endswith("weight")):
                p.fill_(1.0 if name.endswith("weight") else 0.0)
            elif p.ndim == 1:
                p.copy_(torch.randn(p.shape, generator=g) * 0.02)
            else:
                fan_in = p[0].numel()
                p.copy_(torch.randn(p.shape, generator=g) * (scale / math.sqrt(fan_in)))
    return module


def timestep_embedding(timesteps: Tensor, dim: int) -> Tensor:
    """(B,) timesteps -> (B, dim) sinusoidal embedding (diffusers' ``Timesteps``, flip_sin_to_cos, shift 0)."""
    half = dim // 2
    exponent = -math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=timesteps.device) / half
    args = timesteps.to(torch.float32)[:, None] * torch.exp(exponent)[None, :]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class Attention(nn.Module):
    """diffusers-style attention: ``to_q``, ``to_k``, ``to_v``, ``to_out`` (one head per ``head_dim`` channels)."""

    def __init__(self, dim: int, context_dim: int | None = None, heads: int = 2) -> None:
        super().__init__()
        context_dim = context_dim or dim
        self.heads = heads
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(context_dim, dim, bias=False)
        self.to_v = nn.Linear(context_dim, dim, bias=False)
        self.to_out = nn.ModuleList([nn.Linear(dim, dim)])

    def forward(self, x: Tensor, context: Tensor | None = None) -> Tensor:
        context = x if context is None else context
        b, n, d = x.shape
        h = self.heads
        q = self.to_q(x).reshape(b, n, h, d // h).transpose(1, 2)
        k = self.to_k(context).reshape(b, context.shape[1], h, d // h).transpose(1, 2)
        v = self.to_v(context).reshape(b, context.shape[1], h, d // h).transpose(1, 2)
        weights = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(d // h), dim=-1)
        out = (weights @ v).transpose(1, 2).reshape(b, n, d)
        return self.to_out[0](out)


class BasicTransformerBlock(nn.Module):
    """norm1 + attn1 (self, across ``frames`` views), norm2 + attn2 (cross, to the text), norm3 + GELU MLP."""

    def __init__(self, dim: int, context_dim: int, frames: int = 1) -> None:
        super().__init__()
        self.frames = frames
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(dim), nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.attn1 = Attention(dim)
        self.attn2 = Attention(dim, context_dim)
        self.ff = nn.Sequential(nn.Linear(dim, 2 * dim), nn.GELU(), nn.Linear(2 * dim, dim))

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        b, n, d = x.shape
        f = self.frames
        h = self.norm1(x)
        if f > 1:  # multi-view self-attention: each sample's frames attend to each other
            h = self.attn1(h.reshape(b // f, f * n, d)).reshape(b, n, d)
        else:
            h = self.attn1(h)
        x = x + h
        x = x + self.attn2(self.norm2(x), context)
        return x + self.ff(self.norm3(x))


class Transformer2D(nn.Module):
    """GroupNorm, proj_in, ``transformer_blocks``, proj_out, residual (diffusers' Transformer2DModel layout)."""

    def __init__(self, dim: int, context_dim: int, groups: int, frames: int = 1) -> None:
        super().__init__()
        self.norm = nn.GroupNorm(groups, dim, eps=1e-6)
        self.proj_in = nn.Linear(dim, dim)
        self.transformer_blocks = nn.ModuleList([BasicTransformerBlock(dim, context_dim, frames)])
        self.proj_out = nn.Linear(dim, dim)

    def forward(self, x: Tensor, context: Tensor) -> Tensor:
        b, c, hh, ww = x.shape
        h = self.proj_in(self.norm(x).permute(0, 2, 3, 1).reshape(b, hh * ww, c))
        for block in self.transformer_blocks:
            h = block(h, context)
        h = self.proj_out(h).reshape(b, hh, ww, c).permute(0, 3, 1, 2)
        return x + h


class ResnetBlock(nn.Module):
    """GroupNorm-SiLU-conv twice with the time embedding added in between, plus the residual."""

    def __init__(self, dim: int, temb_dim: int, groups: int) -> None:
        super().__init__()
        self.norm1 = nn.GroupNorm(groups, dim)
        self.conv1 = nn.Conv2d(dim, dim, 3, padding=1)
        self.time_emb_proj = nn.Linear(temb_dim, dim)
        self.norm2 = nn.GroupNorm(groups, dim)
        self.conv2 = nn.Conv2d(dim, dim, 3, padding=1)

    def forward(self, x: Tensor, temb: Tensor) -> Tensor:
        h = self.conv1(F.silu(self.norm1(x)))
        h = h + self.time_emb_proj(F.silu(temb))[:, :, None, None]
        return x + self.conv2(F.silu(self.norm2(h)))


class MidBlock(nn.Module):
    def __init__(self, dim: int, temb_dim: int, context_dim: int, groups: int, frames: int) -> None:
        super().__init__()
        self.resnets = nn.ModuleList([ResnetBlock(dim, temb_dim, groups)])
        self.attentions = nn.ModuleList([Transformer2D(dim, context_dim, groups, frames)])

    def forward(self, x: Tensor, temb: Tensor, context: Tensor) -> Tensor:
        return self.attentions[0](self.resnets[0](x, temb), context)


class TinyUNet(nn.Module):
    """A UNet2DConditionModel in miniature (see the module docstring).

    Args:
        in_channels: latent channels (4).
        width: feature channels.
        context_dim: text-embedding width D.
        groups: GroupNorm groups.
        camera: add MVDream's camera input (B, 16).
        frames: views per sample for the multi-view self-attention (MVDream: 4).
        seed: weight seed.
    """

    def __init__(
        self,
        in_channels: int = 4,
        width: int = 32,
        context_dim: int = 32,
        groups: int = 8,
        *,
        camera: bool = False,
        frames: int = 1,
        seed: int = 0,
    ) -> None:
        super().__init__()
        self.width, self.frames = width, frames
        temb = 2 * width
        self.conv_in = nn.Conv2d(in_channels, width, 3, padding=1)
        self.time_embedding = nn.Sequential(nn.Linear(width, temb), nn.SiLU(), nn.Linear(temb, temb))
        self.camera_embedding = nn.Sequential(nn.Linear(16, temb), nn.SiLU(), nn.Linear(temb, temb)) if camera else None
        self.down_block = ResnetBlock(width, temb, groups)
        self.downsample = nn.Conv2d(width, width, 3, stride=2, padding=1)
        self.mid_block = MidBlock(width, temb, context_dim, groups, frames)
        self.up_conv = nn.Conv2d(2 * width, width, 3, padding=1)
        self.conv_norm_out = nn.GroupNorm(groups, width)
        self.conv_out = nn.Conv2d(width, in_channels, 3, padding=1)
        seeded_(self, seed)

    def forward(
        self, sample: Tensor, timestep: Tensor, encoder_hidden_states: Tensor, camera: Tensor | None = None
    ) -> Tensor:
        b = sample.shape[0]
        t = timestep.reshape(-1).expand(b) if timestep.numel() == 1 else timestep
        temb = self.time_embedding(timestep_embedding(t, self.width).to(sample.dtype))
        if self.camera_embedding is not None:
            if camera is None:
                raise ValueError("this UNet is camera-conditioned; pass camera (B, 16)")
            temb = temb + self.camera_embedding(camera.to(temb.dtype))
        h = self.conv_in(sample)
        skip = self.down_block(h, temb)
        h = self.mid_block(self.downsample(skip), temb, encoder_hidden_states)
        h = F.interpolate(h, scale_factor=2.0, mode="nearest")
        h = self.up_conv(torch.cat([h, skip], dim=1))
        return self.conv_out(F.silu(self.conv_norm_out(h)))


class TinyTextEncoder(nn.Module):
    """CLIP's text transformer in miniature (see the module docstring).

    Args:
        vocab_size: token ids in [0, vocab_size).
        max_length: sequence length L (position embeddings).
        dim: width D.
        seed: weight seed.
    """

    def __init__(self, vocab_size: int, max_length: int = 77, dim: int = 32, *, seed: int = 0) -> None:
        super().__init__()
        self.token_embedding = nn.Embedding(vocab_size, dim)
        self.position_embedding = nn.Embedding(max_length, dim)
        self.register_buffer("position_ids", torch.arange(max_length)[None, :], persistent=False)
        self.layer_norm1 = nn.LayerNorm(dim)
        self.self_attn = Attention(dim)
        self.layer_norm2 = nn.LayerNorm(dim)
        self.fc1, self.fc2 = nn.Linear(dim, 2 * dim), nn.Linear(2 * dim, dim)
        self.final_layer_norm = nn.LayerNorm(dim)
        seeded_(self, seed)
        with torch.no_grad():  # embeddings: larger entries, like CLIP's, so prompts differ clearly
            self.token_embedding.weight.mul_(math.sqrt(dim))

    def forward(self, input_ids: Tensor) -> tuple[Tensor, Tensor]:
        b, n = input_ids.shape
        x = self.token_embedding(input_ids) + self.position_embedding(self.position_ids[:, :n])
        mask = torch.full((n, n), float("-inf"), device=x.device, dtype=x.dtype).triu(1)
        h = self.layer_norm1(x)
        q = self.self_attn.to_q(h)
        k = self.self_attn.to_k(h)
        v = self.self_attn.to_v(h)
        weights = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(x.shape[-1]) + mask, dim=-1)
        x = x + self.self_attn.to_out[0](weights @ v)
        h = self.layer_norm2(x)
        h = self.fc1(h)
        x = x + self.fc2(h * torch.sigmoid(1.702 * h))  # CLIP's quick GELU
        last = self.final_layer_norm(x)
        pooled = last[torch.arange(b, device=x.device), input_ids.to(torch.int32).argmax(dim=-1)]
        return last, pooled


class TinyVAEEncoder(nn.Module):
    """(B, 3, H, W) in [-1, 1] -> posterior moments (B, 2·latent_channels, H/8, W/8)."""

    def __init__(self, latent_channels: int = 4, width: int = 16, *, seed: int = 0) -> None:
        super().__init__()
        self.conv_in = nn.Conv2d(3, width, 3, padding=1)
        self.down = nn.ModuleList([nn.Conv2d(width, width, 3, stride=2, padding=1) for _ in range(3)])
        self.norm_out = nn.GroupNorm(4, width)
        self.conv_out = nn.Conv2d(width, 2 * latent_channels, 3, padding=1)
        self.quant_conv = nn.Conv2d(2 * latent_channels, 2 * latent_channels, 1)
        seeded_(self, seed)

    def forward(self, sample: Tensor) -> Tensor:
        h = self.conv_in(sample)
        for conv in self.down:
            h = conv(F.silu(h))
        return self.quant_conv(self.conv_out(F.silu(self.norm_out(h))))


class TinyVAEDecoder(nn.Module):
    """(B, latent_channels, h, w) -> (B, 3, 8h, 8w) in [-1, 1] (tanh output)."""

    def __init__(self, latent_channels: int = 4, width: int = 16, *, seed: int = 1) -> None:
        super().__init__()
        self.post_quant_conv = nn.Conv2d(latent_channels, latent_channels, 1)
        self.conv_in = nn.Conv2d(latent_channels, width, 3, padding=1)
        self.up = nn.ModuleList([nn.Conv2d(width, width, 3, padding=1) for _ in range(3)])
        self.conv_out = nn.Conv2d(width, 3, 3, padding=1)
        seeded_(self, seed)

    def forward(self, latent_sample: Tensor) -> Tensor:
        h = self.conv_in(self.post_quant_conv(latent_sample))
        for conv in self.up:
            h = conv(F.silu(F.interpolate(h, scale_factor=2.0, mode="nearest")))
        return torch.tanh(self.conv_out(F.silu(h)))


def orthonormal_columns(rows: int, cols: int, seed: int = 0) -> Tensor:
    """(rows, cols) float32 matrix with orthonormal columns (QR of a seeded Gaussian)."""
    g = torch.Generator().manual_seed(seed)
    q, r = torch.linalg.qr(torch.randn(rows, cols, generator=g, dtype=torch.float64))
    return (q * torch.sign(torch.diagonal(r))).to(torch.float32)


class OrthogonalEncoder(nn.Module):
    """Per-pixel z = Q x (Q: 4x3, orthonormal columns); returns moments (mean, log-variance −30 ≈ no noise)."""

    def __init__(self, latent_channels: int = 4, *, seed: int = 0) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, latent_channels, 1, bias=False)
        with torch.no_grad():
            self.proj.weight.copy_(orthonormal_columns(latent_channels, 3, seed)[:, :, None, None])

    def forward(self, sample: Tensor) -> Tensor:
        mean = self.proj(sample)
        return torch.cat([mean, torch.full_like(mean, -30.0)], dim=1)


class OrthogonalDecoder(nn.Module):
    """The exact left inverse of :class:`OrthogonalEncoder`: x = Qᵀ z per pixel."""

    def __init__(self, encoder: OrthogonalEncoder) -> None:
        super().__init__()
        self.proj = nn.Conv2d(encoder.proj.weight.shape[0], 3, 1, bias=False)
        with torch.no_grad():
            self.proj.weight.copy_(encoder.proj.weight[:, :, 0, 0].T[:, :, None, None])

    def forward(self, latent_sample: Tensor) -> Tensor:
        return self.proj(latent_sample)


def tiny_clip_tokenizer(words: Iterable[str] = TINY_WORDS, *, max_length: int = 77):
    """The tiny CLIP tokenizer built in memory (no files): the same ids as :func:`write_tiny_clip_tokenizer`."""
    from gaussedit.models.tokenizer import DEFAULT_SPECIAL, ClipTokenizer, build_clip_pipeline, configure_length

    vocab, merges = tiny_clip_vocab(words)
    special = dict(DEFAULT_SPECIAL)
    tok = build_clip_pipeline(vocab, merges, special)
    base = ClipTokenizer(tok, max_length, special["pad_token"], special["bos_token"], special["eos_token"])
    return configure_length(tok, max_length, base)
