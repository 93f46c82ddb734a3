"""The Ray backend: one Ray task per job, on an existing cluster (``--ray auto`` / ``--ray ADDRESS``) or on a Ray
instance started for the batch (``--ray local``).

Ray is an optional dependency (``pip install gaussedit[ray]``): this module is imported only when ``--ray`` is
given, and imports ``ray`` only inside its functions. Each task asks for the job's ``[resources]`` (``num_cpus``,
``num_gpus``, ``memory``), runs in a worker process of its own (``max_calls=1``) with the job's thread count in
its environment, and has ``max_retries = --retries``: when its worker process or node is lost, Ray runs the task
again, and the job resumes from its newest checkpoint. The task body is :func:`gaussedit.batch.runner.run_job`,
the same as a local worker's.
"""

from __future__ import annotations

import logging
import os
from typing import Any

from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)

LOCAL_OBJECT_STORE_BYTES = 256 * 1024**2
"""Object store of a ``--ray local`` instance: tasks pass only small dicts (the jobs' files stay on disk)."""
INSTALL_HINT = "pip install gaussedit[ray]"


def import_ray() -> Any:
    """``ray``, or a one-line error saying how to install it."""
    try:
        import ray
    except ImportError:
        raise GaussEditError(f"--ray needs Ray, an optional dependency: {INSTALL_HINT}") from None
    return ray


def ray_task(spec: dict[str, Any]) -> dict[str, Any]:
    """The body of a job's Ray task (module level, so Ray finds it by reference in the worker)."""
    from gaussedit.allocator import tune_allocator
    from gaussedit.batch.runner import run_job

    tune_allocator()  # as the command line does (idempotent: Ray reuses worker processes)
    return run_job(spec, log_file=True)


class RayBackend:
    """Connects on :meth:`open` (before the batch writes anything), runs the jobs, disconnects on :meth:`close`.

    Args:
        address: ``"local"`` (start a Ray instance in this process), ``"auto"`` (the cluster this machine belongs
            to) or a cluster address (``HOST:PORT``, ``ray://HOST:10001``).
        retries: ``max_retries`` of each task (worker or node losses).
        num_cpus: CPUs of a ``local`` instance (default: all).
        init_kwargs: more ``ray.init`` arguments (e.g. ``object_store_memory``).
    """

    kind = "ray"

    def __init__(self, address: str, *, retries: int = 3, num_cpus: int | None = None,
                 init_kwargs: dict[str, Any] | None = None) -> None:  # fmt: skip
        self.address = address
        self.retries = retries
        self.num_cpus = num_cpus
        self.init_kwargs = dict(init_kwargs or {})
        self.ray: Any = None
        self._connected_here = False

    def describe(self) -> dict[str, Any]:
        return {"kind": "ray", "address": self.address, "retries": self.retries, "num_cpus": self.num_cpus}

    def open(self) -> None:
        ray = self.ray = import_ray()
        if ray.is_initialized():  # the caller's own connection (embedding code, tests)
            return
        kwargs: dict[str, Any] = {"log_to_driver": False, **self.init_kwargs}
        if self.address == "local":
            kwargs.setdefault("num_cpus", self.num_cpus or os.cpu_count() or 1)
            kwargs.setdefault("include_dashboard", False)
            kwargs.setdefault("object_store_memory", LOCAL_OBJECT_STORE_BYTES)
        else:
            kwargs["address"] = self.address
        try:
            ray.init(**kwargs)
        except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
            hint = "start one with 'ray start --head' or pass --ray local" if self.address != "local" else \
                "check the Ray installation"  # fmt: skip
            raise GaussEditError(
                f"--ray {self.address}: cannot start or reach a Ray cluster ({' '.join(str(exc).split())}); {hint}"
            ) from None
        self._connected_here = True
        logger.info("Ray: %s, resources %s", "local instance" if self.address == "local" else self.address,
                    {k: v for k, v in ray.cluster_resources().items() if not k.startswith("node:")})  # fmt: skip

    def close(self) -> None:
        if self.ray is not None and self._connected_here:
            self.ray.shutdown()
            self._connected_here = False

    def run(self, tasks: list[tuple[Any, Any]], events: Any) -> bool:
        """Submit one task per (spec, resources) and report each outcome to ``events``.

        Returns:
            False when interrupted by Ctrl-C (the running tasks were cancelled: each stops after its current
            iteration with a checkpoint), True otherwise.
        """
        ray = self.ray
        remote = ray.remote(max_calls=1)(ray_task)  # a fresh worker process per job, as the local backend has
        pending: dict[Any, Any] = {}
        for spec, resources in tasks:
            options: dict[str, Any] = {
                "num_cpus": resources.cpus,
                "num_gpus": resources.gpus,
                "max_retries": self.retries,
                "retry_exceptions": False,
                "name": f"gaussedit-batch:{spec.name}",
                "runtime_env": {"env_vars": {
                    "NUMBA_NUM_THREADS": str(spec.threads), "OMP_NUM_THREADS": str(spec.threads),
                    "OMP_WAIT_POLICY": os.environ.get("OMP_WAIT_POLICY", "PASSIVE"),
                }},
            }  # fmt: skip
            if resources.memory:
                options["memory"] = resources.memory
            pending[remote.options(**options).remote(spec.as_dict())] = spec
            events.started(spec.name, 1, submitted=True)
        stopping = 0
        while pending:
            try:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                for ref in ready:
                    spec = pending.pop(ref)
                    events.finished(spec.name, self._outcome(ref, spec, stopping > 0))
            except KeyboardInterrupt:
                stopping += 1
                if stopping == 1:
                    logger.warning("Ctrl-C: cancelling the jobs; running ones stop after their current iteration, "
                                   "with a checkpoint (press again to stop them at once)")  # fmt: skip
                for ref, spec in pending.items():
                    try:
                        ray.cancel(ref, force=stopping > 1)
                    except Exception as exc:  # noqa: BLE001 - best effort while stopping
                        logger.debug("cancelling %s: %s", spec.name, exc)
                if stopping > 1:
                    for spec in pending.values():
                        events.finished(spec.name, {"name": spec.name, "status": "interrupted", "error": "stopped"})
                    pending.clear()
        return stopping == 0

    def _outcome(self, ref: Any, spec: Any, stopping: bool) -> dict[str, Any]:
        from pathlib import Path

        from gaussedit.batch.runner import count_attempts

        ray = self.ray
        try:
            outcome = ray.get(ref)
        except ray.exceptions.TaskCancelledError:
            outcome = {"name": spec.name, "status": "interrupted" if stopping else "failed", "error": "cancelled"}
        except ray.exceptions.RayError as exc:
            first = " ".join(str(exc).split())[:300]
            outcome = {
                "name": spec.name, "status": "interrupted" if stopping else "failed",
                "error": f"Ray task lost after {self.retries} retries ({type(exc).__name__}: {first})",
            }  # fmt: skip
        outcome["attempts_total"] = count_attempts(Path(spec.run_dir))
        return outcome
