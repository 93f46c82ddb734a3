"""``gaussedit batch``: run the edits of a jobs file, in local worker processes or as Ray tasks, resumable per job.

Exit codes: 0 every job finished; 1 a job failed (the table and ``batch.json`` give its one-line error; the other
jobs ran); 2 user error (a bad jobs file, job, option or folder: one line naming the job and the key, before any
job starts, nothing written); 130 interrupted (Ctrl-C: the running jobs stop with a checkpoint; the same command
continues). See docs/batch.md.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import signal
import sys
import threading
from collections.abc import Iterator

logger = logging.getLogger(__name__)

EXIT_CODES = {"finished": 0, "failed": 1, "interrupted": 130}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "batch",
        help="run many edits (scenes x prompts x settings) from a jobs file, locally or on a Ray cluster",
        description="Run the edits of JOBS (a TOML jobs file: [defaults], [[job]] entries and [[sweep]] grids) into "
        "DIR/jobs/<name>/, each in a worker process of its own, resumable per job: a job whose worker is lost is run "
        "again from its newest checkpoint, finished jobs are never rerun, and running the same command again "
        "continues where it stopped. Writes DIR/batch.json and DIR/contact_sheet.png and prints a table. Every job "
        "is validated before any starts. See docs/batch.md.",
    )
    p.add_argument("jobs", metavar="JOBS.toml", help="the jobs file")
    p.add_argument("--out", "-o", required=True, metavar="DIR", help="batch folder (new, empty, or a batch's to continue)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", "-w", type=int, default=1, metavar="N",
                       help="local worker processes, one job each at a time (default 1)")  # fmt: skip
    where.add_argument(
        "--ray", metavar="ADDRESS",
        help="one Ray task per job: 'local' (start a Ray instance here), 'auto' (the cluster of this machine) or a "
        "cluster address (HOST:PORT, ray://HOST:10001); needs pip install gaussedit[ray]",
    )  # fmt: skip
    p.add_argument("--ray-cpus", type=int, metavar="N", help="CPUs of a --ray local instance (default: all)")
    p.add_argument("--retries", type=int, default=3, metavar="K",
                   help="run a job again from its checkpoint up to K times when its worker is lost (default 3)")  # fmt: skip
    p.add_argument("--dry-run", action="store_true",
                   help="validate and list the expanded jobs (and what each would do) without running anything")  # fmt: skip
    p.set_defaults(func=run_batch_command)


def run_batch_command(args: argparse.Namespace) -> int:
    from gaussedit.batch import make_backend, plan_batch, run_batch
    from gaussedit.errors import GaussEditError

    if args.ray_cpus is not None and args.ray != "local":
        raise GaussEditError("--ray-cpus sizes a --ray local instance; pass --ray local with it")
    if args.ray_cpus is not None and args.ray_cpus < 1:
        raise GaussEditError(f"--ray-cpus must be at least 1, got {args.ray_cpus}")
    make_backend(workers=args.workers, ray=None, retries=args.retries)  # option checks, before the heavy ones
    plan = plan_batch(args.jobs, args.out)
    if args.dry_run:
        print_plan(plan)
        return 0
    with _sigterm_as_ctrl_c():
        result = run_batch(
            plan, workers=args.workers, ray=args.ray, retries=args.retries, ray_cpus=args.ray_cpus,
            progress=not getattr(args, "quiet", False),
        )  # fmt: skip
    result.print_table()
    if result.status == "interrupted":
        print(f"gaussedit batch: interrupted; run the same command again to continue ({result.out_dir})",
              file=sys.stderr)  # fmt: skip
    return EXIT_CODES.get(result.status, 1)


@contextlib.contextmanager
def _sigterm_as_ctrl_c() -> Iterator[None]:
    """SIGTERM (``kill``, a cluster scheduler ending the allocation) stops the batch as Ctrl-C does: the running
    jobs write a checkpoint."""

    def handler(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def print_plan(plan) -> None:
    """The expanded jobs, on stdout (``--dry-run``)."""
    from rich.console import Console
    from rich.table import Table

    console = Console(file=sys.stdout, width=None if sys.stdout.isatty() else 200, soft_wrap=False)
    table = Table(title=f"gaussedit batch --dry-run: {len(plan.checked)} job(s) into {plan.out_dir}",
                  title_justify="left")  # fmt: skip
    common = set.intersection(*(set(c.job.overrides) for c in plan.checked)) if plan.checked else set()
    set_title = f"set (besides {len(common)} common to all)" if common and len(plan.checked) > 1 else "set"
    for title in ("#", "job", "scene", "pipeline", "roi", "prompt", "seed", "iterations", set_title, "would"):
        table.add_column(title, overflow="fold")
    for checked in plan.checked:
        job, config = checked.job, checked.config
        state = plan.states[job.name]
        would = {"new": "start", "restart": "start again", "finished": "skip (finished)",
                 "resume": f"resume from step {state.step}"}[state.state]  # fmt: skip
        prompt = job.prompt or config.prompt.object
        if job.image is not None:
            prompt = f"{prompt} (image {job.image.name}, {job.category})"
        roi = config.roi if isinstance(config.roi, str) else str(config.roi)
        table.add_row(
            str(job.index), job.name, job.scene.name, _short_pipeline(job.pipeline), roi, prompt, str(config.seed),
            str(config.edit.iterations), " ".join(o for o in job.overrides if o not in common or len(plan.checked) == 1)
            or "-", would,
        )  # fmt: skip
    console.print(table)


def _short_pipeline(pipeline: str) -> str:
    from pathlib import Path

    return Path(pipeline).name if "/" in pipeline or pipeline.endswith(".toml") else pipeline
