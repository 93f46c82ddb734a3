"""clip-onnx and dino-onnx: tiny CLIP / DINOv2 exports made at test time, checked against the torch modules."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from gaussedit_onnx.preprocessing import (
    CLIP_PREPROCESSING,
    DINO_PREPROCESSING,
    Preprocessing,
    centre_crop,
    read_preprocessing,
)
from gaussedit_onnx.export import export_module
from gaussedit_onnx.tiny_encoders import (
    CLIP_MEAN,
    CLIP_STD,
    IMAGENET_MEAN,
    IMAGENET_STD,
    TinyEncoderExport,
    export_tiny_clip,
    export_tiny_dino,
)
from torch import nn

from gaussedit.errors import ConfigError
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit.protocols import Encoder
from gaussedit.registry import Registry

TEXTS = ["a photo of a cat", "a red cube on a stone", "dog", "", "the " * 60 + "horse"]
"""The last one is longer than 77 tokens (truncated, end token kept)."""

TOLERANCE = {"fp32": 1e-5, "fp16": 1e-2}


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry()


@pytest.fixture(scope="module")
def export(tmp_path_factory: pytest.TempPathFactory):
    """Export on first use, keyed by (kind, options); shared by the module."""
    made: dict[tuple, TinyEncoderExport] = {}

    def get(kind: str = "clip", **options) -> TinyEncoderExport:
        key = (kind, *sorted(options.items()))
        if key not in made:
            folder = Path(tmp_path_factory.mktemp(kind)) / f"tiny-{kind}"
            made[key] = (export_tiny_clip if kind == "clip" else export_tiny_dino)(folder, **options)
        return made[key]

    return get


def load(registry: Registry, name: str, folder: Path, **params):
    return registry.create("encoder", name, {"path": str(folder), "intra_op_threads": 1, **params})


def images(b: int, h: int, w: int, seed: int = 0) -> torch.Tensor:
    return torch.rand(b, h, w, 3, generator=torch.Generator().manual_seed(seed))


def reference_pixels(x: torch.Tensor, resize: int, crop: int, mean, std) -> torch.Tensor:
    """transformers' CLIP/BiT preprocessing written out: shortest side -> resize (bicubic, antialias), clip to
    [0, 1], centre crop, normalise; (B, H, W, 3) -> (B, 3, crop, crop)."""
    x = x.permute(0, 3, 1, 2)
    h, w = x.shape[-2:]
    size = (int(resize * h / w), resize) if w <= h else (resize, int(resize * w / h))
    x = F.interpolate(x, size=size, mode="bicubic", align_corners=False, antialias=True).clamp(0, 1)
    top, left = (size[0] - crop) // 2, (size[1] - crop) // 2
    x = x[..., top : top + crop, left : left + crop]
    return (x - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)


def reference_tokens(folder: Path, texts: list[str], length: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Ids padded to ``length`` and the true-length mask (start + content + end tokens, capped at ``length``)."""
    tokenizer = load_clip_tokenizer(folder).with_max_length(length)
    ids = tokenizer(texts)
    lengths = [min(len(tokenizer.content_ids(t)) + 2, length) for t in texts]
    mask = (torch.arange(length)[None, :] < torch.tensor(lengths)[:, None]).to(torch.int64)
    return ids, mask


def close(actual: torch.Tensor, expected: torch.Tensor, dtype: str) -> None:
    tol = TOLERANCE[dtype]
    assert actual.dtype == torch.float32 and actual.shape == expected.shape
    torch.testing.assert_close(actual, expected, atol=tol, rtol=tol)


def one_line_error(excinfo: pytest.ExceptionInfo) -> str:
    message = str(excinfo.value)
    assert "\n" not in message, message
    return message


