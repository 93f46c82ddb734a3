"""The local backend's worker process: ``python -m gaussedit.batch.worker RUN_DIR/job.json PARENT_PID``.

Runs one job (:func:`gaussedit.batch.runner.run_job`) and prints its outcome as the last line of stdout, prefixed
with :data:`OUTCOME_PREFIX`; log lines go to stderr, which the batch points at the job's ``job.log``. Exit code 0
finished, 1 failed, 130 interrupted. If the batch process goes away (killed), the job stops after the current
iteration with a checkpoint, as on Ctrl-C, so a later ``gaussedit batch`` resumes it and no orphan keeps running.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # as the CLI does, before torch is imported

import json
import logging
import sys
from pathlib import Path

OUTCOME_PREFIX = "GAUSSEDIT_BATCH_OUTCOME "
EXIT_CODES = {"finished": 0, "failed": 1, "interrupted": 130}


def watchdog_registry(parent_pid: int):
    """A registry whose hooks include a watchdog that stops the job (like Ctrl-C: a checkpoint, then exit 130)
    once the batch process that started this worker is gone."""
    from gaussedit.registry import Registry, hookimpl

    class ParentWatch:
        @hookimpl
        def gaussedit_iteration_end(self, step, losses, mode, guidance):
            if parent_pid > 0 and os.getppid() != parent_pid:
                logging.getLogger("gaussedit.batch").warning("the batch process is gone; stopping this job")
                raise KeyboardInterrupt

    registry = Registry()
    registry.hook_manager().register(ParentWatch(), name="gaussedit-batch-parent-watch")
    return registry


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m gaussedit.batch.worker RUN_DIR/job.json PARENT_PID", file=sys.stderr)
        return 2
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    log = logging.getLogger("gaussedit")
    log.handlers[:] = [handler]
    log.setLevel(logging.INFO)
    log.propagate = False

    from gaussedit.allocator import tune_allocator
    from gaussedit.batch.runner import JobSpec, _read_json, run_job
    from gaussedit.errors import GaussEditError

    tune_allocator()  # as the command line does

    try:
        data = _read_json(Path(args[0]), "job file")
        if not isinstance(data, dict) or not isinstance(data.get("spec"), dict):
            raise GaussEditError(f"{args[0]}: not a gaussedit batch job file")
        spec = JobSpec.from_dict(data["spec"], where=f"{args[0]}: spec")
    except GaussEditError as exc:
        outcome = {"status": "failed", "error": " ".join(str(exc).split())}
    else:
        outcome = run_job(spec, registry=watchdog_registry(int(args[1])))
    sys.stdout.write(OUTCOME_PREFIX + json.dumps(outcome) + "\n")
    sys.stdout.flush()
    return EXIT_CODES.get(outcome.get("status", "failed"), 1)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
