"""Upper bounds on image sizes: a requested render is checked against the memory it needs before anything is
allocated, so ``--size 100000000`` is a one-line error instead of numpy's "Unable to allocate 284. TiB".

The estimate counts what every tile rasterizer holds per pixel and camera for a forward and backward pass: the
colour and alpha outputs with their gradients, the final transmittance and the last contributing index
(:data:`BYTES_PER_PIXEL_CHANNEL` per channel plus :data:`BYTES_PER_PIXEL`). It is a lower bound of the true need,
so a refused size would certainly have failed, while an accepted one may still be too large for renderers with
bigger per-pixel state (the torch reference renderer).
"""

from __future__ import annotations

import os

from gaussedit.render.errors import RenderInputError

BYTES_PER_PIXEL_CHANNEL = 8
"""float32 output and float32 gradient per channel (colours, depth, alpha)."""

BYTES_PER_PIXEL = 8
"""float32 final transmittance and int32 last-contributor index."""


def image_buffer_bytes(width: int, height: int, *, cameras: int = 1, channels: int = 3) -> int:
    """Bytes of the per-pixel buffers of ``cameras`` renders of ``width`` x ``height`` with ``channels`` colour
    channels (alpha is counted on top)."""
    pixels = int(width) * int(height) * max(int(cameras), 1)
    return pixels * ((int(channels) + 1) * BYTES_PER_PIXEL_CHANNEL + BYTES_PER_PIXEL)


def available_memory_bytes() -> int | None:
    """Memory this process could still allocate: Linux's ``MemAvailable``, else free physical pages; None when the
    platform tells neither."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        return None


def format_bytes(n: float) -> str:
    """``1536`` -> ``"1.5 KiB"`` (binary units up to EiB)."""
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if abs(n) < 1024:
            return f"{n:.3g} {unit}"
        n /= 1024
    return f"{n:.3g} EiB"


def check_image_size(
    width: int, height: int, *, cameras: int = 1, channels: int = 3, what: str = "image size", fix: str = ""
) -> None:
    """Refuse a render whose per-pixel buffers alone exceed the available memory.

    Args:
        width, height: image size in pixels (already checked to be positive).
        cameras: views rendered at once.
        channels: colour channels (3 for RGB, 4 for RGB+depth).
        what: the flag or config path that gave the size, for the message.
        fix: what to do instead (default: choose a smaller size).

    Raises:
        RenderInputError: when :func:`image_buffer_bytes` is larger than :func:`available_memory_bytes`.
    """
    need = image_buffer_bytes(width, height, cameras=cameras, channels=channels)
    available = available_memory_bytes()
    if available is not None and need > available:
        views = f" x {cameras} views" if cameras > 1 else ""
        raise RenderInputError(
            f"{what} {width}x{height}{views} needs at least {format_bytes(need)} of image memory but "
            f"{format_bytes(available)} is available; {fix or 'choose a smaller size'}"
        )
