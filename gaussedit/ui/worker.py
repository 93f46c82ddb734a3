"""The editor's worker: ``gaussedit edit`` in a subprocess, one run folder per run, read back through its files.

Run
    ``python -m gaussedit edit SCENE --config PIPELINE --roi SPEC --prompt TEXT --iterations N --out RUN
    --set edit.checkpoint_every=K ...`` in a new process group, its stdout and stderr going to ``RUN.log`` beside
    the run folder (the run folder itself must start empty).
Stop
    SIGINT, exactly what Ctrl-C does on a terminal: the edit finishes the current iteration, writes a checkpoint
    and exits with code 130 (docs/editing.md).
Resume
    ``python -m gaussedit edit --resume RUN [--iterations N]``: the stored pipeline, from the newest checkpoint.
Progress and preview
    Nothing but the run's own files, so no hook or pipe protocol is involved and a run started elsewhere reads
    the same: with ``edit.checkpoint_every = K`` (the editor's "preview every") a checkpoint
    ``RUN/checkpoints/step-NNNNNN.safetensors`` appears every K iterations, atomically. Its step is the progress
    (:meth:`EditRun.progress`), its edited Gaussians G_e, with the scene's Gaussians outside the run's ROI, are the
    preview. ``RUN/report.json`` with status "finished" and ``RUN/edited.ply`` mark the end.
"""

from __future__ import annotations

import json
import logging
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from gaussedit.errors import GaussEditError
from gaussedit.run.folder import list_checkpoints

logger = logging.getLogger(__name__)

EXIT_DONE = 0
EXIT_PLUGIN_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

_STEP_RE = re.compile(r"^step-(\d+)\.safetensors$")

REPORT_FINISHED = "finished"
"""The ``status`` of a finished run's report.json."""

STATES = ("running", "stopping", "stopped", "done", "failed")
"""What :meth:`EditRun.state` reports."""


@dataclass(frozen=True)
class EditJob:
    """One edit the editor starts.

    Attributes:
        scene: the input scene file (server path).
        pipeline: a built-in pipeline name or a pipeline file (server path).
        roi: the ROI spec string.
        prompt: the object description (``--prompt``).
        iterations: optimisation steps.
        preview_every: checkpoint (and so preview and progress) period in iterations.
        category: ``prompt.category``; empty: the pipeline's.
        concept: a concept file (``concept.path``, server path), or None.
        seed: ``--seed``; None: the pipeline's.
        overrides: further ``--set KEY=VALUE`` items (``gaussedit ui --set``), applied before the editor's own.
        up: ``--up`` (the viewer's up axis), unless an override sets an ``up_axis`` itself; None: the edit's own.
    """

    scene: Path
    pipeline: str
    roi: str
    prompt: str
    iterations: int
    preview_every: int = 50
    category: str = ""
    concept: Path | None = None
    seed: int | None = None
    overrides: tuple[str, ...] = ()
    up: str | None = None

    def __post_init__(self) -> None:
        if self.iterations < 1:
            raise GaussEditError(f"iterations must be at least 1, got {self.iterations}")
        if self.preview_every < 1:
            raise GaussEditError(f"preview every must be at least 1 iteration, got {self.preview_every}")
        if not self.prompt.strip():
            raise GaussEditError("the prompt is empty; describe the object, e.g. 'a red sphere'")

    def edit_args(self, out: Path) -> list[str]:
        """The ``gaussedit`` arguments of this job writing to ``out`` (what :class:`EditRun` runs)."""
        args = ["edit", os.fspath(self.scene), "--config", self.pipeline, "--roi", self.roi, "--prompt", self.prompt,
                "--iterations", str(self.iterations), "--out", os.fspath(out)]  # fmt: skip
        if self.seed is not None:
            args += ["--seed", str(self.seed)]
        if self.up is not None and not any(".up_axis=" in item for item in self.overrides):
            args.append(f"--up={self.up}")
        sets = list(self.overrides)
        if self.category.strip():
            sets.append(f"prompt.category={json.dumps(self.category.strip())}")
        if self.concept is not None:
            sets.append(f"concept.path={json.dumps(os.fspath(self.concept))}")
        sets.append(f"edit.checkpoint_every={self.preview_every}")
        for item in sets:
            args += ["--set", item]
        return args