# ---------------------------------------------------------------------------------------------- CLIP
CLIP_CASES = {
    "joint-fp32": {"layout": "joint"},
    "joint-fp16": {"layout": "joint", "dtype": "fp16"},
    "joint-fp32-static": {"layout": "joint", "batch": 2},
    "split-fp32": {"layout": "split"},
    "split-fp16-static-onnx-dir": {
        "layout": "split",
        "dtype": "fp16",
        "batch": 3,
        "onnx_subfolder": True,
        "tokenizer_subfolder": True,
    },
    "split-mask-static-length": {"layout": "split", "attention_mask": True, "sequence_length": 16},
}


@pytest.mark.parametrize("case", list(CLIP_CASES))
def test_clip_matches_torch(registry, export, case):
    options = CLIP_CASES[case]
    exp = export("clip", **options)
    dtype = options.get("dtype", "fp32")
    enc = load(registry, "clip-onnx", exp.folder)
    assert isinstance(enc, Encoder) and enc.has_text and enc.layout == options["layout"]
    assert enc.name == f"clip-onnx:{exp.folder.name}"

    x = torch.cat([images(4, 40, 48, seed=1), images(1, 40, 48, seed=2).flip(1)])
    pixels = reference_pixels(x, 32, 28, CLIP_MEAN, CLIP_STD)
    length = exp.options["sequence_length"]
    tokenizer_folder = exp.folder / "tokenizer" if options.get("tokenizer_subfolder") else exp.folder
    ids, mask = reference_tokens(tokenizer_folder, TEXTS, length)
    with torch.no_grad():
        want_images = exp.vision(pixels)
        want_texts = exp.text(ids, mask if exp.options["attention_mask"] else None)
    if options["layout"] == "joint":  # CLIPModel returns normalised embeddings
        want_images, want_texts = F.normalize(want_images, dim=-1), F.normalize(want_texts, dim=-1)
    close(enc.embed_images(x), want_images, dtype)
    close(enc.embed_texts(TEXTS), want_texts, dtype)
    assert enc.embed_texts([]).shape == (0, 16) and enc.embed_images(x[:0]).shape == (0, 16)


def test_clip_attention_mask_uses_true_lengths(registry, export):
    """The pad token is the end token here: a mask from ``ids != pad_id`` would drop the end token and pool
    the wrong position; the encoder's mask keeps it."""
    exp = export("clip", layout="joint")
    ids, mask = reference_tokens(exp.folder, TEXTS[:3], 77)
    tokenizer = load_clip_tokenizer(exp.folder)
    assert tokenizer.pad_id == tokenizer.eos_id
    wrong_mask = (ids != tokenizer.pad_id).to(torch.int64)
    with torch.no_grad():
        right = F.normalize(exp.text(ids, mask), dim=-1)
        wrong = F.normalize(exp.text(ids, wrong_mask), dim=-1)
    assert (right - wrong).abs().max() > 1e-2
    enc = load(registry, "clip-onnx", exp.folder)
    close(enc.embed_texts(TEXTS[:3]), right, "fp32")


def test_clip_tokenizer_json_and_variant(registry, export, tmp_path):
    """transformers.js: ``tokenizer.json`` only, graphs under ``onnx/`` with a suffix picked by ``variant``."""
    exp = export("clip", layout="split")
    plain = load(registry, "clip-onnx", exp.folder)
    folder = tmp_path / "xenova"
    (folder / "onnx").mkdir(parents=True)
    for stem in ("text_model", "vision_model"):
        shutil.copy(exp.folder / f"{stem}.onnx", folder / "onnx" / f"{stem}_fp16.onnx")
    shutil.copy(exp.folder / "preprocessor_config.json", folder)
    (folder / "tokenizer.json").write_text(plain.tokenizer.tokenizer.to_json(), encoding="utf-8")
    for name in ("tokenizer_config.json", "special_tokens_map.json"):
        shutil.copy(exp.folder / name, folder)
    _expect(registry, "clip-onnx", folder, "neither model.onnx nor text_model.onnx")
    enc = load(registry, "clip-onnx", folder, variant="fp16")
    assert enc.text_session.label == "onnx/text_model_fp16.onnx"
    assert enc.embed_texts(TEXTS).numpy().tobytes() == plain.embed_texts(TEXTS).numpy().tobytes()
    x = images(2, 30, 40, seed=7)
    assert enc.embed_images(x).numpy().tobytes() == plain.embed_images(x).numpy().tobytes()


