"""``sam-onnx``: Segment Anything (Kirillov et al. 2023) from its ONNX exports, as a ``gaussedit.segmenters``
plugin.

SAM is two graphs: an image encoder (run once per view; its embedding is kept for the next click on the same view)
and a prompt decoder (run per click). The layouts read (:data:`SAM_LAYOUTS`):

* **Decoder**, as SAM's ``scripts/export_onnx_model.py`` writes it (``SamOnnxModel``) and samexporter's
  ``export_decoder`` too: inputs ``image_embeddings`` (1, C, h, w), ``point_coords`` (1, P, 2) float in the
  encoder's frame, ``point_labels`` (1, P) float (1 on the object, 0 off it, 2 and 3 a box's top-left and
  bottom-right corners, -1 padding), ``mask_input`` (1, 1, 4h, 4w), ``has_mask_input`` (1,), ``orig_im_size``
  (2,) float (H, W); outputs ``masks``, ``iou_predictions`` (1, K) and ``low_res_masks`` (1, K, 4h, 4w) logits,
  K = 1 (``--return-single-mask``) or 4.
* **Encoder**, exported alone (SAM's repository exports only the decoder; samexporter's ``export_encoder`` and
  the common ``torch.onnx.export(sam.image_encoder, ...)``): one input, either (1, 3, S, S), the image resized so
  its longest side is S, normalised with SAM's pixel mean and std and zero-padded at the bottom and right
  (samexporter without ``--use-preprocess``; the official ``SamPredictor`` preprocessing), or (H', W', 3), the
  resized RGB image in 0-255 with the normalisation and padding inside the graph (``--use-preprocess``); output
  0 is the embedding (1, C, h, w). S is the input's static size, else ``image_size`` (SAM: 1024).

Files: ``path`` is the export folder, holding ``NAME.encoder.onnx`` and ``NAME.decoder.onnx`` (samexporter's
names) or ``encoder.onnx`` and ``decoder.onnx`` (or set ``encoder`` / ``decoder`` to the files).

What this module does around the graphs is SAM's ``SamPredictor``: the view is resized with PIL's bilinear filter
(``ResizeLongestSide``), clicks are scaled to the resized frame, a point prompt without a box gets SAM's padding
point (0, 0) labelled -1, and the low-resolution logits are upsampled to S x S, cropped to the resized image and
upsampled to the view (bilinear, ``align_corners=False``) before thresholding at ``mask_threshold`` (SAM: 0).
With K = 4 masks the one with the highest predicted IoU is kept (``multimask="best"``; SAM's choice for a single
ambiguous click), or the one ``multimask`` names by index. Reading the low-resolution output instead of ``masks``
matters: the official export traces the crop size of its dummy input, so its ``masks`` are right only for images
of that aspect ratio (samexporter notes the same).

Coordinates: gaussedit's clicks put pixel i's centre at i + 0.5 (:mod:`gaussedit.segment.protocol`); SAM's prompt
encoder adds 0.5 to the coordinates it is given (pixel indices), so a click at x is given to SAM as x - 0.5.
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.registry import BuildContext, ComponentSpec
from gaussedit.segment.protocol import SegmentPrompt
from gaussedit_onnx.fingerprint import files_fingerprint
from gaussedit_onnx.layout import check_external_data
from gaussedit_onnx.session import OnnxSession, TensorSpec, run_checked

logger = logging.getLogger(__name__)

SAM_LAYOUTS = (
    "expected a Segment Anything export folder: NAME.encoder.onnx + NAME.decoder.onnx (samexporter) or "
    "encoder.onnx + decoder.onnx, the decoder as SAM's scripts/export_onnx_model.py writes it"
)

DECODER_INPUTS = ("image_embeddings", "point_coords", "point_labels", "mask_input", "has_mask_input", "orig_im_size")
"""The prompt decoder's inputs, in the official export's order."""

PIXEL_MEAN = (123.675, 116.28, 103.53)
PIXEL_STD = (58.395, 57.12, 57.375)
"""SAM's normalisation of 0-255 RGB (``Sam.pixel_mean`` / ``pixel_std``)."""

DEFAULT_IMAGE_SIZE = 1024
"""SAM's encoder input size (``ImageEncoderViT.img_size``)."""

_HINT = f"is it a Segment Anything export? {SAM_LAYOUTS}"

LABEL_POSITIVE, LABEL_NEGATIVE, LABEL_BOX_TOP_LEFT, LABEL_BOX_BOTTOM_RIGHT, LABEL_PADDING = 1.0, 0.0, 2.0, 3.0, -1.0
"""SAM's point labels."""


