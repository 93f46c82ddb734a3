"""Batch edits: many scenes x prompts from one jobs file, in local worker processes or as Ray tasks, resumable
per job (``gaussedit batch``; ``docs/batch.md``).

>>> from gaussedit.batch import plan_batch, run_batch        # doctest: +SKIP
>>> plan = plan_batch("jobs.toml", "out/")                    # parse, expand, validate every job; writes nothing
>>> result = run_batch(plan, workers=2)                       # or ray="local" / "auto" / an address
>>> result.status, result.summary["jobs"][0]["status"]

The core never imports Ray: only :mod:`gaussedit.batch.ray_backend` does, inside its functions, when ``ray`` is
given.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gaussedit.batch.checks import CheckedJob, check_jobs
from gaussedit.batch.jobs import Job, JobsFileError, Resources, load_jobs
from gaussedit.batch.runner import (
    FolderState,
    JobBusy,
    JobFolderError,
    JobSpec,
    folder_state,
    job_dir,
    run_job,
    write_job_file,
)
from gaussedit.batch.summary import CONTACT_SHEET, SUMMARY_FILE, BatchSummary
from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)

BATCH_LOCK = ".batch.lock"
DEFAULT_RETRIES = 3

__all__ = [
    "CONTACT_SHEET",
    "SUMMARY_FILE",
    "BatchPlan",
    "BatchResult",
    "BatchSummary",
    "CheckedJob",
    "FolderState",
    "Job",
    "JobBusy",
    "JobFolderError",
    "JobSpec",
    "JobsFileError",
    "Resources",
    "check_jobs",
    "load_jobs",
    "plan_batch",
    "run_batch",
    "run_job",
]


@dataclass
class BatchPlan:
    """A validated batch: its jobs in order and the state of each one's run folder.

    Attributes:
        jobs_file: the jobs file.
        out_dir: the batch folder (``--out``).
        checked: the validated jobs.
        states: each job's :class:`FolderState` by name ("new", "finished", "resume", "restart").
    """

    jobs_file: Path
    out_dir: Path
    checked: list[CheckedJob]
    states: dict[str, FolderState] = field(default_factory=dict)

    @property
    def todo(self) -> list[CheckedJob]:
        """The jobs that are not finished yet."""
        return [c for c in self.checked if self.states[c.job.name].state != "finished"]


@dataclass
class BatchResult:
    """The end of a batch: ``status`` ("finished", "failed" or "interrupted") and the ``batch.json`` summary."""

    status: str
    summary: dict[str, Any]
    out_dir: Path
    batch: BatchSummary | None = None

    def print_table(self, file: Any = None) -> None:
        """The final table (see :meth:`BatchSummary.print_table`)."""
        if self.batch is not None:
            self.batch.print_table(file)


def check_batch_dir(out_dir: Path) -> None:
    """``--out`` must be new, empty, or a batch folder (it holds ``batch.json``) to continue.

    Raises:
        GaussEditError: a file, or a non-empty folder that is not a batch's.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise GaussEditError(f"--out {str(out_dir)!r} is a file; pass a folder")
    if not out_dir.exists() or not any(out_dir.iterdir()):
        return
    if not (out_dir / SUMMARY_FILE).is_file():
        raise GaussEditError(
            f"--out {str(out_dir)!r} is not empty and holds no {SUMMARY_FILE}, so it is not a batch folder; choose "
            "a new folder (an existing batch folder continues where it stopped)"
        )


def plan_batch(jobs_file: str | Path, out_dir: str | Path) -> BatchPlan:
    """Parse and expand the jobs file, validate every job, and find each run folder's state; writes nothing.

    Raises:
        JobsFileError: a bad jobs file or job (one line naming the job and the key).
        JobFolderError: a job's run folder holds another job definition's run.
        GaussEditError: ``out_dir`` is not usable.
    """
    jobs_file, out_dir = Path(jobs_file), Path(out_dir)
    jobs = load_jobs(jobs_file)
    check_batch_dir(out_dir)
    checked = check_jobs(jobs, jobs_file)
    states = {c.job.name: folder_state(job_dir(out_dir, c.job.name), c.fingerprint, c.job.label) for c in checked}
    return BatchPlan(jobs_file, out_dir, checked, states)