def test_clip_chunks_dynamic_batch(registry, export):
    exp = export("clip", layout="split")
    full = load(registry, "clip-onnx", exp.folder)
    small = load(registry, "clip-onnx", exp.folder, max_batch=2)
    x = images(5, 30, 30, seed=3)
    close(small.embed_images(x), full.embed_images(x), "fp32")
    close(small.embed_texts(TEXTS), full.embed_texts(TEXTS), "fp32")


def test_clip_deterministic_and_fingerprint(registry, export):
    exp = export("clip", layout="joint")
    a, b = load(registry, "clip-onnx", exp.folder), load(registry, "clip-onnx", exp.folder)
    x = images(3, 36, 36, seed=4)
    first = a.embed_images(x)
    assert first.numpy().tobytes() == a.embed_images(x).numpy().tobytes() == b.embed_images(x).numpy().tobytes()
    assert a.embed_texts(TEXTS).numpy().tobytes() == b.embed_texts(TEXTS).numpy().tobytes()
    assert a.fingerprint == b.fingerprint and len(a.fingerprint) == 16
    other = load(registry, "clip-onnx", export("clip", layout="joint", dtype="fp16").folder)
    assert other.fingerprint != a.fingerprint
    assert load(registry, "clip-onnx", exp.folder, image_size=28).fingerprint == a.fingerprint
    # the same folder copied elsewhere keeps its fingerprint
    copy = exp.folder.parent / "copy" / exp.folder.name
    shutil.copytree(exp.folder, copy)
    assert load(registry, "clip-onnx", copy).fingerprint == a.fingerprint


def test_clip_without_preprocessor_config_follows_static_graph(registry, export):
    exp = export("clip", layout="split", preprocessor=False)
    enc = load(registry, "clip-onnx", exp.folder)
    assert enc.preprocessing.crop == (28, 28) and enc.preprocessing.resize == 28
    assert enc.preprocessing.mean == CLIP_PREPROCESSING.mean and enc.preprocessing.resample == "bicubic"
    x = images(2, 28, 35, seed=5)
    with torch.no_grad():
        want = exp.vision(reference_pixels(x, 28, 28, CLIP_MEAN, CLIP_STD))
    close(enc.embed_images(x), want, "fp32")


def test_clip_image_size_must_fit_static_graph(registry, export):
    exp = export("clip", layout="split")
    with pytest.raises(ConfigError) as excinfo:
        load(registry, "clip-onnx", exp.folder, image_size=32)
    message = one_line_error(excinfo)
    assert "takes 28x28 images" in message and "32x32" in message


def test_clip_rejects_bad_images_and_texts(registry, export):
    enc = load(registry, "clip-onnx", export("clip", layout="split").folder)
    with pytest.raises(ValueError, match=r"\(B, H, W, 3\)"):
        enc.embed_images(torch.rand(2, 3, 28, 28))
    with pytest.raises(ValueError, match="list of strings"):
        enc.embed_texts("a cat")


# ---------------------------------------------------------------------------------------------- DINO
DINO_CASES = {
    "fp32": {},
    "fp16": {"dtype": "fp16"},
    "last-hidden-only": {"pooler": False},
    "static-batch-onnx-dir": {"batch": 2, "onnx_subfolder": True},
}


@pytest.mark.parametrize("case", list(DINO_CASES))
def test_dino_matches_torch(registry, export, case):
    options = DINO_CASES[case]
    exp = export("dino", **options)
    enc = load(registry, "dino-onnx", exp.folder)
    assert isinstance(enc, Encoder) and not enc.has_text
    assert enc.name == f"dino-onnx:{exp.folder.name}"
    assert enc.output == ("pooler_output" if options.get("pooler", True) else "last_hidden_state")
    x = images(5, 44, 36, seed=6)
    with torch.no_grad():
        want = exp.vision(reference_pixels(x, 32, 28, IMAGENET_MEAN, IMAGENET_STD))[1]
    close(enc.embed_images(x), want, options.get("dtype", "fp32"))
    first = enc.embed_images(x)
    assert first.numpy().tobytes() == enc.embed_images(x).numpy().tobytes()


