"""Timing and Ctrl-C for a run: seconds per named phase, and a guard that turns the first Ctrl-C into a request
the run honours between two steps (so a checkpoint is never taken half-way through a parameter update)."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Iterator

logger = logging.getLogger(__name__)


class PhaseTimer:
    """Accumulates wall-clock seconds per named phase."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)

    @contextlib.contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] += time.perf_counter() - t0


class SigintGuard:
    """Turns the first Ctrl-C into a flag the loop checks between iterations (so a checkpoint is never taken
    half-way through an Adam step); a second Ctrl-C interrupts at once. Only active in the main thread."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.requested = False
        self._previous: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        logger.warning("Ctrl-C: stopping after this iteration and writing a checkpoint (press again to abort)")

    def __enter__(self) -> "SigintGuard":
        if self.enabled:
            self._previous = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        if self.enabled:
            signal.signal(signal.SIGINT, self._previous)


class EditInterrupted(KeyboardInterrupt):
    """A run was interrupted (Ctrl-C); a checkpoint was written when possible.

    Attributes:
        step: the run's steps completed (SDS iterations, then plugin stages' and refinement's steps).
        checkpoint: the checkpoint to resume from (None when none could be written).
        out_dir: the run folder, for ``gaussedit edit --resume``.
    """

    def __init__(self, step: int, checkpoint: Path | None, out_dir: Path | None) -> None:
        super().__init__(step)
        self.step, self.checkpoint, self.out_dir = step, checkpoint, out_dir

    @property
    def message(self) -> str:
        if self.checkpoint is None:
            return f"interrupted after {self.step} iterations; no checkpoint was written"
        return (
            f"interrupted after {self.step} iterations; checkpoint {self.checkpoint}; continue with: "
            f"gaussedit edit --resume {self.out_dir}"
        )
