"""Numpy re-implementations of the documented mock-encoder formulas and fixed test images (no gaussedit code)."""

from __future__ import annotations

import numpy as np


def np_normalize(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def np_mock_clip_image(x: np.ndarray, tau: float = 0.05) -> np.ndarray:
    """mock-clip E_I of one (H, W, 3) image, from the formula in its docstring, in float64 numpy."""
    h, w, _ = x.shape
    ring = np.zeros((h, w), bool)
    ring[0, :] = ring[-1, :] = ring[:, 0] = ring[:, -1] = True
    b = np.median(x[ring], axis=0)
    m = x.mean(axis=(0, 1))
    mask = np.abs(x - b).max(axis=-1) > tau
    o = x[mask].mean(axis=0) if mask.any() else m
    return np.concatenate([m, o])


def np_mock_dino_image(x: np.ndarray, g: int = 2) -> np.ndarray:
    """mock-dino E of one (H, W, 3) image: mean RGB of each g x g grid cell, row-major."""
    h, w, _ = x.shape
    rows = [i * h // g for i in range(g + 1)]
    cols = [j * w // g for j in range(g + 1)]
    return np.concatenate(
        [x[rows[i] : rows[i + 1], cols[j] : cols[j + 1]].mean(axis=(0, 1)) for i in range(g) for j in range(g)]
    )


def fixed_images(seed: int, n: int = 3, size: tuple[int, int] = (9, 7), square_rgb=None) -> np.ndarray:
    """(n, H, W, 3) float64: a white image with a coloured 3x3 square at a view-dependent place, plus noise."""
    rng = np.random.RandomState(seed)
    h, w = size
    out = np.ones((n, h, w, 3)) - 0.02 * rng.rand(n, h, w, 3)
    for i in range(n):
        rgb = rng.rand(3) if square_rgb is None else np.asarray(square_rgb)
        r, c = 2 + i % 3, 1 + i % 2
        out[i, r : r + 3, c : c + 3] = rgb * 0.9 + 0.1 * rng.rand(3, 3, 3)
    return out
