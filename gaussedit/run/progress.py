"""Progress of the loop: a rich progress bar on stderr (iterations/s, loss, step mode), or log lines.

The bar is only shown when asked for and stderr is a terminal; otherwise a line is logged every ``log_every``
iterations, so logs of unattended runs stay readable.
"""

from __future__ import annotations

import logging
import sys
import time
from typing import Any

logger = logging.getLogger(__name__)


class LoopProgress:
    """Reports loop progress.

    Args:
        total: number of iterations of the run.
        start: iterations already done (a resumed run).
        enabled: show a rich progress bar (only if stderr is a TTY).
        log_every: without a bar, log every N iterations (0: never).
    """

    def __init__(
        self, total: int, *, start: int = 0, enabled: bool = False, log_every: int = 50, stage: str = "edit"
    ) -> None:
        self.total, self.start, self.log_every, self.stage = total, start, log_every, stage
        self._t0 = time.perf_counter()
        self._progress: Any = None
        self._task: Any = None
        if enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._progress = Progress(
                TextColumn(f"[bold]{stage}[/bold] " + "{task.fields[mode]:<18}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[rate]:>6} it/s"),
                TextColumn("loss {task.fields[loss]:>10}"),
                TimeRemainingColumn(),
                console=Console(stderr=True),
                transient=False,
            )
            self._task = self._progress.add_task("edit", total=total, completed=start, mode="", rate="-", loss="-")

    def __enter__(self) -> "LoopProgress":
        if self._progress is not None:
            self._progress.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._progress is not None:
            self._progress.stop()

    def rate(self, step: int) -> float:
        """Iterations per second since this object was created."""
        elapsed = time.perf_counter() - self._t0
        return (step - self.start) / elapsed if elapsed > 0 else 0.0

    def update(self, step: int, loss: float, mode: str, guidance: str) -> None:
        """Report that iteration ``step`` (1-based) finished with ``loss``."""
        label = mode if guidance in ("primary", "") else f"{mode}+{guidance}"
        if self._progress is not None:
            self._progress.update(
                self._task, completed=step, mode=label, rate=f"{self.rate(step):.2f}", loss=f"{loss:.5g}"
            )
        elif self.log_every and (step % self.log_every == 0 or step == self.total):
            logger.info(
                "%s iteration %d/%d  loss %.5g  (%s)  %.2f it/s", self.stage, step, self.total, loss, label,
                self.rate(step),
            )