@dataclass(frozen=True)
class Progress:
    """Where a run stands, from its files.

    Attributes:
        step: iterations done by the newest checkpoint (0: none yet).
        total: the run's iterations.
        checkpoint: the newest checkpoint file, or None.
        done: report.json says "finished" and edited.ply is there.
    """

    step: int
    total: int
    checkpoint: Path | None
    done: bool

    @property
    def fraction(self) -> float:
        """``step / total`` in [0, 1] (1 when done)."""
        if self.done:
            return 1.0
        return min(1.0, self.step / self.total) if self.total > 0 else 0.0


@dataclass
class EditRun:
    """One run folder and the ``gaussedit edit`` process working on it (at most one at a time).

    Args:
        run_dir: the run's ``--out`` folder (must not exist yet, or be empty, for :meth:`start`).
        total: the run's iterations (updated by :meth:`resume` with new iterations).
        python: the interpreter that runs ``-m gaussedit``.
    """

    run_dir: Path
    total: int
    python: str = sys.executable
    env: dict[str, str] | None = None
    _proc: subprocess.Popen | None = field(default=None, repr=False)
    _stopping: bool = field(default=False, repr=False)
    _log: object = field(default=None, repr=False)
    _launched_at: float = field(default=0.0, repr=False)
    _log_offset: int = field(default=0, repr=False)
    launch_step: int = field(default=0, repr=False)

    @property
    def log_path(self) -> Path:
        """``RUN.log`` beside the run folder: the process's stdout and stderr."""
        return self.run_dir.with_name(self.run_dir.name + ".log")

    # ------------------------------------------------------------------ control
    def start(self, job: EditJob) -> None:
        """Start ``gaussedit edit`` for ``job`` writing to the run folder.

        Raises:
            GaussEditError: a process of this run is still running.
        """
        self.total = job.iterations
        self._launch(job.edit_args(self.run_dir))

    def resume(self, iterations: int | None = None) -> None:
        """Continue the run from its newest checkpoint (``--iterations`` when it changes the run's length).

        Raises:
            GaussEditError: still running, or the run has no checkpoint to resume from.
        """
        if not list_checkpoints(self.run_dir):
            raise GaussEditError(f"run {self.run_dir.name} has no checkpoint to resume from; start a new run")
        args = ["edit", "--resume", os.fspath(self.run_dir)]
        if iterations is not None and iterations != self.total:
            if iterations < 1:
                raise GaussEditError(f"iterations must be at least 1, got {iterations}")
            args += ["--iterations", str(iterations)]
            self.total = iterations
        self._launch(args)

    def _launch(self, args: Sequence[str]) -> None:
        if self.running:
            raise GaussEditError(f"run {self.run_dir.name} is still running; stop it first")
        self.run_dir.parent.mkdir(parents=True, exist_ok=True)
        self._close_log()
        log = open(self.log_path, "ab")  # noqa: SIM115 - closed when the process ends
        log.write(f"$ gaussedit {' '.join(args)}\n".encode())
        log.flush()
        self._log = log
        self._stopping = False
        self._launched_at, self._log_offset = time.monotonic(), log.tell()
        self.launch_step = self.progress().step
        env = dict(os.environ if self.env is None else self.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        env["COLUMNS"] = "400"  # one log record per line of RUN.log (rich wraps at 80 columns otherwise)
        self._proc = subprocess.Popen(
            [self.python, "-m", "gaussedit", *args], stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
            env=env, start_new_session=True,  # Ctrl-C on the editor's terminal is not the run's: stop() decides
        )  # fmt: skip
        logger.info("run %s started (pid %d): gaussedit %s", self.run_dir.name, self._proc.pid, " ".join(args))

    def stop(self) -> None:
        """Ask the process to stop as Ctrl-C would (SIGINT): it checkpoints and exits with code 130."""
        if self.running and self._proc is not None and not self._stopping:
            self._stopping = True
            self._proc.send_signal(signal.SIGINT)
            logger.info("run %s: stop requested (SIGINT)", self.run_dir.name)

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for the process to end; its exit code, or None (no process, or still running at ``timeout``)."""
        if self._proc is None:
            return None
        try:
            code = self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None
        self._close_log()
        return code

    def kill(self) -> None:
        """End the process at once (no checkpoint); for a run that does not stop."""
        if self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        self._close_log()

    def _close_log(self) -> None:
        if self._log is not None and (self._proc is None or self._proc.poll() is not None):
            self._log.close()  # type: ignore[attr-defined]
            self._log = None

    # ------------------------------------------------------------------ state
    @property
    def running(self) -> bool:
        """Whether the process is alive."""
        return self._proc is not None and self._proc.poll() is None

    @property
    def returncode(self) -> int | None:
        """The last process's exit code (None while running or before any)."""
        return None if self._proc is None else self._proc.poll()

    def state(self) -> str:
        """One of :data:`STATES`: running, stopping, stopped (exit 130, resumable), done, failed."""
        if self.running:
            return "stopping" if self._stopping else "running"
        code = self.returncode
        if code == EXIT_DONE:
            return "done"
        if code == EXIT_INTERRUPTED or (code is not None and code < 0 and self._stopping):
            return "stopped"
        return "failed"

    def progress(self) -> Progress:
        """The newest checkpoint's step and whether report.json says done (cheap: names and one small file)."""
        found = list_checkpoints(self.run_dir)
        newest = found[-1] if found else None
        step = int(_STEP_RE.match(newest.name).group(1)) if newest is not None else 0  # type: ignore[union-attr]
        done = (not self.running and self.report_status() == REPORT_FINISHED  # a resumed run: the old report is stale
                and (self.run_dir / "edited.ply").is_file())  # fmt: skip
        return Progress(min(step, self.total), self.total, newest, done)

    def report_status(self) -> str | None:
        """The ``status`` of ``RUN/report.json`` (None while there is none)."""
        from gaussedit.edit.report import read_json
        from gaussedit.errors import GaussEditError

        try:
            return read_json(self.run_dir / "report.json").get("status")
        except (GaussEditError, ValueError, AttributeError):
            return None

    @property
    def seconds_since_launch(self) -> float:
        """Seconds since the last start or resume of the process."""
        return time.monotonic() - self._launched_at

    def activity(self) -> str:
        """What the process last said it is doing: the message of its newest log record since this launch
        (``"initialization: 1536 of 1536 Gaussians ..."``), without the level; empty before its first."""
        try:
            with open(self.log_path, "rb") as f:
                size = os.path.getsize(self.log_path)
                f.seek(max(self._log_offset, size - 4096))
                lines = f.read().decode(errors="replace").splitlines()
        except OSError:
            return ""
        for line in reversed(lines):
            level, _, message = line.strip().partition(" ")
            if level in ("INFO", "WARNING") and message.strip():
                return " ".join(message.split())[:200]
        return ""

    def last_message(self) -> str:
        """The last non-empty line the process wrote (its one-line error, or the resume hint), trimmed."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(max(0, os.path.getsize(self.log_path) - 4096))
                lines = f.read().decode(errors="replace").splitlines()
        except OSError:
            return ""
        for line in reversed(lines):
            if line.strip():
                return " ".join(line.split())[:300]
        return ""


def next_run_dir(runs: Path, prefix: str = "run") -> Path:
    """The first ``runs/run-NNNN`` that does not exist yet (and has no ``.log`` beside it)."""
    runs.mkdir(parents=True, exist_ok=True)
    taken = {p.name for p in runs.iterdir()}
    n = 1
    while f"{prefix}-{n:04d}" in taken or f"{prefix}-{n:04d}.log" in taken:
        n += 1
    return runs / f"{prefix}-{n:04d}"


def wait_until(predicate, timeout: float, interval: float = 0.05) -> bool:
    """Poll ``predicate()`` until it is true or ``timeout`` seconds passed; whether it became true."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval)
    return bool(predicate())
