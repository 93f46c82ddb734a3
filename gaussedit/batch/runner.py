"""One job of a batch: its run folder, whether it is finished, and running it (from its newest checkpoint if any).

A job's run folder is ``DIR/jobs/<name>/``: the edit's own outputs (``edited.ply``, ``before.png``, ``after.png``,
``report.json``, ``checkpoints/``) plus

* ``job.json``: the job as the batch ran it and its fingerprint (:func:`gaussedit.batch.checks.job_fingerprint`),
  written by the batch before the job first starts;
* ``worker.pid``: the process id (and host) of the process running, or last running, the job;
* ``attempts.log``: one line per process start of the job (so retries after a lost worker can be counted);
* ``job.log``: the job's log lines (and a crashed worker's traceback).

The job is **finished** when ``report.json`` says so and ``job.json``'s fingerprint is the job's: then nothing
runs. Otherwise it resumes from its newest good checkpoint (a damaged newer one is set aside, as
``gaussedit edit --resume`` does), or starts afresh when there is none; either way the outputs are byte-identical
to an uninterrupted run of the job, because each job runs in a process of its own with the same thread count.
:func:`run_job` is what a worker process (local backend) or a Ray task (Ray backend) calls.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gaussedit.errors import ConfigError, GaussEditError

logger = logging.getLogger(__name__)

JOBS_DIR = "jobs"
JOB_FILE = "job.json"
PID_FILE = "worker.pid"
ATTEMPTS_FILE = "attempts.log"
LOG_FILE = "job.log"
LOCK_FILE = ".job.lock"
CONCEPTS_ROOT = "."  # image-prompt concepts are cached in DIR/concepts/ (shared by the jobs of a batch)
JOB_FORMAT = 1
REPORT_FILE = "report.json"


class JobFolderError(GaussEditError):
    """A run folder that belongs to another job definition (or to no batch at all)."""


class JobBusy(GaussEditError):
    """The job's run folder is locked by another process running it."""


@dataclass
class JobSpec:
    """What a worker needs to run one job (JSON-ready; ``job.json`` holds it).

    Attributes mirror :class:`gaussedit.batch.jobs.Job`, with paths as absolute strings, plus ``run_dir`` (the
    job's folder), ``batch_dir`` (the batch's ``--out``) and ``fingerprint``.
    """

    name: str
    index: int
    run_dir: str
    batch_dir: str
    fingerprint: str
    scene: str
    pipeline: str
    overrides: list[str] = field(default_factory=list)
    roi: str | dict[str, Any] | None = None
    prompt: str | None = None
    seed: int | None = None
    iterations: int | None = None
    image: str | None = None
    category: str | None = None
    concept_steps: int = 250
    threads: int = 1

    @classmethod
    def from_checked(cls, checked: Any, batch_dir: Path) -> JobSpec:
        job = checked.job
        return cls(
            name=job.name,
            index=job.index,
            run_dir=str(job_dir(batch_dir, job.name)),
            batch_dir=str(Path(batch_dir).resolve()),
            fingerprint=checked.fingerprint,
            scene=str(job.scene.resolve()),
            pipeline=job.pipeline,
            overrides=job.all_overrides(),
            roi=job.roi,
            prompt=job.prompt,
            seed=job.seed,
            iterations=job.iterations,
            image=str(job.image.resolve()) if job.image else None,
            category=job.category,
            concept_steps=job.concept_steps,
            threads=job.threads,
        )

    def as_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = JOB_FILE) -> JobSpec:
        from gaussedit.config import validate_dataclass

        return validate_dataclass(cls, data, where=where)


def job_dir(batch_dir: Path, name: str) -> Path:
    return Path(batch_dir).resolve() / JOBS_DIR / name


def _read_json(path: Path, what: str) -> Any:
    from gaussedit.text_files import read_text_file

    text = read_text_file(path, what=what, error=ConfigError)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None


