"""Videos of rendered frames: ``.mp4`` (H.264 through imageio's FFMPEG plugin and the ffmpeg binary that the
``imageio-ffmpeg`` package bundles, so no system ffmpeg and no download) and ``.gif`` (imageio's Pillow plugin).

Frames are (F, H, W, 3) float tensors in [0, 1] (or uint8 arrays), encoded to bytes in memory and written with
:func:`gaussedit.io.atomic.atomic_write` (a temporary file in the destination folder, then a rename), so an error
never leaves a partial video. The H.264 stream is yuv420p (plays everywhere), one encoder thread and
``-fflags +bitexact``, so the same frames give the same bytes; odd frame sizes are padded to even ones by
repeating the last row/column (H.264's 4:2:0 chroma needs even sizes).
"""

from __future__ import annotations

import importlib.util
import logging
from pathlib import Path

import numpy as np
import torch

from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)

VIDEO_SUFFIXES = (".mp4", ".gif")
"""The video formats :func:`write_video` writes, by suffix."""

FFMPEG_PACKAGE = "imageio-ffmpeg"


def video_suffix(path: str | Path, what: str = "video") -> str:
    """The lower-case suffix of a video path, checked (``.mp4`` needs :data:`FFMPEG_PACKAGE`).

    Raises:
        GaussEditError: another suffix, or ``.mp4`` without imageio-ffmpeg installed (one line naming it).
    """
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise GaussEditError(f"{what} {str(path)!r}: unsupported suffix; use .mp4 or .gif")
    if suffix == ".mp4" and not has_ffmpeg():
        raise GaussEditError(
            f"{what} {str(path)!r}: writing .mp4 needs the {FFMPEG_PACKAGE} package (pip install {FFMPEG_PACKAGE}); "
            "or write a .gif"
        )
    return suffix


def has_ffmpeg() -> bool:
    """Whether the ``imageio_ffmpeg`` module (and so its bundled ffmpeg binary) is installed."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def frames_to_uint8(frames: torch.Tensor | np.ndarray) -> np.ndarray:
    """(F, H, W, 3) float in [0, 1] (clipped, rounded to nearest) or uint8 -> (F, H, W, 3) uint8 array."""
    if isinstance(frames, torch.Tensor):
        frames = frames.detach().cpu()
        if frames.is_floating_point():
            return np.round(frames.float().clamp(0, 1).numpy() * 255.0).astype(np.uint8)
        frames = frames.numpy()
    array = np.asarray(frames)
    if array.dtype != np.uint8:
        array = np.round(np.clip(array.astype(np.float64), 0.0, 1.0) * 255.0).astype(np.uint8)
    if array.ndim != 4 or array.shape[-1] != 3 or array.shape[0] < 1:
        raise ValueError(f"frames have shape {array.shape}; expected (F, H, W, 3) with F >= 1")
    return array


def _even(frames: np.ndarray) -> np.ndarray:
    """Pad to even height and width by repeating the last row/column."""
    h, w = frames.shape[1:3]
    return np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)), mode="edge") if (h % 2 or w % 2) else frames


def encode_video(frames: torch.Tensor | np.ndarray, suffix: str, fps: float) -> bytes:
    """The bytes of an ``.mp4`` or ``.gif`` of ``frames`` (see the module docstring) at ``fps`` frames/second."""
    import imageio.v3 as iio

    array = frames_to_uint8(frames)
    if suffix == ".gif":
        duration_ms = max(10, round(1000.0 / fps / 10.0) * 10)  # GIF timing is in 1/100 s
        return iio.imwrite("<bytes>", array, extension=".gif", duration=duration_ms, loop=0)
    return iio.imwrite(
        "<bytes>", _even(array), extension=".mp4", plugin="FFMPEG", fps=float(fps), codec="libx264",
        pixelformat="yuv420p", macro_block_size=1, ffmpeg_log_level="error",
        output_params=["-fflags", "+bitexact", "-threads", "1"],
    )  # fmt: skip


def write_video(frames: torch.Tensor | np.ndarray, path: str | Path, *, fps: float = 12.0) -> Path:
    """Write ``frames`` (F, H, W, 3) as ``path`` (``.mp4`` or ``.gif`` by suffix), atomically.

    Raises:
        GaussEditError: unsupported suffix, ``.mp4`` without imageio-ffmpeg, fps not positive, or the folder
            cannot be written (one line).
    """
    from gaussedit.io.atomic import atomic_write

    path = Path(path)
    suffix = video_suffix(path)
    if not (np.isfinite(fps) and fps > 0):
        raise GaussEditError(f"video frame rate {fps!r} must be a positive number")
    data = encode_video(frames, suffix, fps)
    try:
        with atomic_write(path) as f:
            f.write(data)
    except OSError as exc:
        raise GaussEditError(f"{path}: cannot write the video ({exc.strerror or exc})") from None
    logger.debug("wrote %s (%d bytes)", path, len(data))
    return path


__all__ = ["VIDEO_SUFFIXES", "encode_video", "frames_to_uint8", "has_ffmpeg", "video_suffix", "write_video"]
