"""A tiny Segment Anything-shaped pair of graphs, exported in SAM's and samexporter's layouts, for tests of
``sam-onnx`` (:mod:`gaussedit_onnx.segment_anything`) without weights.

The graphs have the real exports' names, inputs, outputs and frames (at a miniature size); what they compute is
a small, exact colour segmenter, so a test can tell a right plumbing from a wrong one:

* :class:`TinySamEncoder`: (1, 3, S, S) normalised, padded image -> (1, 48, S/16, S/16) embedding: the image
  average-pooled 4 x 4 and each 4 x 4 block of those cells stacked into the channels (``pixel_unshuffle``). With ``preprocess``, the samexporter
  ``--use-preprocess`` layout: (H', W', 3) RGB 0-255 in, normalised and padded inside the graph.
* :class:`TinySamDecoder`: the six inputs of SAM's ``SamOnnxModel`` -> ``masks``, ``iou_predictions``,
  ``low_res_masks`` (1, K, S/4, S/4), at 4x the embedding (SAM's low-resolution frame). The colours of the low-resolution
  frame are unstacked from the embedding (``pixel_shuffle``); each positive point's colour is read there at ``coords + 0.5`` (SAM's pixel-centre shift); a low-resolution pixel's logit
  is ``tau - d_pos``, less where a negative point's colour is nearer (``min(tau - d_pos, d_neg - d_pos)``), with
  ``d`` the squared colour distance to the nearest positive (negative) point; outside a box (labels 2, 3) it is
  -10; a box without a positive point takes its centre's colour. ``has_mask_input`` adds ``mask_input``. With
  ``multimask``, K = 4 masks at tau / 4, tau, 2 tau, 4 tau, the second with the highest predicted IoU.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gaussedit_onnx.export import export_module
from gaussedit_onnx.segment_anything import PIXEL_MEAN, PIXEL_STD

EMBED_STRIDE = 16
"""Pixels of the encoder's frame per embedding cell (SAM's); the low-resolution masks are at 4x the embedding,
S / 4, as SAM's."""

TAU = 2.0
"""The colour distance (squared, in SAM's normalised units) at which a pixel's logit crosses 0: a quarter of the
way from a saturated colour to white, and nearer than a saturated blue is to a mid-grey (about 6)."""

OUTSIDE_BOX = -10.0
FAR = 1e4


