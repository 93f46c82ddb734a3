"""How an image encoder export wants its pixels: resize, centre crop, rescale and normalise, read from the
export's ``preprocessor_config.json`` (transformers' CLIPImageProcessor / BitImageProcessor keys) or the model
family's defaults."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.models.files import read_json_object

RESAMPLE_MODES = {0: "nearest", 2: "bilinear", 3: "bicubic"}
"""PIL resample codes of ``preprocessor_config.json`` -> ``F.interpolate`` modes (antialiased but for nearest)."""


# ---------------------------------------------------------------------------------------------- preprocessing
@dataclass(frozen=True)
class Preprocessing:
    """Image preprocessing as transformers' image processors do it, in torch.

    Attributes:
        mean, std: per-channel normalisation (RGB), applied to [0, 1] values.
        resize: None (no resize), an int (the shortest side becomes it, the other side ``int(size · long /
            short)``, as transformers' ``shortest_edge``), or (H, W) (an exact size).
        crop: (H, W) of the centre crop, or None.
        resample: "bicubic", "bilinear" (both antialiased) or "nearest".
        normalize: apply mean/std.
    """

    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    resize: int | tuple[int, int] | None
    crop: tuple[int, int] | None
    resample: str = "bicubic"
    normalize: bool = True

    @property
    def output_size(self) -> tuple[int, int] | None:
        """(H, W) of every preprocessed image, or None when it follows the input's aspect ratio."""
        if self.crop is not None:
            return self.crop
        return self.resize if isinstance(self.resize, tuple) else None

    def with_crop(self, size: tuple[int, int]) -> Preprocessing:
        """The same preprocessing for a network input of ``size``: the crop becomes it, and the resize keeps its
        ratio to the old crop (or becomes ``size`` when there was no crop)."""
        h, w = int(size[0]), int(size[1])
        if self.crop is None:
            resize: int | tuple[int, int] | None = min(h, w) if isinstance(self.resize, int) else (h, w)
            return replace(self, resize=resize, crop=None if isinstance(resize, tuple) else (h, w))
        ratio = min(h, w) / min(self.crop)
        if isinstance(self.resize, int):
            resize = max(1, round(self.resize * ratio))
        elif isinstance(self.resize, tuple):
            resize = (
                max(1, round(self.resize[0] * h / self.crop[0])),
                max(1, round(self.resize[1] * w / self.crop[1])),
            )
        else:
            resize = None
        return replace(self, resize=resize, crop=(h, w))

    def describe(self) -> str:
        """One canonical line (fingerprints and logs)."""
        return (
            f"resize={self.resize} crop={self.crop} resample={self.resample} normalize={self.normalize} "
            f"mean={list(self.mean)} std={list(self.std)}"
        )

    def __call__(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) float in [0, 1] -> (B, 3, h, w) float32 network input (on the images' device)."""
        if not isinstance(images, Tensor) or images.ndim != 4 or images.shape[-1] != 3:
            shape = list(images.shape) if isinstance(images, Tensor) else type(images).__name__
            raise ValueError(f"images must be a (B, H, W, 3) tensor in [0, 1]; got {shape}")
        x = images.detach().to(torch.float32).permute(0, 3, 1, 2)
        x = self._resized(x)
        if self.crop is not None:
            x = centre_crop(x, self.crop)
        if self.normalize:
            mean = torch.tensor(self.mean, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
            std = torch.tensor(self.std, dtype=x.dtype, device=x.device).view(1, 3, 1, 1)
            x = (x - mean) / std
        return x.contiguous()

    def _resized(self, x: Tensor) -> Tensor:
        if self.resize is None:
            return x
        h, w = x.shape[-2:]
        if isinstance(self.resize, tuple):
            size = self.resize
        elif w <= h:
            size = (int(self.resize * h / w), self.resize)
        else:
            size = (self.resize, int(self.resize * w / h))
        if tuple(size) == (h, w):
            return x
        if self.resample == "nearest":
            return F.interpolate(x, size=size, mode="nearest")
        x = F.interpolate(x, size=size, mode=self.resample, align_corners=False, antialias=True)
        return x.clamp(0.0, 1.0)


def centre_crop(x: Tensor, size: tuple[int, int]) -> Tensor:
    """(B, C, H, W) -> (B, C, h, w) centre crop, zero-padded where the image is smaller (transformers' rule:
    offset ``(H - h) // 2``)."""
    ch, cw = size
    h, w = x.shape[-2:]
    if h < ch or w < cw:
        nh, nw = max(h, ch), max(w, cw)
        top, left = math.ceil((nh - h) / 2), math.ceil((nw - w) / 2)
        padded = x.new_zeros(*x.shape[:-2], nh, nw)
        padded[..., top : top + h, left : left + w] = x
        x, h, w = padded, nh, nw
    top, left = (h - ch) // 2, (w - cw) // 2
    return x[..., top : top + ch, left : left + cw]


CLIP_PREPROCESSING = Preprocessing(
    mean=(0.48145466, 0.4578275, 0.40821073),
    std=(0.26862954, 0.26130258, 0.27577711),
    resize=224,
    crop=(224, 224),
    resample="bicubic",
)
"""CLIP's preprocessing (``CLIPImageProcessor``'s defaults): shortest side 224, bicubic, centre crop 224."""


DINO_PREPROCESSING = Preprocessing(
    mean=(0.485, 0.456, 0.406),
    std=(0.229, 0.224, 0.225),
    resize=256,
    crop=(224, 224),
    resample="bicubic",
)
"""DINOv2's preprocessing (its ``preprocessor_config.json``): ImageNet mean/std, shortest side 256, crop 224."""


def _size(value: Any, key: str, where: str, *, allow_edge: bool) -> int | tuple[int, int]:
    def positive(v: Any) -> int:
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ConfigError(f"{where}: {key} holds {v!r}; expected a positive integer")
        return v

    if isinstance(value, dict):
        if "height" in value and "width" in value:
            return (positive(value["height"]), positive(value["width"]))
        if allow_edge and "shortest_edge" in value and "longest_edge" not in value:
            return positive(value["shortest_edge"])
        raise ConfigError(
            f"{where}: {key} is {value!r}; supported: an int, {{'shortest_edge': n}} or {{'height': h, 'width': w}}"
        )
    size = positive(value)
    return size if allow_edge else (size, size)


def _triple(value: Any, key: str, where: str) -> tuple[float, float, float]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (float(value),) * 3
    if (
        isinstance(value, list)
        and len(value) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
    ):
        return (float(value[0]), float(value[1]), float(value[2]))
    raise ConfigError(f"{where}: {key} is {value!r}; expected three numbers (R, G, B)")


def read_preprocessing(path: Path, defaults: Preprocessing) -> Preprocessing:
    """The preprocessing of ``preprocessor_config.json`` at ``path``: its keys over ``defaults`` (transformers
    merges a file with its processor class's defaults the same way); ``defaults`` when the file is absent.

    Raises:
        ConfigError: unreadable JSON, or a value of the wrong form (one line naming the key).
    """
    data = read_json_object(path, missing_ok=True, fix="re-export the preprocessor config")
    if not data:
        return defaults
    where = str(path)
    resize = defaults.resize
    if "size" in data:
        resize = _size(data["size"], "size", where, allow_edge=True)
    if data.get("do_resize", True) is False:
        resize = None
    crop = defaults.crop
    if "crop_size" in data:
        crop = _size(data["crop_size"], "crop_size", where, allow_edge=False)  # type: ignore[assignment]
    if data.get("do_center_crop", True) is False:
        crop = None
    resample = defaults.resample
    if "resample" in data:
        code = data["resample"]
        if code not in RESAMPLE_MODES:
            names = ", ".join(f"{k} ({v})" for k, v in RESAMPLE_MODES.items())
            raise ConfigError(f"{where}: resample is {code!r}; supported PIL codes: {names}")
        resample = RESAMPLE_MODES[code]
    mean = _triple(data["image_mean"], "image_mean", where) if "image_mean" in data else defaults.mean
    std = _triple(data["image_std"], "image_std", where) if "image_std" in data else defaults.std
    if min(std) <= 0:
        raise ConfigError(f"{where}: image_std is {list(std)}; every entry must be positive")
    normalize = data.get("do_normalize", True) is not False
    return Preprocessing(mean, std, resize, crop, resample, normalize)  # type: ignore[arg-type]