@dataclass
class SamOnnxConfig:
    """Parameters of ``sam-onnx``.

    Attributes:
        path: the export folder (:data:`SAM_LAYOUTS`).
        encoder, decoder: the graph files, relative to ``path`` or absolute; "" finds them in ``path``.
        providers: onnxruntime execution providers, in priority order (CUDA needs ``onnxruntime-gpu``).
        intra_op_threads, inter_op_threads: onnxruntime thread pools (0: onnxruntime's default).
        image_size: the encoder's square frame S; None reads it from the graphs (the encoder's static input size,
            else 4 x the decoder's ``mask_input`` size), else 1024 (SAM's).
        multimask: with several masks from the decoder, ``"best"`` (highest predicted IoU) or an index ("0".."3").
        mask_threshold: the logit above which a pixel is on the object (SAM: 0.0).
    """

    path: str = ""
    encoder: str = ""
    decoder: str = ""
    providers: list[str] = field(default_factory=lambda: ["CPUExecutionProvider"])
    intra_op_threads: int = 0
    inter_op_threads: int = 0
    image_size: int | None = None
    multimask: str = "best"
    mask_threshold: float = 0.0

    def __post_init__(self) -> None:
        if self.intra_op_threads < 0 or self.inter_op_threads < 0:
            raise ConfigError("intra_op_threads and inter_op_threads must be >= 0 (0: onnxruntime's default)")
        if self.image_size is not None and self.image_size < 16:
            raise ConfigError(f"image_size is {self.image_size}; SAM's encoder takes 1024 (at least 16 pixels)")
        if self.multimask != "best" and not self.multimask.isdigit():
            raise ConfigError(f"multimask is {self.multimask!r}; use 'best' (highest predicted IoU) or a mask index")


def find_graphs(config: SamOnnxConfig) -> tuple[Path, Path, Path]:
    """(folder, encoder file, decoder file) of a config.

    Raises:
        ConfigError: no folder, a missing graph or several candidates; one line with :data:`SAM_LAYOUTS`.
    """
    if not str(config.path).strip() and not (config.encoder and config.decoder):
        raise ConfigError(f"sam-onnx: path is not set; point it at the export folder ({SAM_LAYOUTS})")
    root = Path(config.path or Path(config.encoder).parent).expanduser()
    if not root.is_dir():
        raise ConfigError(f"sam-onnx: {root} is not a folder ({SAM_LAYOUTS})")
    files = []
    for role, given in (("encoder", config.encoder), ("decoder", config.decoder)):
        if given:
            file = Path(given).expanduser()
            file = file if file.is_absolute() else root / file
            if not file.is_file():
                raise ConfigError(f"sam-onnx: the {role} {file} does not exist ({SAM_LAYOUTS})")
        else:
            found = sorted({*root.glob(f"*.{role}.onnx"), *root.glob(f"{role}.onnx")})
            if len(found) != 1:
                what = "no" if not found else f"{len(found)} ({', '.join(f.name for f in found)})"
                raise ConfigError(f"sam-onnx: {root} has {what} {role} graph; set {role}= to the file or "
                                  f"{SAM_LAYOUTS}")  # fmt: skip
            file = found[0]
        check_external_data(file)
        files.append(file)
    return root, files[0], files[1]