def write_json_atomic(path: Path, data: Any) -> None:
    from gaussedit.io.atomic import atomic_write

    text = json.dumps(data, indent=2, allow_nan=False) + "\n"
    with atomic_write(path) as f:
        f.write(text.encode("utf-8"))


# ------------------------------------------------------------------------------------------- folder states
@dataclass
class FolderState:
    """What a job's run folder holds before the batch runs it.

    Attributes:
        state: ``"new"`` (no folder or an empty one), ``"finished"`` (report.json finished, same fingerprint),
            ``"resume"`` (a checkpoint to continue from), ``"restart"`` (the folder is this job's, with nothing to
            resume: it starts again).
        step: the newest checkpoint's step (``"resume"``).
        report: the finished run's report (``"finished"``).
    """

    state: str
    step: int | None = None
    report: dict[str, Any] | None = None


def folder_state(run_dir: Path, fingerprint: str, label: str) -> FolderState:
    """The state of a job's run folder.

    Raises:
        JobFolderError: the folder holds another job definition's run (its ``job.json`` fingerprint differs), or
            files that are not a batch job's; one line telling to remove the folder or rename the job.
    """
    from gaussedit.run.folder import list_checkpoints

    run_dir = Path(run_dir)
    if not run_dir.exists() or (run_dir.is_dir() and not any(run_dir.iterdir())):
        return FolderState("new")
    fix = f"remove {str(run_dir)!r} to run the job again, or rename the job"
    if not run_dir.is_dir():
        raise JobFolderError(f"{label}: {str(run_dir)!r} is a file, not a run folder; {fix}")
    spec_file = run_dir / JOB_FILE
    if not spec_file.is_file():
        raise JobFolderError(f"{label}: {str(run_dir)!r} exists but was not written by gaussedit batch; {fix}")
    try:
        stored = _read_json(spec_file, "job file")
        stored_fp = stored.get("fingerprint") if isinstance(stored, dict) else None
    except GaussEditError:
        stored_fp = None
    if stored_fp != fingerprint:
        raise JobFolderError(
            f"{label}: its run folder {str(run_dir)!r} holds a run of a different job definition (the pipeline, "
            f"overrides, scene, seed, iterations or threads changed); {fix}"
        )
    report = finished_report(run_dir, fingerprint)
    if report is not None:
        return FolderState("finished", report=report)
    found = list_checkpoints(run_dir)
    if found:
        return FolderState("resume", step=int(found[-1].name[5:-12]))
    return FolderState("restart")


def finished_report(run_dir: Path, fingerprint: str) -> dict[str, Any] | None:
    """The run's report when the job finished (report.json says "finished" and job.json has ``fingerprint``)."""
    run_dir = Path(run_dir)
    if not (run_dir / REPORT_FILE).is_file() or not (run_dir / JOB_FILE).is_file():
        return None
    try:
        report = _read_json(run_dir / REPORT_FILE, "report")
        stored = _read_json(run_dir / JOB_FILE, "job file")
    except GaussEditError:
        return None
    if not isinstance(report, dict) or report.get("status") != "finished":
        return None
    if not isinstance(stored, dict) or stored.get("fingerprint") != fingerprint:
        return None
    return report


