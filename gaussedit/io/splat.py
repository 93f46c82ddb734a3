"""antimatter15 ``.splat`` scenes: no header, 32 bytes per Gaussian, little-endian.

=======  =========  ==============================================================================
offset   type       content
=======  =========  ==============================================================================
0        f32 x 3    position
12       f32 x 3    *linear* scale (``exp`` of the log-scale)
24       u8 x 4     RGBA: ``RGB = clip(SH_C0 * f_dc + 0.5, 0, 1) * 255``, ``A = sigmoid(opacity) * 255``
28       u8 x 4     rotation, wxyz: ``clip(q / norm(q) * 128 + 128, 0, 255)``
=======  =========  ==============================================================================

Only the degree-0 colour is stored: writing drops higher-order SH and extras (with a warning).

Reading (what viewers do): ``rgb = byte / 255`` -> ``sh_dc = (rgb - 0.5) / SH_C0``; ``opacity_logits =
logit(clip(A / 255, ALPHA_CLAMP, 1 - ALPHA_CLAMP))`` with ``ALPHA_CLAMP = 0.25 / 255`` so bytes 0 and 255 give
finite logits (∓6.93); ``quats = (byte - 128) / 128`` (not renormalised: renderers normalise);
``log_scales = log(scale)``, with scales <= 0 (or subnormal) read as the smallest normal float32 (log ≈ -87.3).

Writing quantises with round-to-nearest by default (``rounding="nearest"``: error at most half a step against
the decoding above, and reading then writing a file reproduces its colour and opacity bytes).
antimatter15's ``convert.py``, gsplat's ``splat2splat_bytes`` and SuperSplat truncate instead;
``rounding="truncate"`` reproduces their bytes. The Gaussians keep their order (those tools sort by size or by
Morton code; viewers sort at render time anyway).
"""

from __future__ import annotations

import logging

import numpy as np
import torch

from gaussedit.io._common import (
    PathLike,
    alpha_to_logit,
    check_input_file,
    check_writable,
    format_error,
    make_gaussians,
    require_finite,
    sigmoid,
)
from gaussedit.io.atomic import atomic_write
from gaussedit.scene.gaussians import SH_C0, Gaussians

logger = logging.getLogger(__name__)

RECORD_SIZE = 32
SPLAT_DTYPE = np.dtype(
    [("position", "<f4", (3,)), ("scale", "<f4", (3,)), ("rgba", "u1", (4,)), ("rotation", "u1", (4,))]
)
"""One ``.splat`` record (32 bytes)."""

ROUNDING = ("nearest", "truncate")

_TINY = float(np.finfo(np.float32).tiny)


# ====================================================================================== decoding
def decode_records(records: np.ndarray) -> tuple[dict[str, np.ndarray], int]:
    """Scene arrays from ``.splat`` records.

    Args:
        records: (N,) array of :data:`SPLAT_DTYPE`.

    Returns:
        (arrays, clamped): ``means`` (N, 3) float32 (the file's bits), ``log_scales`` (N, 3), ``quats`` (N, 4)
        wxyz, ``opacity_logits`` (N,), ``sh_dc`` (N, 3), ``sh_rest`` (N, 0, 3) as float64; and the number of
        scale values <= 0 that were clamped before the log.
    """
    n = records.shape[0]
    with np.errstate(invalid="ignore"):  # signalling NaNs in the file: kept as NaN, reported by validation
        scale = records["scale"].astype(np.float64)
    bad = scale < _TINY  # NaN compares False and stays NaN
    log_scales = np.log(np.where(bad, _TINY, scale))
    rgba = records["rgba"].astype(np.float64) / 255.0
    arrays = {
        "means": np.array(records["position"], dtype=np.float32),
        "log_scales": log_scales,
        "quats": (records["rotation"].astype(np.float64) - 128.0) / 128.0,
        "opacity_logits": alpha_to_logit(rgba[:, 3]),
        "sh_dc": (rgba[:, :3] - 0.5) / SH_C0,
        "sh_rest": np.zeros((n, 0, 3), dtype=np.float64),
    }
    return arrays, int(bad.sum())