class SamOnnxSegmenter:
    """Segment Anything's encoder and prompt decoder run by onnxruntime (module docstring).

    Attributes:
        name: ``"sam-onnx:<decoder file stem>"``.
        fingerprint: :func:`~gaussedit_onnx.fingerprint.files_fingerprint` of both graphs with the settings that
            change a mask (image size, multimask, threshold).
        image_size: S, the encoder's square frame.
    """

    def __init__(self, config: SamOnnxConfig) -> None:
        self.config = config
        root, encoder_file, decoder_file = find_graphs(config)
        options = {"providers": config.providers, "intra_op_threads": config.intra_op_threads,
                   "inter_op_threads": config.inter_op_threads}  # fmt: skip
        self.encoder = OnnxSession(encoder_file, label=_label(encoder_file, root), **options)
        self.decoder = OnnxSession(decoder_file, label=_label(decoder_file, root), **options)
        self._input = self._check_encoder()
        for name in DECODER_INPUTS:
            rank = {"image_embeddings": 4, "point_coords": 3, "point_labels": 2, "mask_input": 4}.get(name, 1)
            self.decoder.require(name, rank, "SAM's prompt decoder input", float_only=True)
        self.image_size = self._frame_size(config.image_size)
        if "low_res_masks" not in self.decoder.outputs and "masks" not in self.decoder.outputs:
            raise ConfigError(f"{self.decoder.label} has neither 'low_res_masks' nor 'masks' outputs; {SAM_LAYOUTS}")
        stem = decoder_file.name.removesuffix(".onnx").removesuffix(".decoder")
        self.name = f"sam-onnx:{root.name if stem == 'decoder' else stem}"
        settings = f"{self.image_size}\0{config.multimask}\0{config.mask_threshold!r}"
        self.fingerprint = files_fingerprint(root, [encoder_file, decoder_file], [], settings)
        self._cached: tuple[str, Tensor] | None = None  # (view hash, embedding): the last view's encoding

    def _frame_size(self, configured: int | None) -> int:
        """S: ``image_size`` when set, else the encoder's static input size, else 4 x the decoder's static
        ``mask_input`` size (SAM's 256 low-resolution frame for 1024), else 1024."""
        if configured is not None:
            return int(configured)
        if self._input.rank == 4 and isinstance(self._input.shape[-1], int):
            return self._input.shape[-1]
        mask_side = self.decoder.inputs["mask_input"].shape[-1]
        return 4 * mask_side if isinstance(mask_side, int) else DEFAULT_IMAGE_SIZE

    def _check_encoder(self) -> TensorSpec:
        if len(self.encoder.inputs) != 1:
            raise ConfigError(f"{self.encoder.label} has inputs {', '.join(self.encoder.inputs)}; SAM's image encoder "
                              f"takes one image; {SAM_LAYOUTS}")  # fmt: skip
        spec = next(iter(self.encoder.inputs.values()))
        if spec.rank == 4 and (spec.shape[1] not in (3, None) or spec.shape[2] != spec.shape[3]):
            raise ConfigError(f"{self.encoder.label} input {spec.name!r} is {list(spec.shape)}; expected (1, 3, S, S) "
                              f"or (H, W, 3); {SAM_LAYOUTS}")  # fmt: skip
        if spec.rank not in (3, 4) or not spec.is_float:
            raise ConfigError(f"{self.encoder.label} input {spec.name!r} is {list(spec.shape)} "
                              f"{np.dtype(spec.dtype).name}; expected float (1, 3, S, S) or (H, W, 3); {SAM_LAYOUTS}")  # fmt: skip
        return spec

    def resized_size(self, height: int, width: int) -> tuple[int, int]:
        """(h, w) of a ``height`` x ``width`` view resized so its longest side is S (SAM's rounding)."""
        scale = self.image_size / max(height, width)
        return int(height * scale + 0.5), int(width * scale + 0.5)

    def embed(self, image: Tensor) -> Tensor:
        """(1, C, h, w) float32: the encoder's embedding of ``image`` (H, W, 3) float in [0, 1] (the last view's
        is kept, so more clicks on the same view run the decoder only)."""
        from PIL import Image

        rgb = (image.detach().cpu().clamp(0, 1) * 255.0).round().to(torch.uint8).numpy()
        key = hashlib.sha256(rgb.tobytes() + str(rgb.shape).encode()).hexdigest()
        if self._cached is not None and self._cached[0] == key:
            return self._cached[1]
        h, w = self.resized_size(*rgb.shape[:2])
        resized = np.asarray(Image.fromarray(rgb).resize((w, h), resample=Image.Resampling.BILINEAR), np.float32)
        if self._input.rank == 3:  # preprocessing inside the graph
            feed = resized
        else:
            normalised = (resized - np.asarray(PIXEL_MEAN, np.float32)) / np.asarray(PIXEL_STD, np.float32)
            s = self.image_size
            feed = np.zeros((1, 3, s, s), np.float32)
            feed[0, :, :h, :w] = normalised.transpose(2, 0, 1)
        output = next(iter(self.encoder.outputs))
        embedding = run_checked(self.encoder, {self._input.name: feed}, [output], _HINT)[0]
        if embedding.ndim != 4:
            raise ConfigError(f"{self.encoder.label} returned {list(embedding.shape)}; expected a (1, C, h, w) "
                              "image embedding")  # fmt: skip
        self._cached = (key, embedding)
        return embedding

    def segment(self, image: Tensor, prompt: SegmentPrompt, *, depth: Tensor | None = None,
                alpha: Tensor | None = None) -> Tensor:  # fmt: skip
        """(H, W) float32 0/1 mask of the object the prompt points at (``depth`` and ``alpha`` are not used: SAM
        sees the colours only)."""
        if image.ndim != 3 or image.shape[-1] != 3:
            raise ConfigError(f"sam-onnx takes an (H, W, 3) view; got {list(image.shape)}")
        height, width = int(image.shape[0]), int(image.shape[1])
        prompt.check_inside(width, height)
        embedding = self.embed(image)
        h, w = self.resized_size(height, width)
        coords, labels = sam_prompt(prompt)
        coords = coords.clone()
        coords[:, 0] *= w / width
        coords[:, 1] *= h / height
        mask_spec = self.decoder.inputs["mask_input"].shape
        low = [4 * embedding.shape[2], 4 * embedding.shape[3]]
        mask_shape = [1, 1] + [d if isinstance(d, int) else low[i] for i, d in enumerate(mask_spec[2:])]
        feeds = {
            "image_embeddings": embedding,
            "point_coords": coords[None],
            "point_labels": labels[None],
            "mask_input": np.zeros(mask_shape, np.float32),
            "has_mask_input": np.zeros(1, np.float32),
            "orig_im_size": np.asarray([height, width], np.float32),
        }
        low_res = "low_res_masks" in self.decoder.outputs
        names = ["low_res_masks" if low_res else "masks"]
        if "iou_predictions" in self.decoder.outputs:
            names.append("iou_predictions")
        out = run_checked(self.decoder, feeds, names, _HINT)
        logits = self._pick(out[0], out[1] if len(out) > 1 else None)
        if low_res:
            s = self.image_size
            logits = F.interpolate(logits[None, None], size=(s, s), mode="bilinear", align_corners=False)
            logits = logits[..., :h, :w]
        if tuple(logits.shape[-2:]) != (height, width):
            logits = F.interpolate(logits.reshape(1, 1, *logits.shape[-2:]), size=(height, width), mode="bilinear",
                                   align_corners=False)  # fmt: skip
        return (logits.reshape(height, width) > self.config.mask_threshold).to(torch.float32)

    def _pick(self, masks: Tensor, ious: Tensor | None) -> Tensor:
        """(h, w) logits of the chosen mask of ``masks`` (1, K, h, w)."""
        if masks.ndim != 4 or masks.shape[0] != 1:
            raise ConfigError(f"{self.decoder.label} returned masks of shape {list(masks.shape)}; expected (1, K, h, w)")
        k = masks.shape[1]
        if self.config.multimask == "best":
            index = int(ious.reshape(-1)[:k].argmax()) if ious is not None and k > 1 else 0
        else:
            index = int(self.config.multimask)
            if index >= k:
                raise ConfigError(f"multimask is {index} but {self.decoder.label} returns {k} mask(s); use 'best' "
                                  f"or an index below {k}")  # fmt: skip
        return masks[0, index]


