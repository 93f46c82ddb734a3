"""Images: renders (float tensors in [0, 1]) to 8-bit PNG files written atomically, and image files read back."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch
from torch import Tensor


def to_uint8(image: Tensor) -> np.ndarray:
    """(H, W, C) float in [0, 1] -> (H, W, C) uint8, rounded to nearest (values outside [0, 1] are clipped)."""
    if image.ndim != 3 or image.shape[-1] not in (1, 3, 4):
        raise ValueError(f"image has shape {tuple(image.shape)}; expected (H, W, 1|3|4)")
    array = image.detach().float().cpu().clamp(0, 1).numpy()
    return np.round(array * 255.0).astype(np.uint8)


def image_grid(images: Tensor, columns: int | None = None, pad: int = 2) -> Tensor:
    """(B, H, W, C) -> one (rows·H + pads, columns·W + pads, C) image, row-major, white padding."""
    b, h, w, c = images.shape
    columns = columns or min(b, 4)
    rows = (b + columns - 1) // columns
    grid = torch.ones(rows * h + (rows - 1) * pad, columns * w + (columns - 1) * pad, c, dtype=images.dtype)
    for i in range(b):
        r, col = divmod(i, columns)
        grid[r * (h + pad) : r * (h + pad) + h, col * (w + pad) : col * (w + pad) + w] = images[i].detach().cpu()
    return grid


def save_png(image: Tensor, path: str | Path) -> None:
    """Write a (H, W, 1|3|4) float image in [0, 1] as an 8-bit PNG, atomically."""
    from PIL import Image

    from gaussedit.io.atomic import atomic_write

    array = to_uint8(image)
    if array.shape[-1] == 1:
        array = array[..., 0]
    buffer = io.BytesIO()
    Image.fromarray(array).save(buffer, format="PNG")
    with atomic_write(path) as f:
        f.write(buffer.getvalue())


def load_image(
    path: str | Path, *, mode: str = "RGB", background: tuple[float, float, float] | None = None, label: str = ""
) -> Tensor:
    """An image file as an (H, W, C) float32 tensor in [0, 1] (C = 3 for ``mode`` "RGB", 1 for "L").

    With ``background`` an RGB image's transparency is composited over that colour; without, PIL's conversion
    drops it.

    Raises:
        GaussEditError: the file is missing or not an image PIL can read; the message starts with ``label`` (default
            the path).
    """
    from PIL import Image, UnidentifiedImageError

    from gaussedit.errors import GaussEditError

    path = Path(path)
    where = label or str(path)
    if not path.is_file():
        raise GaussEditError(f"{where}: no such image file")
    try:
        with Image.open(path) as image:
            image.load()
            converted = image.convert("RGBA" if background is not None and mode == "RGB" else mode)
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        message = f"{where} is not a readable image ({type(exc).__name__}); pass a PNG or JPEG file"
        raise GaussEditError(message) from None
    array = np.asarray(converted, dtype=np.float32) / 255.0
    if array.ndim == 2:
        array = array[..., None]
    if background is not None and mode == "RGB":
        rgb, alpha = array[..., :3], array[..., 3:]
        array = rgb * alpha + np.asarray(background, dtype=np.float32) * (1.0 - alpha)
    return torch.from_numpy(np.ascontiguousarray(array))