def test_dino_embeds_images_only(registry, export):
    enc = load(registry, "dino-onnx", export("dino").folder)
    with pytest.raises(ConfigError) as excinfo:
        enc.embed_texts(["a cat"])
    assert "dino-onnx embeds images only" in one_line_error(excinfo)


def test_dino_defaults_without_preprocessor_config(registry, export):
    exp = export("dino", preprocessor=False)
    enc = load(registry, "dino-onnx", exp.folder)
    # DINOv2's 256 / 224 ratio kept for the graph's static 28 x 28 input
    assert enc.preprocessing.crop == (28, 28) and enc.preprocessing.resize == round(256 * 28 / 224)
    assert enc.preprocessing.mean == DINO_PREPROCESSING.mean


# ---------------------------------------------------------------------------------------------- preprocessing
def test_preprocessing_sizes_and_crop():
    pre = Preprocessing(CLIP_MEAN, CLIP_STD, resize=32, crop=(28, 28))
    assert pre(images(2, 40, 48)).shape == (2, 3, 28, 28)
    no_crop = Preprocessing(CLIP_MEAN, CLIP_STD, resize=32, crop=None, normalize=False)
    assert no_crop(images(1, 40, 48)).shape == (1, 3, 32, 38)  # int(32 * 48 / 40)
    assert no_crop(images(1, 48, 40)).shape == (1, 3, 38, 32)
    x = torch.ones(1, 3, 4, 6)
    padded = centre_crop(x, (6, 6))  # taller than the image: zero rows above and below
    assert padded.shape == (1, 3, 6, 6) and padded[..., 0, :].abs().sum() == 0 and padded[..., 1:5, :].min() == 1
    assert Preprocessing(CLIP_MEAN, CLIP_STD, 256, (224, 224)).with_crop((448, 448)).resize == 512


def test_preprocessor_config_forms(tmp_path):
    path = tmp_path / "preprocessor_config.json"
    path.write_text('{"size": 40, "crop_size": 36, "resample": 2, "image_mean": 0.5, "image_std": [0.5, 0.5, 0.5]}')
    pre = read_preprocessing(path, CLIP_PREPROCESSING)
    assert (pre.resize, pre.crop, pre.resample, pre.mean) == (40, (36, 36), "bilinear", (0.5, 0.5, 0.5))
    path.write_text('{"size": {"height": 30, "width": 20}, "do_center_crop": false}')
    pre = read_preprocessing(path, CLIP_PREPROCESSING)
    assert pre.resize == (30, 20) and pre.crop is None and pre.output_size == (30, 20)
    for bad, key in (('{"resample": 1}', "resample"), ('{"size": {"longest_edge": 3}}', "size")):
        path.write_text(bad)
        with pytest.raises(ConfigError) as excinfo:
            read_preprocessing(path, CLIP_PREPROCESSING)
        assert key in one_line_error(excinfo)


