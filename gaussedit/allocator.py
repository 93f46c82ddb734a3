"""The C allocator's handling of large blocks, tuned for the edit loop (applied by the command line).

Every step of an edit allocates and frees the same large buffers (the renderer's images of B x H x W pixels,
its gradient slots, the torch temporaries of the background and the loss: 4 to 32 MB each at 512² and B = 4).
glibc serves blocks above its mmap threshold with fresh ``mmap`` pages and gives freed memory at the top of the
heap back to the system beyond its trim threshold, so each step faulted in and zeroed tens of megabytes anew:
about 9,000 page faults and 15-25% of a step at the paper's workload (``benchmarks/edit.py --paper``).
:func:`tune_allocator` raises the mmap threshold to glibc's maximum (32 MiB) and the trim threshold to 1 GiB, so
freed blocks are reused; the peak memory is unchanged, the memory held after a peak is not returned until the
process ends.

The command line (``gaussedit``) and the batch workers call it at start; Python users of the engine may call it
themselves. It does nothing off glibc, and nothing when the user set ``MALLOC_MMAP_THRESHOLD_``,
``MALLOC_TRIM_THRESHOLD_`` or ``GLIBC_TUNABLES`` (their choice wins).
"""

from __future__ import annotations

import ctypes
import logging
import os
import sys

logger = logging.getLogger(__name__)

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameter numbers (malloc.h)."""

MMAP_THRESHOLD_BYTES = 32 * 2**20
"""Blocks below this come from the heap (glibc's largest accepted value on 64-bit systems)."""

TRIM_THRESHOLD_BYTES = 2**30
"""Free memory at the top of the heap kept for reuse before any is returned to the system."""

USER_SETTINGS = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES")
"""Environment variables through which a user configures glibc's allocator; any of them disables the tuning."""


def tune_allocator() -> bool:
    """Apply the thresholds of the module docstring to this process.

    Returns:
        True when glibc accepted both; False off Linux/glibc, when the user configured the allocator (see
        :data:`USER_SETTINGS`), or when ``mallopt`` refused a value.
    """
    if not sys.platform.startswith("linux") or any(name in os.environ for name in USER_SETTINGS):
        return False
    try:
        libc = ctypes.CDLL(None)
        libc.gnu_get_libc_version  # only glibc has it (musl's mallopt is a stub)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    mallopt.restype = ctypes.c_int
    ok = mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
    ok = mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1 and ok
    if not ok:
        logger.debug("glibc refused the allocator thresholds; large blocks keep the default handling")
    return ok


__all__ = ["MMAP_THRESHOLD_BYTES", "TRIM_THRESHOLD_BYTES", "USER_SETTINGS", "tune_allocator"]
