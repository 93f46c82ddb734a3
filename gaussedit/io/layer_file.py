"""Layer files (:class:`gaussedit.scene.layer.EditLayer`): one safetensors file, written atomically.

Tensors: ``removed_bits`` (uint8, the source's rows as a little-endian bit mask, 1 = removed),
``removed_digests`` (int64, per removed row in order), ``added.<field>`` for each of the Gaussians' tensor
fields (their dtype), ``added_extra.<key>`` for each per-Gaussian extra. Metadata (strings): ``format``
(:data:`~gaussedit.scene.layer.LAYER_FORMAT`), the source and result fingerprints and counts, ``added_count``,
``added_sh_degree``, ``recipe`` (JSON) and ``sha256``, the digest of every other metadata entry and every tensor's
bytes: a file cut short, or changed anywhere, is refused with one line. No pickle is read.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch

from gaussedit.errors import ConfigError
from gaussedit.io.atomic import atomic_write
from gaussedit.scene.gaussians import TENSOR_FIELDS, Gaussians
from gaussedit.scene.layer import LAYER_FORMAT, EditLayer

LAYER_SUFFIX = ".safetensors"


def _digest(metadata: dict[str, str], tensors: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for key in sorted(metadata):
        if key != "sha256":
            h.update(f"{key}={metadata[key]}\0".encode())
    for name in sorted(tensors):
        t = tensors[name].contiguous()
        h.update(f"{name}:{t.dtype}:{tuple(t.shape)}\0".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def layer_tensors(layer: EditLayer) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """The tensors and metadata of ``layer``'s file."""
    bits = np.packbits(layer.removed_mask().numpy(), bitorder="little")
    tensors = {"removed_bits": torch.from_numpy(bits), "removed_digests": layer.removed_digests}
    for name, t in layer.added.tensors():
        tensors[f"added.{name}"] = t.detach().to("cpu")
    for key, value in layer.added.extras.items():
        tensors[f"added_extra.{key}"] = torch.from_numpy(np.ascontiguousarray(value))
    tensors = {k: v.contiguous() for k, v in tensors.items()}
    metadata = {
        "format": LAYER_FORMAT, "source_fingerprint": layer.source_fingerprint, "source_count": str(layer.source_count),
        "result_fingerprint": layer.result_fingerprint, "result_count": str(layer.result_count),
        "added_count": str(layer.added_count), "added_sh_degree": str(layer.added.sh_degree),
        "recipe": json.dumps(layer.recipe, sort_keys=True, allow_nan=True),
    }  # fmt: skip
    metadata["sha256"] = _digest(metadata, tensors)
    return tensors, metadata


def save_layer(layer: EditLayer, path: str | os.PathLike[str]) -> Path:
    """Write ``layer`` to ``path`` atomically; the path written."""
    from safetensors.torch import save

    path = Path(path)
    tensors, metadata = layer_tensors(layer)
    data = save(tensors, metadata=metadata)
    with atomic_write(path) as f:
        f.write(data)
    return path


def load_layer(path: str | os.PathLike[str]) -> EditLayer:
    """Read a layer file.

    Raises:
        ConfigError: missing, not a safetensors file, not a gaussedit layer, damaged (its digest does not match) or
            inconsistent; one line naming the file.
    """
    from safetensors import safe_open

    path = Path(path)
    label = repr(str(path))
    if not path.is_file():
        raise ConfigError(f"layer file {label} does not exist; an edit writes layer.safetensors in its folder")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            metadata = dict(f.metadata() or {})
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except Exception as exc:  # safetensors' own error types for damaged or foreign files
        reason = " ".join(str(exc).split())[:160]
        raise ConfigError(f"{label} is not a readable layer file ({reason}); write it again with gaussedit "
                          "edit") from None  # fmt: skip
    if metadata.get("format") != LAYER_FORMAT:
        raise ConfigError(f"{label} is not a gaussedit layer (format {metadata.get('format')!r}, expected "
                          f"{LAYER_FORMAT!r})")  # fmt: skip
    if metadata.get("sha256") != _digest(metadata, tensors):
        raise ConfigError(f"{label} is damaged: its contents do not match the digest written with them (changed or "
                          "cut short); write it again with gaussedit edit")  # fmt: skip
    try:
        added = Gaussians(
            **{name: tensors[f"added.{name}"] for name in TENSOR_FIELDS},
            extras={k.removeprefix("added_extra."): v.numpy() for k, v in tensors.items()
                    if k.startswith("added_extra.")},
        )  # fmt: skip
        count = int(metadata["source_count"])
        bits = tensors["removed_bits"].numpy()
        if bits.dtype != np.uint8 or bits.shape != ((count + 7) // 8,):
            raise ValueError(f"removed_bits {bits.dtype} {list(bits.shape)} for {count} rows")
        mask = np.unpackbits(bits, count=count, bitorder="little").astype(bool)
        rows = torch.from_numpy(np.flatnonzero(mask).astype(np.int64))
        layer = EditLayer(
            metadata["source_fingerprint"], count, metadata["result_fingerprint"], int(metadata["result_count"]), rows,
            tensors["removed_digests"], added, json.loads(metadata["recipe"]),
        )  # fmt: skip
    except (KeyError, ValueError, TypeError) as exc:
        raise ConfigError(f"{label}: incomplete layer ({exc}); write it again with gaussedit edit") from None
    if len(added) != int(metadata.get("added_count", -1)) or layer.removed_digests.shape != rows.shape:
        raise ConfigError(f"{label}: its counts do not match its tensors; write it again with gaussedit edit")
    return layer


def layer_info(layer: EditLayer, path: Path | None = None) -> dict[str, Any]:
    """What ``gaussedit layers info`` prints: counts, fingerprints, sizes and the recipe's main entries."""
    recipe = layer.recipe
    info: dict[str, Any] = {
        "source": {"fingerprint": layer.source_fingerprint, "count": layer.source_count},
        "result": {"fingerprint": layer.result_fingerprint, "count": layer.result_count},
        "removed": layer.removed_count,
        "added": layer.added_count,
        "added_sh_degree": layer.added.sh_degree,
        "recipe": {k: recipe[k] for k in ("pipeline", "prompts", "seed", "roi", "iterations", "models", "concept",
                                          "versions") if k in recipe},  # fmt: skip
    }
    if path is not None:
        info["file"] = {"path": str(path), "bytes": path.stat().st_size}
    return info


__all__ = ["LAYER_SUFFIX", "layer_info", "layer_tensors", "load_layer", "save_layer"]