# ---------------------------------------------------------------------------------------------- malformed exports
class _WrongRank(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.proj = nn.Linear(3, 16)

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        return self.proj(pixel_values.mean(-1))


class _Unprojected(nn.Module):
    def __init__(self, vision: nn.Module) -> None:
        super().__init__()
        self.vision = vision

    def forward(self, pixel_values: torch.Tensor) -> torch.Tensor:
        return self.vision.vision(pixel_values)[:, 0]


def _copy(exp: TinyEncoderExport, tmp_path: Path) -> Path:
    folder = tmp_path / exp.folder.name
    shutil.copytree(exp.folder, folder)
    return folder


def _expect(registry, name: str, folder: Path, *needles: str) -> None:
    with pytest.raises(ConfigError) as excinfo:
        load(registry, name, folder)
    message = one_line_error(excinfo)
    for needle in needles:
        assert needle in message, message


def test_malformed_clip_files(registry, export, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    _expect(registry, "clip-onnx", empty, "neither model.onnx nor text_model.onnx + vision_model.onnx", "accepted")
    _expect(registry, "clip-onnx", tmp_path / "absent", "is not a folder")

    split = _copy(export("clip", layout="split"), tmp_path / "a")
    (split / "vision_model.onnx").unlink()
    _expect(registry, "clip-onnx", split, "found only text_model.onnx", "accepted layouts")

    joint = _copy(export("clip", layout="joint"), tmp_path / "b")
    (joint / "vocab.json").unlink()
    (joint / "merges.txt").unlink()
    _expect(registry, "clip-onnx", joint, "has no tokenizer", "accepted layouts")

    dino = export("dino")
    _expect(registry, "clip-onnx", dino.folder, "model.onnx has no input 'input_ids'", "dino-onnx", "accepted")
    clip = export("clip", layout="joint")
    _expect(registry, "dino-onnx", clip.folder, "takes 'input_ids'", "use clip-onnx")


def test_malformed_clip_graphs(registry, export, tmp_path):
    base = export("clip", layout="split")
    unprojected = _copy(base, tmp_path / "a")
    export_module(
        _Unprojected(base.vision),
        [torch.rand(1, 3, 28, 28)],
        unprojected / "vision_model.onnx",
        input_names=["pixel_values"],
        output_names=["pooler_output"],
    )
    _expect(registry, "clip-onnx", unprojected, "vision_model.onnx has no output 'image_embeds'", "pooler_output")

    rank = _copy(base, tmp_path / "b")
    export_module(
        _WrongRank(),
        [torch.rand(1, 3, 5)],
        rank / "vision_model.onnx",
        input_names=["pixel_values"],
        output_names=["image_embeds"],
    )
    _expect(registry, "clip-onnx", rank, "input 'pixel_values' has rank 3", "expected rank 4", "accepted layouts")

    external = tmp_path / "c" / "clip"
    exp = export("clip", layout="split")
    shutil.copytree(exp.folder, external)
    export_module(
        exp.vision,
        [torch.rand(1, 3, 28, 28)],
        external / "vision_model.onnx",
        input_names=["pixel_values"],
        output_names=["image_embeds"],
        external_data="vision_model.onnx_data",
    )
    assert load(registry, "clip-onnx", external).layout == "split"
    (external / "vision_model.onnx_data").unlink()
    _expect(registry, "clip-onnx", external, "vision_model.onnx_data, which is missing")


def test_malformed_dino(registry, export, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    _expect(registry, "dino-onnx", empty, "has no model.onnx", "accepted layout")
    folder = _copy(export("dino"), tmp_path / "a")
    export_module(
        export("dino").vision,
        [torch.rand(1, 3, 28, 28)],
        folder / "model.onnx",
        input_names=["pixel_values"],
        output_names=["tokens", "features"],
    )
    _expect(registry, "dino-onnx", folder, "neither 'pooler_output' nor 'last_hidden_state'", "tokens, features")
    (folder / "preprocessor_config.json").write_text('{"image_std": [0, 1, 1]}')
    _expect(registry, "dino-onnx", folder, "image_std")


def test_config_validation(registry, export):
    folder = export("clip", layout="split").folder
    for params, needle in (({"max_batch": 0}, "max_batch"), ({"image_size": 0}, "image_size")):
        with pytest.raises(ConfigError) as excinfo:
            load(registry, "clip-onnx", folder, **params)
        assert needle in one_line_error(excinfo)
    with pytest.raises(ConfigError) as excinfo:
        load(registry, "clip-onnx", folder, providers=["NoSuchExecutionProvider"])
    assert "NoSuchExecutionProvider" in one_line_error(excinfo)
