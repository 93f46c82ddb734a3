"""Comparing ``.spz`` decodes (tests/io/test_spz.py, test_spz_other_tools.py): with another decoder of the same bytes, and
with the scene that was encoded.

Tolerances (per field, and why):

* two decoders of the same bytes (ours against Niantic's, splat-transform's, gsply's): positions, log-scales and
  SH exactly equal (each is an integer times a power of two, exact in float32); quaternion components and
  colours within 1e-6 (float32 rounding of the same float64 formulas); opacity logits within 1e-5 for bytes
  1..254 (float32 rounding), and within gaussedit's quarter-step clamp (0.25/255 in opacity) for bytes 0 and 255,
  which splat-transform and gsply clamp at 1e-6 instead and Niantic not at all (±inf).
* a decode against the scene that was encoded (the quantisation itself): positions half a step
  (``2^-(fb+1)``); log-scales 1/32 (steps of 1/16) inside [-10, 5.94]; opacity 0.5/255 (in opacity); colours
  0.5 / (255 * 0.15) inside ±3.33; SH 4.5/128 for degree 1 (buckets of 8 steps of 1/128, after rounding) and
  8.5/128 above (buckets of 16) inside [-1, 0.99]; quaternion components (sign-aligned, normalised) 5e-3 for
  smallest-three (stored components within one step of sqrt(1/2)/511; the reconstructed one within about three).
"""

from __future__ import annotations

import numpy as np
import torch

from gaussedit.scene import Gaussians

SQRT1_2 = float(np.sqrt(0.5))
STEP_QUAT = SQRT1_2 / 511


def host(g: Gaussians) -> dict[str, np.ndarray]:
    return {name: t.detach().to("cpu", torch.float64).numpy() for name, t in g.tensors()}


def sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -60, 60)))


def aligned_unit(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` normalised and sign-flipped onto ``ref``'s hemisphere (q and -q are the same rotation)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    r = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    return q * np.where(np.sum(q * r, axis=1, keepdims=True) < 0, -1.0, 1.0)


def assert_same_decode(ours: Gaussians, theirs: dict[str, np.ndarray], what: str, *, quat_tol: float = 1e-6
                       ) -> dict[str, float]:  # fmt: skip
    """Two decoders of the same bytes agree to float32 rounding (module docstring). Returns max abs differences.

    Args:
        theirs: gaussedit-layout float arrays (means, log_scales, quats wxyz, opacity_logits, sh_dc, sh_rest).
    """
    a = host(ours)
    diffs = {}
    for name in ("means", "log_scales", "sh_rest"):
        np.testing.assert_array_equal(a[name], theirs[name], err_msg=f"{what}: {name}")
        diffs[name] = float(np.max(np.abs(a[name] - theirs[name]), initial=0.0))
    for name, tol in (("quats", quat_tol), ("sh_dc", 1e-6)):
        diffs[name] = float(np.max(np.abs(a[name] - theirs[name]), initial=0.0))
        assert diffs[name] <= tol, f"{what}: {name} differs by {diffs[name]}"
    mine, other = a["opacity_logits"], np.asarray(theirs["opacity_logits"], dtype=np.float64)
    inner = np.abs(mine) < 6.9  # bytes 1..254; 0 and 255 are clamped differently by each tool
    diffs["opacity_logits"] = float(np.max(np.abs(mine[inner] - other[inner]), initial=0.0))
    assert diffs["opacity_logits"] <= 5e-5, f"{what}: opacity logits differ by {diffs['opacity_logits']}"
    ends = np.max(np.abs(sigmoid(mine[~inner]) - sigmoid(other[~inner])), initial=0.0)
    assert ends <= 0.25 / 255 + 1e-6, f"{what}: clamped opacities differ by {ends}"
    diffs["opacity"] = float(max(ends, np.max(np.abs(sigmoid(mine) - sigmoid(other)), initial=0.0)))
    return diffs


def from_niantic(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {
        "means": arrays["positions"].astype(np.float64),
        "log_scales": arrays["scales"].astype(np.float64),
        "quats": arrays["rotations"][:, [3, 0, 1, 2]].astype(np.float64),
        "opacity_logits": arrays["alphas"].astype(np.float64),
        "sh_dc": arrays["colors"].astype(np.float64),
        "sh_rest": arrays["sh"][:, :15].astype(np.float64),
    }


def assert_within_quantisation(decoded: Gaussians, source: Gaussians, fractional_bits: int, what: str,
                               *, sh_bits: tuple[int, int] = (5, 4)) -> dict[str, float]:  # fmt: skip
    """A ``.spz`` decode against the scene that was encoded, within the quantisation (module docstring)."""
    d, s = host(decoded), host(source.to(dtype=torch.float32))
    out = {}

    def check(name: str, err: np.ndarray, tol: float) -> None:
        worst = float(np.max(err, initial=0.0))
        out[name] = worst
        assert worst <= tol, f"{what}: {name} off by {worst} > {tol}"

    check("means", np.abs(d["means"] - s["means"]), 2.0 ** -(fractional_bits + 1) * (1 + 1e-6))
    inside = (s["log_scales"] >= -10) & (s["log_scales"] <= 5.9375)
    check("log_scales", np.abs(d["log_scales"] - s["log_scales"])[inside], 1 / 32 + 1e-6)
    check("opacity", np.abs(sigmoid(d["opacity_logits"]) - sigmoid(s["opacity_logits"])), 0.5 / 255 + 1e-6)
    inside = np.abs(s["sh_dc"]) <= 127.5 / 38.25
    check("sh_dc", np.abs(d["sh_dc"] - s["sh_dc"])[inside], 0.5 / 38.25 + 1e-5)
    if s["sh_rest"].shape[1]:
        err = np.abs(d["sh_rest"] - s["sh_rest"])
        inside = (s["sh_rest"] >= -1) & (s["sh_rest"] <= 0.99)
        buckets = [1 << (8 - b) for b in sh_bits]
        check("sh_rest degree 1", err[:, :3][inside[:, :3]], (buckets[0] / 2 + 0.5) / 128 + 1e-6)
        check("sh_rest degree 2+", err[:, 3:][inside[:, 3:]], (buckets[1] / 2 + 0.5) / 128 + 1e-6)
    check("quats", np.abs(aligned_unit(d["quats"], s["quats"]) - aligned_unit(s["quats"], s["quats"])), 5e-3)
    return out


def report(label: str, diffs: dict[str, float]) -> None:
    print(f"{label}: " + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items()))
