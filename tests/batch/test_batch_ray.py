"""Acceptance, Ray backend: on a local Ray instance (2 CPUs), 4 mock jobs; the worker process of one is SIGKILLed
mid-job, Ray retries its task, the job resumes from its checkpoint, and every job's edited.ply is byte-identical to
the same job run alone (and so to the local backend's)."""

from __future__ import annotations

import json
import signal

import pytest
from batch_helpers import NAMES, Killer

ray = pytest.importorskip("ray", reason="Ray is an optional dependency: pip install gaussedit[ray]")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals"),
]

RAY_INIT = {"object_store_memory": 200 * 1024**2, "include_dashboard": False}


def test_ray_local_with_a_killed_worker_gives_each_job_its_bytes_alone(batch_dir, alone, tmp_path, monkeypatch):
    from gaussedit.batch import plan_batch, run_batch

    # Ray runs its workers at nice 15; on a machine busy with other work they would crawl (docs/batch.md).
    monkeypatch.setenv("RAY_worker_niceness", "0")
    out = tmp_path / "out"
    plan = plan_batch(batch_dir / "jobs.toml", out)
    killer = Killer(out / "jobs" / "long")
    killer.start()
    try:
        result = run_batch(plan, ray="local", ray_cpus=2, ray_init=RAY_INIT, retries=2)
    finally:
        if ray.is_initialized():
            ray.shutdown()
    killer.join(5)
    assert killer.error is None and killer.killed, killer.error
    assert not ray.is_initialized()  # run_batch shut its instance down
    assert result.status == "finished", result.summary
    summary = json.loads((out / "batch.json").read_text())
    assert summary["backend"]["kind"] == "ray" and summary["counts"]["finished"] == 4
    jobs = {j["name"]: j for j in summary["jobs"]}
    assert jobs["long"]["attempts"] == 2 and jobs["long"]["resumed_from"] >= 4  # Ray retried it; it resumed
    attempts = (out / "jobs" / "long" / "attempts.log").read_text().splitlines()
    assert f"pid={killer.killed} " in attempts[0] and f"pid={killer.killed} " not in attempts[1]
    for name in NAMES:
        assert (out / "jobs" / name / "edited.ply").read_bytes() == alone[name], name
        assert "starting" in (out / "jobs" / name / "job.log").read_text()
    assert (out / "contact_sheet.png").is_file()