def sam_prompt(prompt: SegmentPrompt) -> tuple[Tensor, Tensor]:
    """(P', 2) float32 coordinates in SAM's pixel-index convention (gaussedit's minus 0.5) and (P',) float32 SAM
    labels: the points (1 on, 0 off the object), then the box's corners (2, 3), or SAM's padding point (0, 0)
    labelled -1 when there is no box."""
    coords = [prompt.points - 0.5]
    labels = [torch.where(prompt.labels, LABEL_POSITIVE, LABEL_NEGATIVE).to(torch.float32)]
    if prompt.box is not None:
        coords.append(prompt.box.reshape(2, 2) - 0.5)
        labels.append(torch.tensor([LABEL_BOX_TOP_LEFT, LABEL_BOX_BOTTOM_RIGHT]))
    else:
        coords.append(torch.zeros(1, 2))
        labels.append(torch.tensor([LABEL_PADDING]))
    return torch.cat(coords).to(torch.float32), torch.cat(labels).to(torch.float32)


def _label(file: Path, root: Path) -> str:
    try:
        return file.relative_to(root).as_posix()
    except ValueError:
        return str(file)


def load_sam_segmenter(config: SamOnnxConfig) -> SamOnnxSegmenter:
    """Load a Segment Anything export (:data:`SAM_LAYOUTS`).

    Raises:
        ConfigError: a missing or ambiguous graph, an input or output the layouts do not have, an unknown provider;
            one line.
    """
    return SamOnnxSegmenter(config)


def _build(config: SamOnnxConfig, context: BuildContext) -> SamOnnxSegmenter:
    return load_sam_segmenter(config)


SPEC = ComponentSpec(
    kind="segmenter",
    description="Segment Anything from its ONNX exports (image encoder + prompt decoder; SAM's and samexporter's)",
    config=SamOnnxConfig,
    build=_build,
)

__all__ = ["DECODER_INPUTS", "SAM_LAYOUTS", "SPEC", "SamOnnxConfig", "SamOnnxSegmenter", "load_sam_segmenter",
           "sam_prompt"]
