"""``clip-onnx`` and ``dino-onnx``: :class:`~gaussedit.protocols.Encoder` components on onnxruntime, for metrics.

Used from an evaluation's encoders file (:mod:`gaussedit.evaluation`) as::

    [clip]
    name = "clip-onnx"
    path = "/models/clip-vit-base-patch32-onnx"
    [dino]
    name = "dino-onnx"
    path = "/models/dinov2-small-onnx"

**clip-onnx** reads either CLIP export layout (:data:`CLIP_LAYOUTS`), at the folder's top or under ``onnx/``:

* *joint* (optimum, ``CLIPModel``): ``model.onnx`` with ``input_ids`` (B, L) [+ ``attention_mask`` (B, L)] and
  ``pixel_values`` (B, 3, H, W) -> ``text_embeds`` (B, E) and ``image_embeds`` (B, E) (projected; ``CLIPModel``
  returns them L2-normalised). The graph needs both inputs, so the tower not asked for gets a dummy: the empty
  text (start and end token) or a zero image, one row (or the input's static batch);
* *split* (transformers.js / Xenova): ``text_model.onnx`` (``input_ids`` [+ ``attention_mask``] ->
  ``text_embeds``) and ``vision_model.onnx`` (``pixel_values`` -> ``image_embeds``). Preferred when a folder has
  both layouts (transformers.js ships all three graphs), as it runs one tower per call.

Texts are tokenized with the export's CLIP tokenizer (``vocab.json`` + ``merges.txt`` or ``tokenizer.json``, at
the top or under ``tokenizer/``; :func:`~gaussedit.models.tokenizer.load_clip_tokenizer`), truncated (keeping the
end token) and padded to the tokenizer's length (77) or the graph's static sequence axis. ``attention_mask``, when
the graph takes it, is 1 over each text's true tokens and 0 over the padding, from the tokenizer's own lengths:
CLIP's pad token is often its end token, so ``ids != pad_id`` would be wrong.

**dino-onnx** reads a DINOv2 export (:data:`DINO_LAYOUTS`): ``model.onnx`` with ``pixel_values`` -> the
``pooler_output`` (B, D) (the class token after the final layer norm) when present, else
``last_hidden_state[:, 0]``. It embeds images only (``has_text = False``).

Images are preprocessed in torch like transformers' ``CLIPImageProcessor`` / ``BitImageProcessor``
(:class:`Preprocessing`): the (B, H, W, 3) [0, 1] images are resized (shortest side, or an exact size) with
``F.interpolate`` (bicubic or bilinear with antialias, ``align_corners=False``; values clamped to [0, 1] as PIL's
8-bit resize clips them), centre-cropped (zero-padded where smaller than the crop) and normalised. The settings
come from ``preprocessor_config.json`` when present (``size``, ``crop_size``, ``do_resize``, ``do_center_crop``,
``resample``, ``do_normalize``, ``image_mean``, ``image_std``), else CLIP's (:data:`CLIP_PREPROCESSING`) or
DINOv2's (:data:`DINO_PREPROCESSING`); ``image_size`` overrides the crop (the resize scales with it), and a graph
with static spatial axes fixes the crop when neither says otherwise.

Everything about the graphs is read from them: names and ranks are checked when the encoder loads (one-line
ConfigErrors naming what is missing and the accepted layouts), feeds are cast to the graph's dtypes (fp16 and fp32
exports; int32 or int64 ids), outputs come back float32, and a static batch axis runs in chunks of that size (the
last one padded by repeating its last row), a dynamic one in chunks of ``max_batch``. Embeddings are float32 on
the build context's device, without gradient. The same inputs give the same bytes (onnxruntime's CPU kernels are
deterministic for a fixed thread count).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.models.tokenizer import ClipTokenizer, load_clip_tokenizer
from gaussedit.registry.spec import BuildContext, ComponentSpec
from gaussedit_onnx.batching import padded, run_in_batches
from gaussedit_onnx.fingerprint import files_fingerprint
from gaussedit_onnx.layout import check_external_data
from gaussedit_onnx.preprocessing import CLIP_PREPROCESSING, DINO_PREPROCESSING, Preprocessing, read_preprocessing
from gaussedit_onnx.session import OnnxSession, TensorSpec, run_checked

logger = logging.getLogger(__name__)

__all__ = [
    "CLIP_LAYOUTS",
    "CLIP_PREPROCESSING",
    "CLIP_SPEC",
    "DINO_LAYOUTS",
    "DINO_PREPROCESSING",
    "DINO_SPEC",
    "OnnxClipEncoder",
    "OnnxDinoEncoder",
    "OnnxEncoderConfig",
    "Preprocessing",
    "files_fingerprint",
    "load_clip_encoder",
    "load_dino_encoder",
    "read_preprocessing",
]

CLIP_LAYOUTS = (
    "accepted layouts: a joint export (optimum: model.onnx with input_ids [+ attention_mask] and pixel_values -> "
    "text_embeds, image_embeds) or split towers (transformers.js: text_model.onnx with input_ids [+ attention_mask] "
    "-> text_embeds, and vision_model.onnx with pixel_values -> image_embeds), at the top of the folder or under "
    "onnx/, with vocab.json + merges.txt (or tokenizer.json) at the top or under tokenizer/ and an optional "
    "preprocessor_config.json"
)

DINO_LAYOUTS = (
    "accepted layout: a DINOv2 export (optimum or transformers.js): model.onnx, at the top of the folder or under "
    "onnx/, with pixel_values (B, 3, H, W) -> pooler_output (B, D) or last_hidden_state (B, N, D), and an optional "
    "preprocessor_config.json"
)

GRAPH_FOLDERS = ("", "onnx")
"""Where the graphs may be, relative to ``path`` (the top first)."""


# ---------------------------------------------------------------------------------------------- config
@dataclass
class OnnxEncoderConfig:
    """Parameters of ``clip-onnx`` and ``dino-onnx``.

    Attributes:
        path: the export folder (layouts: :data:`CLIP_LAYOUTS`, :data:`DINO_LAYOUTS`).
        providers: onnxruntime execution providers, in priority order (CUDA needs ``onnxruntime-gpu``).
        intra_op_threads, inter_op_threads: onnxruntime thread pools (0: onnxruntime's default, all cores).
        image_size: the network's (square) input size, overriding the preprocessor config's crop; the resize's
            shortest edge keeps its ratio to the crop (DINOv2's 256 / 224). Default: the preprocessor config,
            else the graph's static size, else 224.
        max_batch: rows per onnxruntime call for a graph with a dynamic batch axis (a static one sets its own).
        variant: the graph file suffix of a transformers.js export (``"fp16"`` reads ``model_fp16.onnx`` /
            ``text_model_fp16.onnx`` ...; ``"quantized"``, ``"int8"`` ...); "" for the plain files.
    """

    path: str
    providers: list[str] = field(default_factory=lambda: ["CPUExecutionProvider"])
    intra_op_threads: int = 0
    inter_op_threads: int = 0
    image_size: int | None = None
    max_batch: int = 32
    variant: str = ""

    def __post_init__(self) -> None:
        if self.intra_op_threads < 0 or self.inter_op_threads < 0:
            raise ConfigError("intra_op_threads and inter_op_threads must be >= 0 (0: onnxruntime's default)")
        if self.image_size is not None and self.image_size < 1:
            raise ConfigError(f"image_size is {self.image_size}; it must be a positive number of pixels")
        if self.max_batch < 1:
            raise ConfigError(f"max_batch is {self.max_batch}; it must be at least 1")
        if any(c in self.variant for c in "/\\."):
            raise ConfigError(f"variant is {self.variant!r}; give the file suffix only, e.g. 'fp16' or 'quantized'")


# ---------------------------------------------------------------------------------------------- fingerprint
# ---------------------------------------------------------------------------------------------- files
def _root(config: OnnxEncoderConfig, what: str, layouts: str) -> Path:
    if not str(config.path).strip():
        raise ConfigError(f"{what}: path is not set; point it at an ONNX export folder ({layouts})")
    root = Path(config.path).expanduser()
    if not root.is_dir():
        raise ConfigError(f"{what}: {root} is not a folder; point path at an ONNX export folder ({layouts})")
    return root


def _graph(root: Path, stem: str, variant: str) -> Path | None:
    name = f"{stem}_{variant}.onnx" if variant else f"{stem}.onnx"
    for sub in GRAPH_FOLDERS:
        file = root / sub / name if sub else root / name
        if file.is_file():
            return file
    return None


def _tokenizer_folder(root: Path, what: str) -> tuple[Path, list[Path]]:
    """The folder with the tokenizer files and those files (for the fingerprint)."""
    for folder in (root, root / "tokenizer"):
        has_bpe = (folder / "vocab.json").is_file() and (folder / "merges.txt").is_file()
        if has_bpe or (folder / "tokenizer.json").is_file():
            names = (
                "vocab.json",
                "merges.txt",
                "tokenizer.json",
                "tokenizer_config.json",
                "special_tokens_map.json",
                "added_tokens.json",
            )
            return folder, [folder / n for n in names if (folder / n).is_file()]
    raise ConfigError(
        f"{what}: {root} has no tokenizer (vocab.json + merges.txt or tokenizer.json, at the top or under "
        f"tokenizer/); {CLIP_LAYOUTS}"
    )


def _preprocessor_file(root: Path, graph: Path) -> Path:
    for folder in (root, graph.parent):
        if (folder / "preprocessor_config.json").is_file():
            return folder / "preprocessor_config.json"
    return root / "preprocessor_config.json"


def _session(file: Path, root: Path, config: OnnxEncoderConfig) -> OnnxSession:
    check_external_data(file)
    return OnnxSession(
        file,
        label=file.relative_to(root).as_posix(),
        providers=config.providers,
        intra_op_threads=config.intra_op_threads,
        inter_op_threads=config.inter_op_threads,
    )


def _require_output(session: OnnxSession, name: str, rank: int, meaning: str, layouts: str) -> TensorSpec:
    """The output ``name`` with rank ``rank`` (unknown shapes pass here and are checked when run)."""
    spec = session.outputs.get(name)
    if spec is None:
        have = ", ".join(session.outputs) or "none"
        raise ConfigError(f"{session.label} has no output {name!r} ({meaning}); its outputs are: {have}; {layouts}")
    if spec.rank not in (0, rank):
        raise ConfigError(
            f"{session.label} output {name!r} has rank {spec.rank} {list(spec.shape)}; expected rank {rank} "
            f"({meaning}); {layouts}"
        )
    return spec


def _require_input(session: OnnxSession, name: str, rank: int, meaning: str, layouts: str, **kw: Any) -> TensorSpec:
    try:
        return session.require(name, rank, meaning, **kw)
    except ConfigError as exc:
        raise ConfigError(f"{exc}; {layouts}") from None


def _run(session: OnnxSession, feeds: Mapping[str, Any], output: str) -> Tensor:
    """One onnxruntime call, its errors as one-line ConfigErrors (a graph that cannot take these shapes)."""
    return run_checked(session, feeds, [output], "check image_size against the export")[0]


def _embeddings(out: Tensor, rows: int, session: OnnxSession, name: str) -> Tensor:
    if out.ndim != 2 or out.shape[0] != rows:
        raise ConfigError(
            f"{session.label} output {name!r} came back {list(out.shape)}; expected ({rows}, D) embeddings"
        )
    return out


# ---------------------------------------------------------------------------------------------- towers
class _ImageInput:
    """``pixel_values`` of one session: checks, the preprocessing that fits it, and feeds."""

    def __init__(
        self,
        session: OnnxSession,
        preprocessing: Preprocessing,
        config: OnnxEncoderConfig,
        has_file: bool,
        layouts: str,
    ) -> None:
        spec = _require_input(session, "pixel_values", 4, "images (B, 3, H, W)", layouts, float_only=True)
        if spec.shape[1] not in (None, 3):
            raise ConfigError(f"{session.label} input 'pixel_values' has {spec.shape[1]} channels; expected 3 (RGB)")
        static = (spec.shape[2], spec.shape[3]) if spec.shape[2] and spec.shape[3] else None
        if config.image_size is not None:
            preprocessing = preprocessing.with_crop((config.image_size, config.image_size))
        elif static is not None and not has_file and preprocessing.output_size != static:
            preprocessing = preprocessing.with_crop(static)
        size = preprocessing.output_size
        if static is not None and size != static:
            why = "image_size" if config.image_size is not None else "preprocessor_config.json"
            raise ConfigError(
                f"{session.label} takes {static[0]}x{static[1]} images but the preprocessing ({why}) gives "
                f"{'images of varying size' if size is None else f'{size[0]}x{size[1]}'}; set image_size to "
                f"{static[0]} or fix the preprocessor config"
            )
        self.spec, self.preprocessing, self.batch = spec, preprocessing, spec.static_batch

    def dummy(self) -> np.ndarray:
        """A zero image batch (the static batch, else one row) for a joint graph asked for texts."""
        h, w = self.preprocessing.output_size or (self.preprocessing.resize or 224,) * 2  # type: ignore[misc]
        return np.zeros((self.batch or 1, 3, h, w), dtype=np.float32)


class _TextInput:
    """``input_ids`` [+ ``attention_mask``] of one session with the tokenizer fitted to its sequence axis."""

    def __init__(self, session: OnnxSession, tokenizer: ClipTokenizer, layouts: str) -> None:
        spec = _require_input(session, "input_ids", 2, "token ids (B, L)", layouts, float_only=False)
        self.mask = None
        if "attention_mask" in session.inputs:
            self.mask = _require_input(session, "attention_mask", 2, "attention mask (B, L)", layouts)
            if None not in (self.mask.shape[1], spec.shape[1]) and self.mask.shape[1] != spec.shape[1]:
                raise ConfigError(
                    f"{session.label}: attention_mask has length {self.mask.shape[1]} but input_ids {spec.shape[1]}"
                )
        length = spec.shape[1] or (self.mask.shape[1] if self.mask is not None else None)
        if length is not None and length != tokenizer.max_length:
            tokenizer = tokenizer.with_max_length(length)
        self.spec, self.tokenizer, self.batch = spec, tokenizer, spec.static_batch
        self._warned = False

    def encode(self, texts: list[str]) -> tuple[Tensor, Tensor]:
        """(B, L) int64 ids and (B, L) int64 mask (1 over each text's tokens, 0 over its padding)."""
        encodings = self.tokenizer.tokenizer.encode_batch(list(texts))
        length = self.tokenizer.max_length
        ids = torch.tensor([e.ids for e in encodings], dtype=torch.int64).reshape(len(texts), length)
        mask = torch.tensor([e.mask for e in encodings], dtype=torch.int64).reshape(len(texts), length)
        if not self._warned and any(e.truncated for e in encodings):
            logger.warning("some texts are longer than %d tokens and were truncated (the end token is kept)", length)
            self._warned = True
        return ids, mask

    def feeds(self, ids: Tensor, mask: Tensor) -> dict[str, Tensor]:
        feeds = {"input_ids": ids}
        if self.mask is not None:
            feeds["attention_mask"] = mask
        return feeds

    def dummy(self) -> dict[str, Tensor]:
        """The empty text (start and end token), the static batch or one row, for a joint graph asked for
        images."""
        ids, mask = self.encode([""] * (self.batch or 1))
        return self.feeds(ids, mask)


def _check_images(images: Tensor, what: str) -> None:
    if not isinstance(images, Tensor) or images.ndim != 4 or images.shape[-1] != 3:
        shape = list(images.shape) if isinstance(images, Tensor) else type(images).__name__
        raise ValueError(f"{what}.embed_images takes (B, H, W, 3) images in [0, 1]; got {shape}")


def _check_texts(texts: Sequence[str], what: str) -> list[str]:
    if isinstance(texts, str) or not all(isinstance(t, str) for t in texts):
        raise ValueError(f"{what}.embed_texts takes a list of strings")
    return list(texts)


# ---------------------------------------------------------------------------------------------- encoders
class OnnxClipEncoder:
    """CLIP on onnxruntime (see the module docstring): an :class:`~gaussedit.protocols.Encoder`.

    Attributes:
        name: ``"clip-onnx:<folder name>"``.
        fingerprint: :func:`files_fingerprint` of the graphs, tokenizer files and preprocessor config, with the
            effective preprocessing mixed in.
        has_text: True.
        layout: "joint" or "split".
        preprocessing: the :class:`Preprocessing` applied to images.
        tokenizer: the CLIP tokenizer (padded/truncated to the graph's sequence length).
        device: where embeddings are returned.
    """

    has_text = True

    def __init__(self, config: OnnxEncoderConfig, device: torch.device | str = "cpu") -> None:
        what = "clip-onnx"
        root = _root(config, what, CLIP_LAYOUTS)
        text_file, vision_file = (
            _graph(root, "text_model", config.variant),
            _graph(root, "vision_model", config.variant),
        )
        joint_file = _graph(root, "model", config.variant)
        if text_file is not None and vision_file is not None:
            self.layout, files = "split", [text_file, vision_file]
        elif joint_file is not None:
            self.layout, files = "joint", [joint_file]
        else:
            suffix = f"_{config.variant}" if config.variant else ""
            found = text_file or vision_file
            detail = f" (found only {found.relative_to(root).as_posix()})" if found is not None else ""
            raise ConfigError(
                f"{what}: {root} has neither model{suffix}.onnx nor text_model{suffix}.onnx + "
                f"vision_model{suffix}.onnx{detail}; {CLIP_LAYOUTS}"
            )
        sessions = [_session(f, root, config) for f in files]
        self.text_session, self.vision_session = sessions[0], sessions[-1]
        if self.layout == "joint" and "input_ids" not in self.text_session.inputs:
            have = ", ".join(self.text_session.inputs) or "none"
            raise ConfigError(
                f"{self.text_session.label} has no input 'input_ids' (its inputs are: {have}): an image-only export "
                f"(DINOv2: use dino-onnx)?; {CLIP_LAYOUTS}"
            )
        tokenizer_folder, tokenizer_files = _tokenizer_folder(root, what)
        preprocessor = _preprocessor_file(root, files[0])
        preprocessing = read_preprocessing(preprocessor, CLIP_PREPROCESSING)
        tokenizer = load_clip_tokenizer(tokenizer_folder)
        self.text = _TextInput(self.text_session, tokenizer, CLIP_LAYOUTS)
        self.image = _ImageInput(self.vision_session, preprocessing, config, preprocessor.is_file(), CLIP_LAYOUTS)
        self.text_output = _require_output(
            self.text_session, "text_embeds", 2, "projected text embeddings (B, E)", CLIP_LAYOUTS
        )
        self.image_output = _require_output(
            self.vision_session, "image_embeds", 2, "projected image embeddings (B, E)", CLIP_LAYOUTS
        )
        if self.layout == "split":
            for session, other in ((self.text_session, "pixel_values"), (self.vision_session, "input_ids")):
                if other in session.inputs:
                    raise ConfigError(f"{session.label} takes {other!r}: it is not a single tower; {CLIP_LAYOUTS}")
        self.preprocessing, self.tokenizer = self.image.preprocessing, self.text.tokenizer
        self.config, self.device = config, torch.device(device)
        self.name = f"{what}:{root.resolve().name}"
        whole = tokenizer_files + ([preprocessor] if preprocessor.is_file() else [])
        extra = f"{self.layout}\0{self.tokenizer.max_length}\0{self.preprocessing.describe()}"
        self.fingerprint = files_fingerprint(root, files, whole, extra)
        logger.info(
            "%s: %s layout (%s), images %s, texts %d tokens",
            self.name,
            self.layout,
            ", ".join(f"{s.label}: {np.dtype(s.inputs[n].dtype).name}" for s, n in self._graph_inputs()),
            self.preprocessing.output_size,
            self.tokenizer.max_length,
        )

    def _graph_inputs(self) -> list[tuple[OnnxSession, str]]:
        if self.layout == "joint":
            return [(self.vision_session, "pixel_values")]
        return [(self.text_session, "input_ids"), (self.vision_session, "pixel_values")]

    def _dim(self, spec: TensorSpec) -> int | None:
        return spec.shape[-1] if spec.rank == 2 else None

    @torch.no_grad()
    def embed_images(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) float in [0, 1] -> (B, E) float32 image embeddings (on :attr:`device`), no gradient."""
        _check_images(images, self.name)
        pixels = self.preprocessing(images).cpu()
        rows = pixels.shape[0]
        name = self.image_output.name
        if rows == 0:
            return self._empty(self.image_output, lambda: self.embed_images(images.new_zeros(1, 8, 8, 3)))
        extra = self.text.dummy() if self.layout == "joint" else {}

        def run(part: slice, pad: int) -> Tensor:
            feeds = {**extra, "pixel_values": padded(pixels[part], pad)}
            return _embeddings(
                _run(self.vision_session, feeds, name), part.stop - part.start + pad, self.vision_session, name
            )

        out = run_in_batches(rows, self.image.batch or self.config.max_batch, run, static=bool(self.image.batch))
        return out.to(self.device)

    @torch.no_grad()
    def embed_texts(self, texts: list[str]) -> Tensor:
        """B texts -> (B, E) float32 text embeddings in the image space (on :attr:`device`), no gradient."""
        texts = _check_texts(texts, self.name)
        if not texts:
            return self._empty(self.text_output, lambda: self.embed_texts([""]))
        ids, mask = self.text.encode(texts)
        extra = {"pixel_values": self.image.dummy()} if self.layout == "joint" else {}
        name = self.text_output.name

        def run(part: slice, pad: int) -> Tensor:
            feeds = {**extra, **self.text.feeds(padded(ids[part], pad), padded(mask[part], pad))}
            return _embeddings(
                _run(self.text_session, feeds, name), part.stop - part.start + pad, self.text_session, name
            )

        out = run_in_batches(len(texts), self.text.batch or self.config.max_batch, run, static=bool(self.text.batch))
        return out.to(self.device)

    def _empty(self, spec: TensorSpec, probe: Callable[[], Tensor]) -> Tensor:
        dim = self._dim(spec)
        if dim is None:
            dim = probe().shape[1]
        return torch.zeros(0, dim, dtype=torch.float32, device=self.device)


class OnnxDinoEncoder:
    """DINOv2 on onnxruntime (see the module docstring): an image-only :class:`~gaussedit.protocols.Encoder`.

    Attributes:
        name: ``"dino-onnx:<folder name>"``.
        fingerprint: :func:`files_fingerprint` of the graph and preprocessor config, with the effective
            preprocessing mixed in.
        has_text: False (:meth:`embed_texts` raises).
        output: "pooler_output" or "last_hidden_state" (then its class token, row 0).
        preprocessing: the :class:`Preprocessing` applied to images.
        device: where embeddings are returned.
    """

    has_text = False

    def __init__(self, config: OnnxEncoderConfig, device: torch.device | str = "cpu") -> None:
        what = "dino-onnx"
        root = _root(config, what, DINO_LAYOUTS)
        file = _graph(root, "model", config.variant)
        if file is None:
            suffix = f"_{config.variant}" if config.variant else ""
            raise ConfigError(f"{what}: {root} has no model{suffix}.onnx; {DINO_LAYOUTS}")
        self.session = _session(file, root, config)
        if "input_ids" in self.session.inputs:
            raise ConfigError(
                f"{self.session.label} takes 'input_ids': it is a text (CLIP) export; use clip-onnx for it"
            )
        preprocessor = _preprocessor_file(root, file)
        preprocessing = read_preprocessing(preprocessor, DINO_PREPROCESSING)
        self.image = _ImageInput(self.session, preprocessing, config, preprocessor.is_file(), DINO_LAYOUTS)
        if "pooler_output" in self.session.outputs:
            self.output = "pooler_output"
            self.output_spec = _require_output(self.session, "pooler_output", 2, "class token (B, D)", DINO_LAYOUTS)
        elif "last_hidden_state" in self.session.outputs:
            self.output = "last_hidden_state"
            self.output_spec = _require_output(
                self.session, "last_hidden_state", 3, "tokens (B, N, D), class token first", DINO_LAYOUTS
            )
        else:
            have = ", ".join(self.session.outputs) or "none"
            raise ConfigError(
                f"{self.session.label} has neither 'pooler_output' nor 'last_hidden_state' (its outputs are: "
                f"{have}); {DINO_LAYOUTS}"
            )
        self.preprocessing = self.image.preprocessing
        self.config, self.device = config, torch.device(device)
        self.name = f"{what}:{root.resolve().name}"
        whole = [preprocessor] if preprocessor.is_file() else []
        self.fingerprint = files_fingerprint(root, [file], whole, f"{self.output}\0{self.preprocessing.describe()}")
        logger.info(
            "%s: %s (%s) -> %s, images %s",
            self.name,
            self.session.label,
            np.dtype(self.image.spec.dtype).name,
            self.output,
            self.preprocessing.output_size,
        )

    @torch.no_grad()
    def embed_images(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) float in [0, 1] -> (B, D) float32 class-token embeddings (on :attr:`device`), no
        gradient."""
        _check_images(images, self.name)
        pixels = self.preprocessing(images).cpu()
        rows = pixels.shape[0]
        if rows == 0:
            dim = self.output_spec.shape[-1] if self.output_spec.rank else None
            dim = dim or self.embed_images(images.new_zeros(1, 8, 8, 3)).shape[1]
            return torch.zeros(0, dim, dtype=torch.float32, device=self.device)

        def run(part: slice, pad: int) -> Tensor:
            out = _run(self.session, {"pixel_values": padded(pixels[part], pad)}, self.output)
            n = part.stop - part.start + pad
            if self.output == "last_hidden_state":
                if out.ndim != 3 or out.shape[0] != n:
                    raise ConfigError(
                        f"{self.session.label} output 'last_hidden_state' came back {list(out.shape)}; "
                        f"expected ({n}, N, D) tokens"
                    )
                out = out[:, 0]
            return _embeddings(out, n, self.session, self.output)

        out = run_in_batches(rows, self.image.batch or self.config.max_batch, run, static=bool(self.image.batch))
        return out.to(self.device)

    def embed_texts(self, texts: list[str]) -> Tensor:
        """Always raises: DINO has no text tower."""
        raise ConfigError("dino-onnx embeds images only; use clip-onnx for text embeddings")


# ---------------------------------------------------------------------------------------------- specs
def load_clip_encoder(config: OnnxEncoderConfig, *, device: torch.device | str = "cpu") -> OnnxClipEncoder:
    """Load a CLIP export folder (:data:`CLIP_LAYOUTS`).

    Raises:
        ConfigError: a missing file, input or output, a wrong rank, an unknown provider, or a preprocessing that
            does not fit the graph; one line, naming what is wrong and the accepted layouts.
    """
    return OnnxClipEncoder(config, device)


def load_dino_encoder(config: OnnxEncoderConfig, *, device: torch.device | str = "cpu") -> OnnxDinoEncoder:
    """Load a DINOv2 export folder (:data:`DINO_LAYOUTS`); raises ConfigError as :func:`load_clip_encoder`."""
    return OnnxDinoEncoder(config, device)


def _build_clip(config: OnnxEncoderConfig, context: BuildContext) -> OnnxClipEncoder:
    return load_clip_encoder(config, device=context.device)


def _build_dino(config: OnnxEncoderConfig, context: BuildContext) -> OnnxDinoEncoder:
    return load_dino_encoder(config, device=context.device)


CLIP_SPEC = ComponentSpec(
    kind="encoder",
    description="CLIP image/text embeddings from an ONNX export (optimum joint model.onnx or split towers)",
    config=OnnxEncoderConfig,
    build=_build_clip,
)

DINO_SPEC = ComponentSpec(
    kind="encoder",
    description="DINOv2 image embeddings (class token) from an ONNX export's model.onnx",
    config=OnnxEncoderConfig,
    build=_build_dino,
)
