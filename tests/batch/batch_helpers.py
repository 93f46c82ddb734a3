"""Helpers of the batch tests: tiny mock jobs, a worker killer, folder snapshots."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

TINY = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
    "edit.checkpoint_every=4", "edit.log_every=0",
]  # fmt: skip
LONG_ITERATIONS = 40  # the job that gets killed: checkpoints every 4 iterations leave time to kill it mid-run


def jobs_toml(scene: Path, roi: str, *, only: str | None = None) -> str:
    """Four tiny mock jobs: two [[job]] entries (one long) and a two-point sweep."""
    sets = ", ".join(f'"{item}"' for item in TINY)
    text = f"""
[defaults]
pipeline = "mock"
scene = "{scene.name}"
roi = "{roi}"
iterations = 8
set = [{sets}]

[[job]]
name = "long"
prompt = "a red sphere"
seed = 3
iterations = {LONG_ITERATIONS}

[[job]]
name = "green"
prompt = "a green sphere"
seed = 1
"""
    if only == "long":
        return text.split("[[job]]\nname = \"green\"")[0]
    return text + """
[[sweep]]
name = "lr"
prompt = "a yellow sphere"
[sweep.grid]
seed = [1, 2]
"edit.lr.means" = [0.002]
"""


NAMES = ("long", "green", "lr-seed=1-means=0.002", "lr-seed=2-means=0.002")


class Killer(threading.Thread):
    """SIGKILLs the process running a job (its ``worker.pid``) once the job has written a checkpoint."""

    def __init__(self, run_dir: Path, timeout: float = 300.0) -> None:
        super().__init__(daemon=True)
        self.run_dir, self.timeout = run_dir, timeout
        self.killed: int | None = None
        self.step: int | None = None
        self.error: str | None = None

    def run(self) -> None:
        deadline = time.monotonic() + self.timeout
        while time.monotonic() < deadline:
            found = sorted((self.run_dir / "checkpoints").glob("step-*.safetensors"))
            if found and (self.run_dir / "worker.pid").is_file() and not (self.run_dir / "report.json").exists():
                pid = int((self.run_dir / "worker.pid").read_text().split()[0])
                self.step = int(found[-1].name[5:11])
                os.kill(pid, signal.SIGKILL)
                self.killed = pid
                return
            if (self.run_dir / "report.json").exists():
                self.error = "the job finished before it could be killed"
                return
            time.sleep(0.01)
        self.error = f"no checkpoint in {self.run_dir} after {self.timeout} s"


def snapshot(folder: Path) -> dict[str, tuple[int, int]]:
    """Every file under ``folder`` with its size and modification time."""
    return {str(p.relative_to(folder)): (p.stat().st_size, p.stat().st_mtime_ns) for p in sorted(folder.rglob("*"))}
