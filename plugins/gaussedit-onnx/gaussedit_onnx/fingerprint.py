"""Fast fingerprints of ONNX export folders (what concepts and evaluation reports record of a model).

Not a full hash: each graph and each external-data file it names contributes its path relative to the folder, its
size and its first and last MiB; small text files (tokenizer, configs) contribute their whole bytes. That tells
exports apart in milliseconds even for multi-gigabyte weights, and a copy of the folder keeps its fingerprint; a
change in the middle of a weight file that keeps its size goes unnoticed.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Iterable

FINGERPRINT_CHUNK = 1 << 20
"""Bytes read from each end of a large file."""


def external_files(model_path: Path) -> list[Path]:
    """The external-data files a ``model.onnx`` names (read from its graph, not its weights)."""
    import onnx

    model = onnx.load(str(model_path), load_external_data=False)
    locations = {
        e.value
        for t in model.graph.initializer
        if t.data_location == onnx.TensorProto.EXTERNAL
        for e in t.external_data
        if e.key == "location"
    }
    return [model_path.parent / loc for loc in sorted(locations)]


def files_fingerprint(root: Path, models: Iterable[Path], whole: Iterable[Path], extra: str = "") -> str:
    """A fast fingerprint (sha256, 16 hex characters) of an ONNX export's files.

    Each graph in ``models`` and each external-data file it names contributes its path relative to ``root``, its
    size and its first and last MiB; each file in ``whole`` (tokenizer, preprocessor config) its whole bytes;
    ``extra`` is mixed in last. Not a full hash, but it tells exports apart quickly and is the same for a copy.
    """
    digest = hashlib.sha256()

    def add(path: Path, entire: bool) -> None:
        size = path.stat().st_size
        try:
            name = path.relative_to(root).as_posix()
        except ValueError:
            name = path.name
        digest.update(f"{name}\0{size}\0".encode())
        with open(path, "rb") as f:
            if entire or size <= 2 * FINGERPRINT_CHUNK:
                digest.update(f.read())
                return
            digest.update(f.read(FINGERPRINT_CHUNK))
            f.seek(size - FINGERPRINT_CHUNK)
            digest.update(f.read(FINGERPRINT_CHUNK))

    for model in sorted(models):
        add(model, False)
        for external in external_files(model):
            if external.is_file():
                add(external, False)
    for path in sorted(whole):
        add(path, True)
    digest.update(extra.encode())
    return digest.hexdigest()[:16]
