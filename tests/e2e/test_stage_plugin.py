"""Acceptance (issue 21): a third-party distribution with a stage of its own, pip-installed into a temporary folder
and found by its entry point, runs between the SDS loop and refinement from a pipeline's ``[stages] order``; a
Ctrl-C inside it stops the run with a checkpoint, and ``gaussedit edit --resume`` ends with the bytes of a run
that went straight through."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gaussedit.testing import pip_install, write_distribution

REPO = Path(__file__).resolve().parents[2]
SMALL = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=1",
    "edit.checkpoint_every=2", "edit.log_every=0", "refine.iterations=2", "refine.views=2",
    'stages.order=["initialize", "optimize", "glow", "refine"]', "stages.params.glow.steps=6",
]  # fmt: skip

GLOW_STAGE = '''
"""A stage that brightens the edited Gaussians' colours a little each step, checkpointing every 2 steps.

For the test only: with GLOW_CTRL_C_AT=k in the environment it sends this process a SIGINT (a Ctrl-C) before
step k, as a user would.
"""
import os
import signal
from dataclasses import dataclass

from gaussedit.protocols import StageState
from gaussedit.registry import ComponentSpec


@dataclass
class GlowConfig:
    steps: int = 4
    amount: float = 0.05


class Glow:
    def __init__(self, config):
        self.config, self.step = config, 0

    def run(self, context):
        ctrl_c_at = int(os.environ.get("GLOW_CTRL_C_AT", "0"))
        while self.step < self.config.steps:
            if self.step + 1 == ctrl_c_at:
                os.kill(os.getpid(), signal.SIGINT)
            if context.should_stop():
                return
            edited = context.edited()
            g = context.generator(self.step)
            edited.sh_dc = edited.sh_dc + self.config.amount * (1 + 0.1 * __import__("torch").rand(
                edited.sh_dc.shape, generator=g, dtype=edited.sh_dc.dtype))
            context.set_edited(edited)
            self.step += 1
            if self.step % 2 == 0 and self.step < self.config.steps:
                context.checkpoint(self.state())

    def state(self):
        return StageState(step=self.step)

    def restore(self, state):
        self.step = state.step

    def report(self):
        return {"steps": self.step}


SPEC = ComponentSpec("stage", "brightens the edit a little each step", GlowConfig, lambda config, context: Glow(config))
'''


def cli(target: Path, *args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    environment = {**os.environ, "PYTHONPATH": str(target), "COLUMNS": "400", **(env or {})}
    code = f"import sys; from gaussedit.cli.main import main; sys.exit(main({list(args)!r}))"
    return subprocess.run([sys.executable, "-c", code], env=environment, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("dists")
    glow = write_distribution(root / "glow-dist", "glow-gaussedit-stage",
                              {"glow_gaussedit_stage/__init__.py": "", "glow_gaussedit_stage/stage.py": GLOW_STAGE},
                              {"gaussedit.stages": {"glow": "glow_gaussedit_stage.stage:SPEC"}}, version="2.0.0")  # fmt: skip
    return pip_install(root / "site", glow)


@pytest.mark.slow
def test_a_stage_plugin_stopped_by_ctrl_c_resumes_to_the_same_bytes(site, tmp_path, demo_scene, demo_scene_file):
    def edit(out: Path, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
        sets = [a for item in SMALL for a in ("--set", item)]
        return cli(site, "edit", str(demo_scene_file), "--config", "mock", "--roi", demo_scene.roi_spec,
                   "--prompt", "a red sphere", "--iterations", "4", "--out", str(out), *sets, env=env)  # fmt: skip

    straight = edit(tmp_path / "straight")
    assert straight.returncode == 0, straight.stderr
    report = json.loads((tmp_path / "straight" / "report.json").read_text())
    assert report["stages"]["order"] == ["initialize", "optimize", "glow", "refine"]
    assert report["stages"]["glow"] == {"steps": 6} and report["refine"]["iterations"] == 2

    run = tmp_path / "stopped"
    stopped = edit(run, env={"GLOW_CTRL_C_AT": "4"})  # after 3 of the stage's 6 steps (its checkpoint at 2)
    assert stopped.returncode == 130, stopped.stderr
    assert "Traceback" not in stopped.stderr and "continue with: gaussedit edit --resume" in stopped.stderr
    assert not (run / "edited.ply").exists()
    assert (run / "checkpoints" / "step-000007.safetensors").is_file()  # 4 SDS iterations + 3 stage steps

    resumed = cli(site, "edit", "--resume", str(run))
    assert resumed.returncode == 0, resumed.stderr
    assert (run / "edited.ply").read_bytes() == (tmp_path / "straight" / "edited.ply").read_bytes()
    assert json.loads((run / "report.json").read_text())["stages"]["glow"] == {"steps": 6}
