"""Tiny CLIP and DINOv2-shaped torch modules and their ONNX exports, for tests of ``clip-onnx`` / ``dino-onnx``.

The modules have the real exports' names, call conventions and shapes (at a miniature width and image size), so
the loaders in :mod:`gaussedit_onnx.encoders` can be checked against torch in seconds without weights:

* :class:`TinyVisionTransformer`: ``pixel_values`` (B, 3, S, S) -> (B, 1 + (S / patch)², D): a conv patch
  embedding, a class token and learned position embeddings, a pre-norm transformer layer.
* :class:`TinyClipVision`: CLIP's vision tower: the transformer above with CLIP's ``pre_layrnorm``, the class
  token through ``post_layernorm`` and the bias-free ``visual_projection`` -> ``image_embeds`` (B, E).
* :class:`TinyClipText`: :class:`~gaussedit.models.tiny.TinyTextEncoder` and the bias-free ``text_projection``
  of its pooled output -> ``text_embeds`` (B, E). Pooled at the end token: the largest id (CLIP's original
  pooling, no ``attention_mask``), or with ``attention_mask`` the last position the mask keeps (so a mask
  built from the pad id, when that equals the end id, pools the wrong token and the tests see it).
* :class:`TinyClipJoint`: both towers as optimum exports ``CLIPModel``: ``input_ids``, ``pixel_values`` [,
  ``attention_mask``] -> ``logits_per_image``, ``logits_per_text``, ``text_embeds``, ``image_embeds``
  (the last two L2-normalised, as ``CLIPModel.forward`` returns them).
* :class:`TinyDino`: DINOv2-like: the transformer and a final layer norm -> ``last_hidden_state`` (B, N, D) and
  ``pooler_output`` (B, D) = the normed class token.

:func:`export_tiny_clip` and :func:`export_tiny_dino` write export folders (joint or split layout, fp32 or
fp16, dynamic or static batch) with a tokenizer and a ``preprocessor_config.json``.
"""

from __future__ import annotations

import copy
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gaussedit.models.tiny import Attention, TinyTextEncoder, seeded_, write_tiny_clip_tokenizer
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit_onnx.export import export_module

logger = logging.getLogger(__name__)

CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class TinyVisionTransformer(nn.Module):
    """Patch embedding + class token + position embedding [+ pre-norm] + one pre-norm transformer layer.

    Args:
        image_size: S, the (square) input size; position embeddings exist for exactly (S / patch)² + 1 tokens.
        patch: patch size (conv kernel and stride).
        dim: width D.
        pre_norm: CLIP's ``pre_layrnorm`` before the layer (DINOv2 has none).
        quick_gelu: CLIP's ``x · sigmoid(1.702 x)`` in the MLP (DINOv2: exact GELU).
        seed: weight seed.
    """

    def __init__(
        self,
        image_size: int = 28,
        patch: int = 4,
        dim: int = 32,
        *,
        pre_norm: bool = True,
        quick_gelu: bool = True,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if image_size % patch:
            raise ValueError(f"image_size {image_size} is not a multiple of patch {patch}")
        tokens = (image_size // patch) ** 2 + 1
        self.patch_embedding = nn.Conv2d(3, dim, patch, stride=patch, bias=not pre_norm)
        self.class_embedding = nn.Parameter(torch.zeros(1, 1, dim))
        self.position_embedding = nn.Parameter(torch.zeros(1, tokens, dim))
        self.pre_layrnorm = nn.LayerNorm(dim) if pre_norm else nn.Identity()
        self.layer_norm1 = nn.LayerNorm(dim)
        self.self_attn = Attention(dim)
        self.layer_norm2 = nn.LayerNorm(dim)
        self.fc1, self.fc2 = nn.Linear(dim, 2 * dim), nn.Linear(2 * dim, dim)
        self.quick_gelu = quick_gelu
        seeded_(self, seed)
        with torch.no_grad():  # seeded_ leaves 3-D parameters at std 1/sqrt(fan-in); make the tokens distinct
            g = torch.Generator().manual_seed(seed + 1000)
            self.class_embedding.copy_(torch.randn(1, 1, dim, generator=g))
            self.position_embedding.copy_(torch.randn(1, tokens, dim, generator=g) * 0.5)

    def forward(self, pixel_values: Tensor) -> Tensor:
        x = self.patch_embedding(pixel_values).flatten(2).transpose(1, 2)
        x = torch.cat([self.class_embedding.expand(x.shape[0], -1, -1).to(x.dtype), x], dim=1)
        x = self.pre_layrnorm(x + self.position_embedding.to(x.dtype))
        x = x + self.self_attn(self.layer_norm1(x))
        h = self.fc1(self.layer_norm2(x))
        h = h * torch.sigmoid(1.702 * h) if self.quick_gelu else F.gelu(h)
        return x + self.fc2(h)


class TinyClipVision(nn.Module):
    """``pixel_values`` (B, 3, S, S) -> ``image_embeds`` (B, E) (projected, not normalised)."""

    def __init__(self, image_size: int = 28, patch: int = 4, dim: int = 32, embed_dim: int = 16, *, seed: int = 0):
        super().__init__()
        self.vision = TinyVisionTransformer(image_size, patch, dim, pre_norm=True, quick_gelu=True, seed=seed)
        self.post_layernorm = nn.LayerNorm(dim)
        self.visual_projection = seeded_(nn.Linear(dim, embed_dim, bias=False), seed + 1)

    def forward(self, pixel_values: Tensor) -> Tensor:
        return self.visual_projection(self.post_layernorm(self.vision(pixel_values)[:, 0]))


class TinyClipText(nn.Module):
    """``input_ids`` (B, L) [, ``attention_mask`` (B, L)] -> ``text_embeds`` (B, E) (projected, not normalised).

    Without a mask it pools at the largest id (CLIP's end token); with one, at the last position the mask keeps.
    """

    def __init__(self, vocab_size: int, max_length: int = 77, dim: int = 32, embed_dim: int = 16, *, seed: int = 0):
        super().__init__()
        self.text = TinyTextEncoder(vocab_size, max_length=max_length, dim=dim, seed=seed)
        self.text_projection = seeded_(nn.Linear(dim, embed_dim, bias=False), seed + 1)

    def forward(self, input_ids: Tensor, attention_mask: Tensor | None = None) -> Tensor:
        last, pooled = self.text(input_ids)
        if attention_mask is not None:
            end = attention_mask.to(torch.int64).sum(dim=-1) - 1
            pooled = last[torch.arange(last.shape[0], device=last.device), end]
        return self.text_projection(pooled)


class TinyClipJoint(nn.Module):
    """Both towers as one graph (optimum's ``CLIPModel`` export): see the module docstring for the outputs."""

    def __init__(self, text: TinyClipText, vision: TinyClipVision, *, attention_mask: bool = True) -> None:
        super().__init__()
        self.text_tower, self.vision_tower, self.use_mask = text, vision, attention_mask
        self.logit_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))

    def forward(self, input_ids: Tensor, pixel_values: Tensor, attention_mask: Tensor | None = None):
        text = self.text_tower(input_ids, attention_mask if self.use_mask else None)
        image = self.vision_tower(pixel_values)
        text = text / text.norm(dim=-1, keepdim=True)
        image = image / image.norm(dim=-1, keepdim=True)
        logits_per_text = self.logit_scale.exp().to(text.dtype) * text @ image.t()
        return logits_per_text.t(), logits_per_text, text, image


class TinyDino(nn.Module):
    """``pixel_values`` (B, 3, S, S) -> (``last_hidden_state`` (B, N, D), ``pooler_output`` (B, D))."""

    def __init__(self, image_size: int = 28, patch: int = 4, dim: int = 32, *, seed: int = 0) -> None:
        super().__init__()
        self.embeddings = TinyVisionTransformer(image_size, patch, dim, pre_norm=False, quick_gelu=False, seed=seed)
        self.layernorm = nn.LayerNorm(dim)

    def forward(self, pixel_values: Tensor) -> tuple[Tensor, Tensor]:
        last = self.layernorm(self.embeddings(pixel_values))
        return last, last[:, 0]