def write_job_file(spec: JobSpec, job: dict[str, Any]) -> None:
    """``job.json`` of a job's run folder (the folder is created)."""
    run_dir = Path(spec.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(run_dir / JOB_FILE, {
        "gaussedit_batch_job": JOB_FORMAT, "fingerprint": spec.fingerprint, "job": job, "spec": spec.as_dict(),
    })  # fmt: skip


def count_attempts(run_dir: Path) -> int:
    """Process starts recorded in ``attempts.log``."""
    from gaussedit.text_files import read_text_file

    path = Path(run_dir) / ATTEMPTS_FILE
    if not path.is_file():
        return 0
    try:
        return sum(1 for line in read_text_file(path, what="attempts log").splitlines() if line.strip())
    except GaussEditError:
        return 0


# ------------------------------------------------------------------------------------------------ outcome
def outcome_from_report(report: dict[str, Any], **extra: Any) -> dict[str, Any]:
    """The batch summary's view of a finished run's report: iterations, speed, and the evaluation figures."""
    iterations = report.get("iterations") or {}
    timings = report.get("timings_s") or {}
    return {
        "status": "finished",
        "iterations": iterations.get("total"),
        "resumed_from": iterations.get("resumed_from"),
        "iterations_per_second": report.get("iterations_per_second"),
        "run_seconds": round(sum(v for k, v in timings.items() if not k.startswith("loop_")), 3),
        "evaluation": evaluation_figures(report.get("evaluation") or {}),
        **extra,
    }


def evaluation_figures(evaluation: dict[str, Any]) -> dict[str, Any]:
    """The headline figures of a report's ``evaluation``: CLIP directional similarity x100 and DINO similarity
    (``evaluation.metrics``), and the Janus marker views (``evaluation.janus_marker``), where configured."""
    out: dict[str, Any] = {}
    metrics = evaluation.get("metrics")
    if isinstance(metrics, dict):
        clip = metrics.get("clip_directional") or {}
        dino = metrics.get("dino") or {}
        out["clip_directional_x100"] = clip.get("mean_x100")
        out["dino"] = dino.get("mean")
    janus = evaluation.get("janus")
    if isinstance(janus, dict):
        out["janus_views"] = janus.get("mean_views_with_marker")
    return out


# -------------------------------------------------------------------------------------------------- running
@contextlib.contextmanager
def job_lock(run_dir: Path, label: str) -> Iterator[None]:
    """An exclusive lock on the run folder while a process runs the job (released when the process dies)."""
    path = Path(run_dir) / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except ImportError:  # pragma: no cover - not POSIX: no lock
            pass
        except OSError:
            holder = _read_pid(Path(run_dir))
            raise JobBusy(f"{label}: another process{f' ({holder})' if holder else ''} is running this job") from None
        yield
    finally:
        os.close(fd)


def _read_pid(run_dir: Path) -> str:
    from gaussedit.text_files import read_text_file

    try:
        return read_text_file(run_dir / PID_FILE, what="pid file").strip()
    except GaussEditError:
        return ""


def _record_start(run_dir: Path) -> None:
    from gaussedit.io.atomic import atomic_write

    pid, host = os.getpid(), socket.gethostname()
    with atomic_write(run_dir / PID_FILE) as f:
        f.write(f"{pid} {host}\n".encode())
    stamp = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    with open(run_dir / ATTEMPTS_FILE, "a", encoding="utf-8") as f:
        f.write(f"{stamp} pid={pid} host={host}\n")


@contextlib.contextmanager
def _log_to_file(path: Path | None) -> Iterator[None]:
    """gaussedit's log lines (INFO and up) also go to ``path`` for the duration (a Ray task's job.log)."""
    if path is None:
        yield
        return
    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    log = logging.getLogger("gaussedit")
    previous = log.level
    log.addHandler(handler)
    if log.level == logging.NOTSET or log.level > logging.INFO:
        log.setLevel(logging.INFO)
    try:
        yield
    finally:
        log.removeHandler(handler)
        log.setLevel(previous)
        handler.close()


def run_job(
    spec: JobSpec | dict[str, Any],
    *,
    log_file: bool = False,
    registry: Any = None,
) -> dict[str, Any]:
    """Run one job in this process: finished → its report's figures; else resume or start, then the outcome.

    Args:
        spec: the job (a :class:`JobSpec` or its dict).
        log_file: also write the log lines to the run folder's ``job.log`` (Ray tasks; a local worker's stderr
            already goes there).
        registry: the component registry (e.g. with a watchdog hook registered); default the installed plugins.

    Returns:
        ``{"name", "status": "finished" | "failed" | "interrupted", "seconds", "error", ...}`` (see
        :func:`outcome_from_report`); never raises for a job's own failure (user error, plugin failure, bug).
    """
    import torch

    if isinstance(spec, dict):
        spec = JobSpec.from_dict(spec)
    label = f"job {spec.index} {spec.name!r}"
    run_dir = Path(spec.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    base = {"name": spec.name, "pid": os.getpid(), "host": socket.gethostname()}
    try:
        with job_lock(run_dir, label), _log_to_file(run_dir / LOG_FILE if log_file else None):
            _record_start(run_dir)
            torch.set_num_threads(spec.threads)  # CPU reductions split by thread: fixed per job, for the bytes
            report = finished_report(run_dir, spec.fingerprint)
            if report is not None:
                logger.info("%s: already finished", label)
                return outcome_from_report(report, **base, seconds=0.0, reused=True)
            result = _run_edit(spec, run_dir, label, registry)
            return outcome_from_report(result.report, **base, seconds=round(time.perf_counter() - t0, 3))
    except KeyboardInterrupt as exc:  # Ctrl-C forwarded by the batch, a Ray cancel, or the parent watchdog
        step = getattr(exc, "step", None)
        where = f"stopped after iteration {step}" if step is not None else "stopped"
        checkpoint = getattr(exc, "checkpoint", None)
        kept = "; its checkpoint resumes it" if checkpoint is not None else ""
        return {**base, "status": "interrupted", "seconds": round(time.perf_counter() - t0, 3),
                "error": f"interrupted: {where}{kept}"}  # fmt: skip
    except Exception as exc:  # the job's own failure: reported, the batch goes on
        from gaussedit.registry.failures import PluginFailure

        if isinstance(exc, (GaussEditError, PluginFailure, OSError)):
            message = " ".join(str(exc).split())
        else:
            logger.exception("%s: crashed", label)
            message = f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"
        return {**base, "status": "failed", "seconds": round(time.perf_counter() - t0, 3), "error": message}


def _run_edit(spec: JobSpec, run_dir: Path, label: str, registry: Any) -> Any:
    from gaussedit.edit import load_edit_config, run_edit
    from gaussedit.run.folder import list_checkpoints

    overrides = list(spec.overrides)
    if spec.image:
        overrides += _image_prompt(spec)
    config = load_edit_config(
        spec.pipeline, overrides, roi=spec.roi, prompt=spec.prompt, seed=spec.seed, iterations=spec.iterations
    )  # fmt: skip
    if list_checkpoints(run_dir) and _resumable(run_dir, label):
        logger.info("%s: resuming from its newest checkpoint", label)
        return run_edit(spec.scene, config, resume=run_dir, registry=registry, pipeline_label=spec.pipeline)
    logger.info("%s: starting", label)
    return run_edit(spec.scene, config, out_dir=run_dir, force=True, registry=registry, pipeline_label=spec.pipeline)


def _resumable(run_dir: Path, label: str) -> bool:
    """Whether a checkpoint of the folder loads; when none does, each is set aside as ``*.damaged`` (one warning)
    and the job starts again (its result is the same bytes)."""
    from gaussedit.run.checkpoint import DamagedCheckpoint, load_checkpoint
    from gaussedit.run.folder import DAMAGED_SUFFIX, list_checkpoints

    found = list_checkpoints(run_dir)
    for path in reversed(found):
        try:
            load_checkpoint(path)
            return True
        except DamagedCheckpoint:
            continue
    for path in found:
        with contextlib.suppress(OSError):
            path.rename(path.with_name(path.name + DAMAGED_SUFFIX))
    logger.warning("%s: none of its %d checkpoint(s) can be resumed (set aside as *%s); starting it again",
                   label, len(found), DAMAGED_SUFFIX)  # fmt: skip
    return False


def _image_prompt(spec: JobSpec) -> list[str]:
    """Overrides using the concept learned from the job's image (the concept stage, cached in ``DIR/concepts/``)."""
    from gaussedit.edit.request import concept_stage

    return concept_stage(spec.pipeline, spec.overrides, spec.image, spec.category or "", steps=spec.concept_steps,
                         root=Path(spec.batch_dir))  # fmt: skip
