"""A light, seeded mutation fuzz shared by the format tests: truncations, bit flips and 4-byte overwrites of a
valid file, each read with :func:`gaussedit.io.load_scene` (the hypothesis fuzzing of tests/io/test_fuzz_readers.py
is the thorough one)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gaussedit.errors import SceneFormatError, SceneValidationError
from gaussedit.io import load_scene


def mutate(valid: bytes, rng: np.random.Generator, kind: int) -> bytes:
    """``valid`` truncated (kind 0), with 1-3 bit flips (kind 1) or with 4 random bytes written over (kind 2)."""
    data = bytearray(valid)
    if kind == 0:
        return bytes(data[: int(rng.integers(0, len(data)))])
    if kind == 1:
        for _ in range(int(rng.integers(1, 4))):
            pos = int(rng.integers(0, len(data)))
            data[pos] ^= 1 << int(rng.integers(0, 8))
        return bytes(data)
    pos = int(rng.integers(0, len(data) - 4))
    data[pos : pos + 4] = rng.integers(0, 256, 4, dtype=np.uint8).tobytes()
    return bytes(data)


def fuzz_load(valid: bytes, path: Path, *, rounds: int, seed: int) -> dict[str, int]:
    """Write ``rounds`` mutants of ``valid`` to ``path`` in turn; each must load with finite values or raise the
    project's format error, one line starting with the path. Returns the counts of "loaded" and "refused"."""
    rng = np.random.default_rng(seed)
    outcomes = {"loaded": 0, "refused": 0}
    for i in range(rounds):
        path.write_bytes(mutate(valid, rng, i % 3))
        try:
            g = load_scene(path)
        except (SceneFormatError, SceneValidationError) as e:
            assert "\n" not in str(e) and str(e).startswith(f"{path}: "), str(e)
            outcomes["refused"] += 1
        else:
            assert all(bool(torch.isfinite(t).all()) for _, t in g.tensors())
            outcomes["loaded"] += 1
    return outcomes
