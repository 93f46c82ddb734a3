"""Writing selection files (:mod:`gaussedit.scene.selection` reads them): a ``mask`` tensor and metadata in one
safetensors file, written atomically."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from gaussedit.io.atomic import atomic_write
from gaussedit.scene.selection import Selection


def save_selection(selection: Selection, path: str | os.PathLike[str]) -> Path:
    """Write ``selection`` to ``path`` (``.safetensors``) atomically; it is :attr:`Selection.path` from then on.

    Returns:
        The path written.
    """
    from safetensors.torch import save

    path = Path(path)
    data = save({"mask": selection.mask.to(torch.uint8).contiguous()}, metadata=selection.file_metadata())
    with atomic_write(path) as f:
        f.write(data)
    selection.path = path
    return path


__all__ = ["save_selection"]
