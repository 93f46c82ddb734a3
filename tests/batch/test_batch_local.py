"""Acceptance, local backend: 4 mock jobs with ``--workers 2`` (one worker SIGKILLed mid-job) give each job's bytes
when run alone; re-running runs nothing; a changed job is refused; Ctrl-C stops with a checkpoint and the same
command continues to the same bytes."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from batch_helpers import NAMES, Killer, snapshot

from gaussedit.cli.main import main

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals"),
]


def _batch_process(jobs: Path, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "gaussedit", "-q", "batch", str(jobs), "--out", str(out), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


@pytest.fixture(scope="module")
def local_run(batch_dir, tmp_path_factory):
    """The 4 jobs with --workers 2, the long job's worker SIGKILLed after its first checkpoint."""
    out = tmp_path_factory.mktemp("local") / "out"
    killer = Killer(out / "jobs" / "long")
    killer.start()
    proc = _batch_process(batch_dir / "jobs.toml", out, "--workers", "2")
    try:
        stdout, stderr = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            proc.kill()
    killer.join(5)
    return out, proc.returncode, stdout, stderr, killer


def test_workers_2_with_a_killed_worker_give_each_job_its_bytes_alone(local_run, alone):
    out, code, stdout, stderr, killer = local_run
    assert killer.error is None and killer.killed, killer.error
    assert code == 0, stderr
    summary = json.loads((out / "batch.json").read_text())
    assert summary["status"] == "finished" and summary["counts"]["finished"] == 4
    jobs = {j["name"]: j for j in summary["jobs"]}
    assert tuple(jobs) == NAMES
    assert jobs["long"]["attempts"] == 2 and jobs["long"]["resumed_from"] >= 4  # retried, from its checkpoint
    assert all(jobs[n]["attempts"] == 1 and jobs[n]["resumed_from"] is None for n in NAMES[1:])
    for name in NAMES:
        assert (out / "jobs" / name / "edited.ply").read_bytes() == alone[name], name
        assert jobs[name]["iterations_per_second"] > 0
    assert "worker (pid" in stderr and "killed by SIGKILL" in stderr
    assert len(re.findall(r"│ finished\s+│", stdout)) == 4 and "4 finished" in stdout  # the table
    from PIL import Image

    with Image.open(out / "contact_sheet.png") as sheet:
        assert sheet.size[0] == 4 * (256 + 6) + 6


@pytest.mark.smoke
def test_rerun_runs_nothing_and_a_changed_job_is_refused(local_run, batch_dir, tmp_path, capsys):
    out = local_run[0]
    before = snapshot(out / "jobs")
    assert main(["--quiet", "batch", str(batch_dir / "jobs.toml"), "--out", str(out)]) == 0
    summary = json.loads((out / "batch.json").read_text())
    assert all(j["status"] == "finished" and j["reused"] and j["attempts"] == 0 for j in summary["jobs"])
    assert snapshot(out / "jobs") == before  # not one file of a finished job touched
    capsys.readouterr()

    changed = tmp_path / "jobs.toml"
    changed.write_text((batch_dir / "jobs.toml").read_text().replace("seed = 1\n", "seed = 9\n", 1), encoding="utf-8")
    (tmp_path / "scene.ply").symlink_to(batch_dir / "scene.ply")
    top = snapshot(out)
    assert main(["--quiet", "batch", str(changed), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith("gaussedit batch: error: job 2 'green': its run folder ")
    assert "different job definition" in err and "remove" in err and "rename the job" in err
    assert snapshot(out) == top


def test_ctrl_c_stops_the_worker_with_a_checkpoint_and_the_same_command_continues(batch_dir, alone, tmp_path):
    out = tmp_path / "out"
    run_dir = out / "jobs" / "long"
    proc = _batch_process(batch_dir / "long.toml", out)
    try:
        deadline = time.monotonic() + 300
        while not list((run_dir / "checkpoints").glob("step-*.safetensors")):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no checkpoint after 300 s"
            time.sleep(0.02)
        worker = int((run_dir / "worker.pid").read_text().split()[0])
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
    if (run_dir / "report.json").exists():
        pytest.skip("the job finished before Ctrl-C reached it (a very fast machine)")
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines()[-1].startswith("gaussedit batch: interrupted; run the same command again")
    with pytest.raises(ProcessLookupError):
        os.kill(worker, 0)  # the worker stopped too
    summary = json.loads((out / "batch.json").read_text())
    assert summary["status"] == "interrupted" and summary["jobs"][0]["status"] == "interrupted"
    step = int(max((run_dir / "checkpoints").glob("step-*.safetensors")).name[5:11])

    assert main(["--quiet", "batch", str(batch_dir / "long.toml"), "--out", str(out)]) == 0
    summary = json.loads((out / "batch.json").read_text())
    assert summary["jobs"][0]["resumed_from"] == step
    assert (run_dir / "edited.ply").read_bytes() == alone["long"]