@contextlib.contextmanager
def _batch_lock(out_dir: Path) -> Iterator[None]:
    fd = os.open(out_dir / BATCH_LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # pragma: no cover - not POSIX
            pass
        except OSError:
            raise GaussEditError(f"another gaussedit batch is running in {str(out_dir)!r}; wait for it to end") from None
        yield
    finally:
        os.close(fd)


def make_backend(*, workers: int = 1, ray: str | None = None, retries: int = DEFAULT_RETRIES,
                 ray_cpus: int | None = None, ray_init: dict[str, Any] | None = None) -> Any:  # fmt: skip
    """The local backend, or the Ray backend when ``ray`` is given ("local", "auto" or an address)."""
    if workers < 1:
        raise GaussEditError(f"--workers must be at least 1, got {workers}")
    if retries < 0:
        raise GaussEditError(f"--retries must be at least 0, got {retries}")
    if ray is not None:
        if not ray.strip():
            raise GaussEditError("--ray needs 'local', 'auto' or a cluster address (HOST:PORT, ray://HOST:10001)")
        from gaussedit.batch.ray_backend import RayBackend

        return RayBackend(ray.strip(), retries=retries, num_cpus=ray_cpus, init_kwargs=ray_init)
    from gaussedit.batch.local import LocalBackend

    return LocalBackend(workers, retries=retries)


def run_batch(
    plan: BatchPlan | str | Path,
    out_dir: str | Path | None = None,
    *,
    workers: int = 1,
    ray: str | None = None,
    retries: int = DEFAULT_RETRIES,
    ray_cpus: int | None = None,
    ray_init: dict[str, Any] | None = None,
    progress: bool = False,
) -> BatchResult:
    """Run every job of a batch that is not finished yet, then write ``batch.json`` and the contact sheet.

    Args:
        plan: a :func:`plan_batch` result, or a jobs file (then ``out_dir`` is required).
        out_dir: the batch folder, with a jobs file.
        workers: local worker processes (without ``ray``).
        ray: "local", "auto" or a Ray cluster address: one Ray task per job.
        retries: how many times a job whose worker was lost is run again (from its checkpoint).
        ray_cpus: CPUs of a ``ray="local"`` instance (default: all).
        ray_init: more ``ray.init`` arguments.
        progress: a progress bar on stderr (when it is a terminal).

    Raises:
        GaussEditError: a bad jobs file, job, folder or option, before anything is written.
    """
    if not isinstance(plan, BatchPlan):
        if out_dir is None:
            raise GaussEditError("run_batch needs out_dir with a jobs file")
        plan = plan_batch(plan, out_dir)
    backend = make_backend(workers=workers, ray=ray, retries=retries, ray_cpus=ray_cpus, ray_init=ray_init)
    out = plan.out_dir
    backend.open()  # connecting to a cluster can fail: before anything is written
    try:
        out.mkdir(parents=True, exist_ok=True)
        with _batch_lock(out):
            summary = BatchSummary(out, plan.jobs_file, plan.checked, plan.states, backend.describe(),
                                   progress=progress)  # fmt: skip
            summary.write()
            tasks = []
            for checked in plan.todo:
                spec = JobSpec.from_checked(checked, out)
                write_job_file(spec, checked.job.describe())
                tasks.append((spec, checked.job.resources))
            done = len(plan.checked) - len(tasks)
            logger.info("batch: %d job(s), %d finished earlier, %d to run (%s)", len(plan.checked), done, len(tasks),
                        _describe(backend))  # fmt: skip
            interrupted = False
            try:
                interrupted = not backend.run(tasks, summary) if tasks else False
            except KeyboardInterrupt:
                interrupted = True
            status = summary.close(interrupted)
            return BatchResult(status, summary.as_dict(), out, summary)
    finally:
        backend.close()


def _describe(backend: Any) -> str:
    info = backend.describe()
    if info["kind"] == "local":
        return f"{info['workers']} local worker(s)"
    return f"Ray {info['address']}"