class TinySamEncoder(nn.Module):
    """SAM's image-encoder frame in miniature (module docstring)."""

    def __init__(self, image_size: int, preprocess: bool = False) -> None:
        super().__init__()
        self.image_size, self.preprocess = image_size, preprocess
        self.register_buffer("mean", torch.tensor(PIXEL_MEAN).reshape(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(PIXEL_STD).reshape(1, 3, 1, 1))

    def forward(self, image: Tensor) -> Tensor:
        if self.preprocess:  # (H', W', 3) 0-255 -> normalised, padded (1, 3, S, S)
            x = (image.permute(2, 0, 1)[None] - self.mean) / self.std
            x = F.pad(x, (0, self.image_size - image.shape[1], 0, self.image_size - image.shape[0]))
        else:
            x = image
        pooled = F.avg_pool2d(x, EMBED_STRIDE // 4)  # (1, 3, S / 4, S / 4): the low-resolution frame's colours
        return F.pixel_unshuffle(pooled, 4)  # (1, 48, S / 16, S / 16)


class TinySamDecoder(nn.Module):
    """SAM's prompt decoder's interface, computing the colour segmenter of the module docstring."""

    def __init__(self, image_size: int, multimask: bool = False) -> None:
        super().__init__()
        self.image_size = image_size
        taus = [TAU / 4, TAU, 2 * TAU, 4 * TAU] if multimask else [TAU]
        self.register_buffer("taus", torch.tensor(taus).reshape(1, -1, 1, 1))
        ious = [0.3, 0.9, 0.6, 0.2] if multimask else [0.9]
        self.register_buffer("ious", torch.tensor([ious]))

    def forward(self, image_embeddings: Tensor, point_coords: Tensor, point_labels: Tensor, mask_input: Tensor,
                has_mask_input: Tensor, orig_im_size: Tensor) -> tuple[Tensor, Tensor, Tensor]:  # fmt: skip
        s = self.image_size
        colours = F.pixel_shuffle(image_embeddings, 4)  # (1, 3, S / 4, S / 4)
        low = colours.shape[-1]
        centres = point_coords + 0.5  # SAM's shift to the pixel centre
        labels = point_labels[0]
        is_box = (labels == 2) | (labels == 3)
        has_box = is_box.any()
        box_lo = torch.where((labels == 2)[:, None], centres[0], torch.zeros_like(centres[0])).sum(0)
        box_hi = torch.where((labels == 3)[:, None], centres[0], torch.zeros_like(centres[0])).sum(0)
        positive = labels == 1
        use_centre = has_box & ~positive.any()
        box_centre = ((box_lo + box_hi) / 2)[None, None]
        points = torch.cat([centres, box_centre], dim=1)  # (1, P + 1, 2)
        grid = points / s * 2 - 1
        sampled = F.grid_sample(colours, grid[:, :, None, :], mode="bilinear", align_corners=False)[0, :, :, 0].t()
        distance = ((colours[0][None] - sampled[:, :, None, None]) ** 2).sum(1)  # (P + 1, L, L)
        pos = torch.cat([positive, use_centre[None]])
        neg = torch.cat([labels == 0, torch.zeros_like(use_centre[None])])
        d_pos = torch.where(pos[:, None, None], distance, torch.full_like(distance, FAR)).min(0).values
        d_neg = torch.where(neg[:, None, None], distance, torch.full_like(distance, FAR)).min(0).values
        logits = torch.minimum(self.taus - d_pos, (d_neg - d_pos)[None, None].expand_as(self.taus - d_pos))
        centre = (torch.arange(low, dtype=colours.dtype) + 0.5) * (s / low)
        inside_x = (centre >= box_lo[0]) & (centre <= box_hi[0])
        inside_y = (centre >= box_lo[1]) & (centre <= box_hi[1])
        outside = has_box & ~(inside_y[:, None] & inside_x[None, :])
        logits = torch.where(outside, torch.full_like(logits, OUTSIDE_BOX), logits)
        logits = logits + has_mask_input.reshape(1, 1, 1, 1) * mask_input
        masks = F.interpolate(logits, size=(s, s), mode="bilinear", align_corners=False)  # not SAM's crop
        masks = masks * (orig_im_size.sum() > 0).to(masks.dtype)
        return masks, self.ious, logits


@dataclass(frozen=True)
class TinySamExport:
    """What :func:`export_tiny_sam` wrote: the folder, the two graphs and the torch modules they came from."""

    folder: Path
    encoder_file: Path
    decoder_file: Path
    encoder: TinySamEncoder
    decoder: TinySamDecoder


def export_tiny_sam(folder: str | Path, *, image_size: int = 256, preprocess: bool = False, multimask: bool = False,
                    names: str = "samexporter") -> TinySamExport:  # fmt: skip
    """Export the tiny pair into ``folder``.

    Args:
        image_size: S, the encoder's square frame (the embedding is S / 16, the low-resolution masks S / 4).
        preprocess: the encoder takes (H', W', 3) 0-255 RGB with normalisation and padding inside (samexporter's
            ``--use-preprocess``); else (1, 3, S, S) normalised and padded.
        multimask: the decoder returns 4 masks (SAM's export without ``--return-single-mask``).
        names: ``"samexporter"`` (``tiny_sam.encoder.onnx``, ``tiny_sam.decoder.onnx``) or ``"plain"``
            (``encoder.onnx``, ``decoder.onnx``).
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    stem = "tiny_sam." if names == "samexporter" else ""
    encoder = TinySamEncoder(image_size, preprocess=preprocess).eval()
    decoder = TinySamDecoder(image_size, multimask=multimask).eval()
    if preprocess:
        image = torch.rand(image_size, image_size * 3 // 4, 3) * 255
        axes = {"input_image": {0: "image_height", 1: "image_width"}}
    else:
        image = torch.randn(1, 3, image_size, image_size)
        axes = {}
    encoder_file = export_module(encoder, (image,), folder / f"{stem}encoder.onnx", input_names=["input_image"],
                                 output_names=["image_embeddings"], dynamic_axes=axes)  # fmt: skip
    e = image_size // EMBED_STRIDE
    dummy = (torch.randn(1, 48, e, e), torch.rand(1, 3, 2) * image_size, torch.tensor([[1.0, 0.0, -1.0]]),
             torch.zeros(1, 1, 4 * e, 4 * e), torch.zeros(1), torch.tensor([float(image_size), float(image_size)]))  # fmt: skip
    decoder_file = export_module(
        decoder, dummy, folder / f"{stem}decoder.onnx",
        input_names=["image_embeddings", "point_coords", "point_labels", "mask_input", "has_mask_input",
                     "orig_im_size"],
        output_names=["masks", "iou_predictions", "low_res_masks"],
        dynamic_axes={"point_coords": {1: "num_points"}, "point_labels": {1: "num_points"}},
    )  # fmt: skip
    return TinySamExport(folder, encoder_file, decoder_file, encoder, decoder)


__all__ = ["TinySamDecoder", "TinySamEncoder", "TinySamExport", "export_tiny_sam"]