def read_splat(path: PathLike, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Gaussians:
    """Read an antimatter15 ``.splat`` file (SH degree 0, no extras).

    Raises:
        SceneFormatError: missing/empty file or a size that is not a multiple of 32 bytes.
    """
    size = check_input_file(path, "an antimatter15 .splat file")
    if size % RECORD_SIZE:
        raise format_error(
            path,
            f"file size {size} bytes is not a multiple of {RECORD_SIZE} (bytes per splat): {size // RECORD_SIZE} "
            f"whole splats and {size % RECORD_SIZE} stray bytes; truncated, or not a .splat file",
        )
    try:
        records = np.fromfile(path, dtype=SPLAT_DTYPE, count=size // RECORD_SIZE)
    except OSError as e:
        raise format_error(path, f"cannot read the file ({e})") from None
    if records.shape[0] != size // RECORD_SIZE:  # the file shrank while we read it
        raise format_error(path, f"file ends after {records.shape[0]} of {size // RECORD_SIZE} splats (truncated?)")
    arrays, clamped = decode_records(records)
    if clamped:
        logger.warning("%s: %d scale values <= 0 read as %.3g (log %.1f)", path, clamped, _TINY, np.log(_TINY))
    g = make_gaussians(arrays, device=device, dtype=dtype)
    logger.debug("read %d Gaussians from %s", len(g), path)
    return g


# ====================================================================================== encoding
def encode_records(gaussians: Gaussians, *, rounding: str = "nearest") -> np.ndarray:
    """``.splat`` records of a scene (degree-0 colour only; extras ignored).

    Args:
        gaussians: the scene; must be finite (quantising NaN has no meaning).
        rounding: "nearest" (default) or "truncate" (byte-compatible with antimatter15 / gsplat / SuperSplat).

    Returns:
        (N,) array of :data:`SPLAT_DTYPE`. Zero quaternions are written as the identity.
    """
    if rounding not in ROUNDING:
        raise ValueError(f"rounding must be one of {ROUNDING}, got {rounding!r}")
    quantise = np.rint if rounding == "nearest" else np.floor
    g = gaussians.detach()
    n = len(g)
    records = np.empty(n, dtype=SPLAT_DTYPE)
    records["position"] = g.means.to("cpu", torch.float32).numpy()
    with np.errstate(over="ignore"):  # inf where exp overflows float32: write_splat refuses those rows
        records["scale"] = np.exp(g.log_scales.to("cpu", torch.float64).numpy()).astype(np.float32)

    rgb = g.sh_dc.to("cpu", torch.float64).numpy() * SH_C0 + 0.5
    alpha = sigmoid(g.opacity_logits.to("cpu", torch.float64).numpy())
    rgba = np.concatenate([rgb, alpha[:, None]], axis=1)
    records["rgba"] = quantise(np.clip(rgba * 255.0, 0.0, 255.0)).astype(np.uint8)

    q = g.quats.to("cpu", torch.float64).numpy()
    with np.errstate(over="ignore"):
        norm = np.linalg.norm(q, axis=1, keepdims=True)
    big = ~np.isfinite(norm[:, 0])
    if big.any():  # components beyond ~1e154 overflow the squares: scale those rows to a peak of 1 first
        q = q.copy()  # may share memory with the scene's tensor
        q[big] /= np.abs(q[big]).max(axis=1, keepdims=True)
        norm[big] = np.linalg.norm(q[big], axis=1, keepdims=True)
    unit = np.where(norm > 0, q / np.where(norm > 0, norm, 1.0), np.array([1.0, 0.0, 0.0, 0.0]))
    records["rotation"] = quantise(np.clip(unit * 128.0 + 128.0, 0.0, 255.0)).astype(np.uint8)
    return records


def write_splat(gaussians: Gaussians, path: PathLike, *, rounding: str = "nearest") -> None:
    """Write an antimatter15 ``.splat`` file atomically (see the module docstring for the quantisation).

    Raises:
        SceneValidationError: inconsistent shapes, NaN/inf in a field or a floating extra, or values that
            overflow the file's float32 (means beyond 3.4e38, log-scales above 88.7); the message gives the path,
            the field, the number of rows and the first row, and no file is created.
    """
    check_writable(gaussians, path, ".splat")
    records = encode_records(gaussians, rounding=rounding)
    require_finite(path, ".splat", "means", records["position"], "values beyond the float32 range (|x| > 3.4e38)")
    require_finite(path, ".splat", "log_scales", records["scale"], "values above 88.7 (exp overflows float32)")
    dropped = []
    if gaussians.sh_degree > 0:
        dropped.append(f"SH degree {gaussians.sh_degree} coefficients (only the base colour is kept)")
    if gaussians.extras:
        dropped.append(f"extras {', '.join(gaussians.extras)}")
    if dropped:
        logger.warning("%s: .splat cannot store %s; dropped", path, "; ".join(dropped))
    with atomic_write(path) as f:
        f.write(records.tobytes())
    logger.debug("wrote %d Gaussians to %s", len(gaussians), path)


__all__ = ["RECORD_SIZE", "SPLAT_DTYPE", "decode_records", "encode_records", "read_splat", "write_splat"]
