"""Masks made elsewhere (a painting program, SAM's demo, another tool) for the views of a cameras file or orbit.

A folder holds one PNG (or JPEG) per view it masks, named after the view: the view's image name with its suffix
replaced (``r_0.png`` for NeRF's ``images/r_0``, ``DSC_0012.png`` for COLMAP's ``DSC_0012.JPG``) or by its place
(``view_000.png``, ``view_001.png``, ... as ``gaussedit render`` names the orbit's views). A mask's value is its
alpha channel when it has a varying one (a cut-out), else its grey level: white (1) on the object, black (0) off
it; soft values are kept. Views without a mask are left out.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import torch
from torch import Tensor

from gaussedit.errors import ConfigError

logger = logging.getLogger(__name__)

MASK_SUFFIXES = (".png", ".jpg", ".jpeg")


def find_view_mask(folder: Path, name: str, index: int) -> Path | None:
    """The mask file in ``folder`` for view ``index`` named ``name`` (module docstring), or None."""
    stem = Path(name).stem if name else ""
    for base in ([stem] if stem else []) + [f"view_{index:03d}"]:
        for suffix in MASK_SUFFIXES:
            for candidate in (folder / f"{base}{suffix}", folder / f"{base}{suffix.upper()}"):
                if candidate.is_file():
                    return candidate
    return None


def load_mask(path: Path, width: int, height: int, view: str) -> Tensor:
    """(H, W) float32 in [0, 1] from one mask file (module docstring).

    Raises:
        ConfigError: not a readable image, or not ``width`` x ``height``.
    """
    from gaussedit.io.images import load_image

    image = load_image(path, mode="LA", label=str(path))
    h, w = image.shape[:2]
    if (w, h) != (width, height):
        raise ConfigError(f"{path}: the mask is {w}x{h} but view {view} is {width}x{height}; a mask must have its "
                          "view's size")  # fmt: skip
    grey, alpha = image[..., 0], image[..., 1]
    return (alpha if float(alpha.min()) < float(alpha.max()) else grey).contiguous()


def load_view_masks(folder: str | Path, names: Sequence[str], width: int, height: int) -> tuple[Tensor, list[int]]:
    """The masks in ``folder`` for views ``names`` of one size: (M, H, W) float32 and the M view indices they mask.

    Raises:
        ConfigError: no such folder, no mask matching any view, a mask that cannot be read or has the wrong size.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(f"--masks {str(folder)!r}: no such folder")
    masks, used = [], []
    for i, name in enumerate(names):
        path = find_view_mask(folder, name, i)
        if path is not None:
            masks.append(load_mask(path, width, height, name or f"view_{i:03d}"))
            used.append(i)
    if not masks:
        first = Path(names[0]).stem if names and names[0] else "view_000"
        raise ConfigError(f"--masks {str(folder)!r}: no mask matches a view; name them after the views' images "
                          f"({first}.png) or by place (view_000.png, ...)")  # fmt: skip
    if len(used) < len(names):
        logger.info("%d of %d views have a mask in %s; the others are left out", len(used), len(names), folder)
    return torch.stack(masks), used


__all__ = ["MASK_SUFFIXES", "find_view_mask", "load_mask", "load_view_masks"]