class _LastHiddenOnly(nn.Module):
    def __init__(self, dino: TinyDino) -> None:
        super().__init__()
        self.dino = dino

    def forward(self, pixel_values: Tensor) -> Tensor:
        return self.dino(pixel_values)[0]


@dataclass
class TinyEncoderExport:
    """What :func:`export_tiny_clip` / :func:`export_tiny_dino` wrote and the fp32 modules it came from.

    Attributes:
        folder: the export folder (what ``path`` points at).
        text: :class:`TinyClipText` (None for DINO); ``text(ids, mask)`` is the reference (mask None when the
            export takes none).
        vision: :class:`TinyClipVision` or :class:`TinyDino`.
        image_size: S, the network's input size.
        preprocessor: the ``preprocessor_config.json`` written ({} when none was).
        options: the export options.
    """

    folder: Path
    text: nn.Module | None
    vision: nn.Module
    image_size: int
    preprocessor: dict[str, Any]
    options: dict[str, Any] = field(default_factory=dict)


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2), encoding="utf-8")


def _cast(module: nn.Module, half: bool) -> nn.Module:
    return copy.deepcopy(module).to(torch.float16) if half else module


def export_tiny_clip(
    folder: str | Path,
    *,
    layout: Literal["joint", "split"] = "joint",
    dtype: Literal["fp32", "fp16"] = "fp32",
    batch: int | None = None,
    attention_mask: bool | None = None,
    sequence_length: int | None = None,
    image_size: int = 28,
    resize: int = 32,
    onnx_subfolder: bool = False,
    tokenizer_subfolder: bool = False,
    preprocessor: bool = True,
    seed: int = 0,
) -> TinyEncoderExport:
    """Export a tiny CLIP as optimum (``layout="joint"``: ``model.onnx``) or transformers.js (``"split"``:
    ``text_model.onnx`` + ``vision_model.onnx``) do.

    Args:
        folder: created.
        layout: "joint" or "split".
        dtype: "fp16" exports the graphs in half precision (inputs and outputs too).
        batch: None for dynamic batch axes, or the static batch of every input.
        attention_mask: whether the text graph takes ``attention_mask`` (default: joint yes, split no).
        sequence_length: a static text length for the graph shorter than the tokenizer's 77 (None: 77).
        image_size, resize: the crop (network input) and the resize's shortest edge in the preprocessor config.
        onnx_subfolder: put the graphs under ``onnx/`` (transformers.js).
        tokenizer_subfolder: put the tokenizer files under ``tokenizer/`` rather than the top level.
        preprocessor: write ``preprocessor_config.json`` (CLIP mean/std, bicubic).
        seed: weight seed.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    attention_mask = (layout == "joint") if attention_mask is None else attention_mask
    tokenizer = load_clip_tokenizer(write_tiny_clip_tokenizer(folder / "tokenizer" if tokenizer_subfolder else folder))
    length = sequence_length or tokenizer.max_length
    text = TinyClipText(tokenizer.vocab_size, max_length=length, seed=seed).eval()
    vision = TinyClipVision(image_size, seed=seed + 2).eval()
    half = dtype == "fp16"
    fdt = torch.float16 if half else torch.float32
    b = batch or 2
    graphs = folder / "onnx" if onnx_subfolder else folder
    tok = tokenizer.with_max_length(length)
    ids = tok(["a photo of a cat", "dog"] * b)[:b]
    mask = (ids != -1).to(torch.int64)
    pixels = torch.rand(b, 3, image_size, image_size).to(fdt)
    dyn = batch is None
    text_axes = {"input_ids": {0: "text_batch_size"}, "attention_mask": {0: "text_batch_size"}} if dyn else {}
    image_axes = {"pixel_values": {0: "image_batch_size"}} if dyn else {}
    text_inputs = ["input_ids", "attention_mask"] if attention_mask else ["input_ids"]
    text_args = [ids, mask] if attention_mask else [ids]
    if layout == "joint":
        joint = TinyClipJoint(_cast(text, half), _cast(vision, half), attention_mask=attention_mask)
        args = [ids, pixels, mask] if attention_mask else [ids, pixels]
        names = ["input_ids", "pixel_values", "attention_mask"] if attention_mask else ["input_ids", "pixel_values"]
        export_module(
            joint,
            args,
            graphs / "model.onnx",
            input_names=names,
            output_names=["logits_per_image", "logits_per_text", "text_embeds", "image_embeds"],
            dynamic_axes={**image_axes, **(text_axes if attention_mask else _only(text_axes))},
        )
    elif layout == "split":
        export_module(
            _cast(text, half),
            text_args,
            graphs / "text_model.onnx",
            input_names=text_inputs,
            output_names=["text_embeds"],
            dynamic_axes=text_axes if attention_mask else _only(text_axes),
        )
        export_module(
            _cast(vision, half),
            [pixels],
            graphs / "vision_model.onnx",
            input_names=["pixel_values"],
            output_names=["image_embeds"],
            dynamic_axes=image_axes,
        )
    else:
        raise ValueError(f"layout is {layout!r}; use 'joint' or 'split'")
    config: dict[str, Any] = {}
    if preprocessor:
        config = {
            "do_resize": True,
            "size": {"shortest_edge": resize},
            "do_center_crop": True,
            "crop_size": {"height": image_size, "width": image_size},
            "resample": 3,
            "do_normalize": True,
            "image_mean": list(CLIP_MEAN),
            "image_std": list(CLIP_STD),
            "image_processor_type": "CLIPImageProcessor",
        }
        _write_json(folder / "preprocessor_config.json", config)
    options = {
        "layout": layout,
        "dtype": dtype,
        "batch": batch,
        "attention_mask": attention_mask,
        "sequence_length": length,
    }
    return TinyEncoderExport(folder, text, vision, image_size, config, options)


def _only(axes: dict[str, dict[int, str]]) -> dict[str, dict[int, str]]:
    return {k: v for k, v in axes.items() if k == "input_ids"}


def export_tiny_dino(
    folder: str | Path,
    *,
    dtype: Literal["fp32", "fp16"] = "fp32",
    batch: int | None = None,
    pooler: bool = True,
    image_size: int = 28,
    resize: int = 32,
    onnx_subfolder: bool = False,
    preprocessor: bool = True,
    seed: int = 0,
) -> TinyEncoderExport:
    """Export a tiny DINOv2-like model as optimum does: ``model.onnx``, ``pixel_values`` -> ``last_hidden_state``
    [, ``pooler_output``].

    Args:
        folder: created.
        dtype: "fp16" exports the graph in half precision.
        batch: None for a dynamic batch axis, or the static batch.
        pooler: also output ``pooler_output`` (else only ``last_hidden_state``).
        image_size, resize: crop and resize shortest edge in the preprocessor config (ImageNet mean/std).
        onnx_subfolder: put the graph under ``onnx/``.
        preprocessor: write ``preprocessor_config.json``.
        seed: weight seed.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    dino = TinyDino(image_size, seed=seed).eval()
    half = dtype == "fp16"
    module: nn.Module = _cast(dino, half)
    if not pooler:
        module = _LastHiddenOnly(module)
    pixels = torch.rand(batch or 2, 3, image_size, image_size).to(torch.float16 if half else torch.float32)
    export_module(
        module,
        [pixels],
        (folder / "onnx" if onnx_subfolder else folder) / "model.onnx",
        input_names=["pixel_values"],
        output_names=["last_hidden_state", "pooler_output"] if pooler else ["last_hidden_state"],
        dynamic_axes={} if batch else {"pixel_values": {0: "batch_size"}},
    )
    config: dict[str, Any] = {}
    if preprocessor:
        config = {
            "do_resize": True,
            "size": {"shortest_edge": resize},
            "do_center_crop": True,
            "crop_size": {"height": image_size, "width": image_size},
            "resample": 3,
            "do_normalize": True,
            "do_rescale": True,
            "rescale_factor": 1 / 255,
            "image_mean": list(IMAGENET_MEAN),
            "image_std": list(IMAGENET_STD),
            "image_processor_type": "BitImageProcessor",
        }
        _write_json(folder / "preprocessor_config.json", config)
    return TinyEncoderExport(folder, None, dino, image_size, config, {"dtype": dtype, "batch": batch, "pooler": pooler})
