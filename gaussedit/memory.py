"""Process memory: the peak resident set, a resettable peak window, and the memory this machine can give.

Linux reports a process's high-water mark of resident memory as ``VmHWM`` in ``/proc/self/status``; writing
``5`` to ``/proc/self/clear_refs`` resets it to the current resident set, so the peak of one phase (one UNet
call, one stage) can be measured on its own. Elsewhere the peak falls back to ``getrusage``'s ``ru_maxrss``
(never reset) and the window to the whole process.

The memory available is the smaller of the kernel's ``MemAvailable`` and the cgroup's limit less its usage
(containers), so a budget derived from it holds inside a container too.

All sizes are bytes (int).
"""

from __future__ import annotations

import os
import resource
import sys
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

GIB = 2**30

_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


def _read_kernel_file(path: Path | str) -> str:
    """A /proc or /sys file's text (kernel state, not user input: no decoding rules to apply)."""
    with open(path, encoding="ascii", errors="replace") as f:
        return f.read()


def _status_bytes(key: str) -> int | None:
    try:
        for line in _read_kernel_file(_STATUS).splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    except OSError:
        return None
    return None


def current_rss() -> int:
    """The resident set size of this process now (0 where the platform does not say)."""
    value = _status_bytes("VmRSS")
    return value if value is not None else 0


def peak_rss() -> int:
    """The high-water mark of this process's resident set since start or the last :func:`reset_peak_rss`."""
    value = _status_bytes("VmHWM")
    if value is not None:
        return value
    scale = 1 if sys.platform == "darwin" else 1024  # ru_maxrss is bytes on macOS, KiB on Linux
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * scale


def reset_peak_rss() -> bool:
    """Reset the high-water mark to the current resident set; False where that is not possible."""
    try:
        _CLEAR_REFS.write_text("5")
    except OSError:
        return False
    return True


@dataclass
class PeakWindow:
    """The peak resident set inside a ``with measure_peak():`` block (filled in when the block ends).

    Attributes:
        start: resident set at the start.
        peak: the highest resident set seen in the block (the process's peak so far where it cannot be reset).
        before: the process's peak before the block (a reset loses it: keep ``max(before, peak)`` for the
            process-wide peak, :attr:`overall`).
        resettable: whether the window was isolated (else ``peak`` may come from before the block).
    """

    start: int = 0
    peak: int = 0
    before: int = 0
    resettable: bool = False

    @property
    def growth(self) -> int:
        """``peak - start``: the memory the block needed beyond what was resident at its start."""
        return max(0, self.peak - self.start)

    @property
    def overall(self) -> int:
        """The process's peak since start, the block included."""
        return max(self.before, self.peak)


_PEAK_BEFORE_RESETS = [0]
"""The highest peak a reset cleared. The kernel's high-water mark is process-wide state, so its running maximum
across resets is too: this one cell mirrors it (it only ever grows) so that :func:`process_peak_rss` stays the
process's true peak however often a window is measured."""


@contextmanager
def measure_peak() -> Iterator[PeakWindow]:
    """Measure the peak resident set of a block (see :class:`PeakWindow`)."""
    window = PeakWindow(start=current_rss(), before=peak_rss())
    _PEAK_BEFORE_RESETS[0] = max(_PEAK_BEFORE_RESETS[0], window.before)
    window.resettable = reset_peak_rss()
    try:
        yield window
    finally:
        window.peak = peak_rss()


def process_peak_rss() -> int:
    """The peak resident set of this process since it started, across the resets of :func:`measure_peak`."""
    return max(peak_rss(), _PEAK_BEFORE_RESETS[0])


def _cgroup_available() -> int | None:
    for limit_file, usage_file in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        ("/sys/fs/cgroup/memory/memory.limit_in_bytes", "/sys/fs/cgroup/memory/memory.usage_in_bytes"),
    ):
        try:
            limit = _read_kernel_file(limit_file).strip()
            usage = int(_read_kernel_file(usage_file).strip())
        except (OSError, ValueError):
            continue
        if limit == "max" or not limit.isdigit() or int(limit) >= 2**60:
            return None
        return max(0, int(limit) - usage)
    return None


def available_memory() -> int:
    """Bytes this process can still allocate without swapping: ``MemAvailable`` and the cgroup limit's rest."""
    candidates: list[int] = []
    try:
        for line in _read_kernel_file("/proc/meminfo").splitlines():
            if line.startswith("MemAvailable:"):
                candidates.append(int(line.split()[1]) * 1024)
    except OSError:
        pass
    cgroup = _cgroup_available()
    if cgroup is not None:
        candidates.append(cgroup)
    if not candidates:
        try:
            candidates.append(os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
        except (ValueError, OSError, AttributeError):
            candidates.append(8 * GIB)
    return min(candidates)


def gib(n_bytes: float) -> float:
    """Bytes as GiB, rounded to 0.01 (for reports and messages)."""
    return round(float(n_bytes) / GIB, 2)
