"""The local backend: each job in a fresh worker process (``python -m gaussedit.batch.worker``), N at a time.

A worker that dies from a signal (SIGKILL, the OOM killer, ...) is started again for the same job, which resumes
from its newest checkpoint, up to ``retries`` times. A worker runs in a session of its own, so a Ctrl-C in the
terminal reaches the batch only; the batch then forwards one SIGINT to each running worker, which finishes its
iteration, writes a checkpoint and exits (a second Ctrl-C forwards a second SIGINT: the workers stop at once and
their previous checkpoints stay). A worker notices when the batch process is gone and stops the same way.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from gaussedit.batch.runner import JOB_FILE, LOG_FILE, JobSpec, count_attempts
from gaussedit.batch.worker import OUTCOME_PREFIX

logger = logging.getLogger(__name__)

POLL_S = 0.05


@dataclass
class _Running:
    spec: JobSpec
    proc: subprocess.Popen
    log: IO[bytes]
    out: IO[bytes]
    started: float
    attempt: int


def worker_command(spec: JobSpec, python: str | None = None) -> list[str]:
    return [python or sys.executable, "-m", "gaussedit.batch.worker", str(Path(spec.run_dir) / JOB_FILE),
            str(os.getpid())]  # fmt: skip


def worker_env(spec: JobSpec) -> dict[str, str]:
    """The worker's environment: the batch's, with the job's thread count for numba and OpenMP."""
    env = dict(os.environ)
    env["NUMBA_NUM_THREADS"] = str(spec.threads)
    env["OMP_NUM_THREADS"] = str(spec.threads)
    env.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    return env


def run_local(specs: list[JobSpec], events: Any, *, workers: int = 1, retries: int = 3) -> bool:
    """Run ``specs`` in up to ``workers`` worker processes; report to ``events`` (see
    :class:`gaussedit.batch.summary.BatchSummary`: ``started``, ``retrying``, ``finished``).

    Returns:
        False when interrupted by Ctrl-C (the running jobs stopped with a checkpoint), True otherwise.
    """
    queue = list(specs)
    running: list[_Running] = []
    attempts: dict[str, int] = {}
    stopping = 0
    try:
        while queue or running:
            try:
                while queue and len(running) < workers and not stopping:
                    spec = queue.pop(0)
                    attempts[spec.name] = attempts.get(spec.name, 0) + 1
                    running.append(_start(spec, attempts[spec.name]))
                    events.started(spec.name, attempts[spec.name])
                for item in list(running):
                    code = item.proc.poll()
                    if code is None:
                        continue
                    running.remove(item)
                    retry = _finished(item, code, events, retries, stopping > 0)
                    if retry:
                        queue.insert(0, item.spec)
                time.sleep(POLL_S)
            except KeyboardInterrupt:
                stopping += 1
                if stopping == 1:
                    logger.warning("Ctrl-C: stopping the running jobs after their current iteration, with a "
                                   "checkpoint (press again to stop them at once)")  # fmt: skip
                for item in running:
                    _signal(item.proc, signal.SIGINT)
                if stopping > 2:
                    for item in running:
                        _signal(item.proc, signal.SIGKILL)
                queue.clear()
    finally:
        for item in running:  # only on an unexpected error: do not leave workers behind
            _signal(item.proc, signal.SIGKILL)
            item.proc.wait()
            item.log.close()
            item.out.close()
    return stopping == 0


def _start(spec: JobSpec, attempt: int) -> _Running:
    run_dir = Path(spec.run_dir)
    log = open(run_dir / LOG_FILE, "ab")  # noqa: SIM115 - closed when the worker ends
    out = tempfile.TemporaryFile()  # noqa: SIM115 - a file, not a pipe: a chatty plugin cannot block the worker
    proc = subprocess.Popen(
        worker_command(spec), stdin=subprocess.DEVNULL, stdout=out, stderr=log, env=worker_env(spec),
        start_new_session=True,
    )  # fmt: skip
    logger.debug("job %r: worker pid %d (attempt %d)", spec.name, proc.pid, attempt)
    return _Running(spec, proc, log, out, time.perf_counter(), attempt)


def _signal(proc: subprocess.Popen, sig: int) -> None:
    if proc.poll() is None:
        try:
            proc.send_signal(sig)
        except OSError:
            pass


def _finished(item: _Running, code: int, events: Any, retries: int, stopping: bool) -> bool:
    """Report a worker's end; True when the job is to be started again (its worker was lost)."""
    item.out.seek(0)
    out = item.out.read()
    item.out.close()
    item.log.close()
    seconds = round(time.perf_counter() - item.started, 3)
    outcome = _outcome(out)
    if outcome is None:
        if code < 0:
            try:
                why = f"killed by {signal.Signals(-code).name}"
            except ValueError:
                why = f"killed by signal {-code}"
        else:
            why = f"exited with code {code} without an outcome (see {Path(item.spec.run_dir) / LOG_FILE})"
        if not stopping and item.attempt <= retries:
            events.retrying(item.spec.name, item.attempt, f"worker (pid {item.proc.pid}) {why}")
            return True
        status = "interrupted" if stopping else "failed"
        detail = f"worker (pid {item.proc.pid}) {why}" + ("" if stopping else f", {item.attempt} time(s)")
        outcome = {"name": item.spec.name, "status": status, "error": detail}
    outcome.setdefault("seconds", seconds)
    outcome["attempt"] = item.attempt
    outcome["attempts_total"] = count_attempts(Path(item.spec.run_dir))
    events.finished(item.spec.name, outcome)
    return False


def _outcome(stdout: bytes) -> dict[str, Any] | None:
    for line in reversed(stdout.decode("utf-8", errors="replace").splitlines()):
        if line.startswith(OUTCOME_PREFIX):
            try:
                data = json.loads(line[len(OUTCOME_PREFIX):])
            except json.JSONDecodeError:
                return None
            return data if isinstance(data, dict) else None
    return None


class LocalBackend:
    """Local worker processes (the default backend); the same interface as :class:`~gaussedit.batch.ray_backend.
    RayBackend`."""

    kind = "local"

    def __init__(self, workers: int = 1, *, retries: int = 3) -> None:
        self.workers = workers
        self.retries = retries

    def describe(self) -> dict[str, Any]:
        return {"kind": "local", "workers": self.workers, "retries": self.retries}

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def run(self, tasks: list[tuple[JobSpec, Any]], events: Any) -> bool:
        return run_local([spec for spec, _ in tasks], events, workers=self.workers, retries=self.retries)
