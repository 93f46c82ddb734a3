"""Acceptance: plugins as real distributions (pip-installed into a temporary folder, found by entry points).

* The example plugin's hook runs in ``gaussedit demo`` and its log line shows on stderr.
* A hook that raises mid-run stops it with one line naming the hook and its distribution, exit code 1, a report
  with status "failed", and a checkpoint that resumes once the hook is switched off with ``--set hooks.*``.
"""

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
    "edit.checkpoint_every=1", "edit.keep_checkpoints=10", "edit.log_every=0",
]  # fmt: skip

BOOM_HOOKS = '''
"""Raises from gaussedit_iteration_end once the step reaches [hooks.boom-hook] at (0: never)."""
from dataclasses import dataclass
from gaussedit.registry import hookimpl

@dataclass
class BoomConfig:
    at: int = 0

CONFIG = BoomConfig
_at = [0]

@hookimpl
def gaussedit_configure(config):
    _at[0] = config.at

@hookimpl
def gaussedit_iteration_end(step):
    if _at[0] and step >= _at[0]:
        raise ValueError(f"boom at {step}")
'''


def cli(target: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(target), "COLUMNS": "400"}
    code = f"import sys; from gaussedit.cli.main import main; sys.exit(main({list(args)!r}))"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("dists")
    boom = write_distribution(
        root / "boom-dist", "boom-gaussedit-plugin",
        {"boom_gaussedit_plugin/__init__.py": "", "boom_gaussedit_plugin/hooks.py": BOOM_HOOKS},
        {"gaussedit.hooks": {"boom-hook": "boom_gaussedit_plugin.hooks"}}, version="1.0.0",
    )  # fmt: skip
    target = root / "site"
    pip_install(target, REPO / "examples" / "gaussedit-example-plugin", boom)
    return target


@pytest.mark.slow
def test_example_hook_logs_in_the_demo(site, tmp_path):
    out = tmp_path / "demo"
    result = cli(site, "demo", "--iterations", "20", "--out", str(out))
    assert result.returncode == 0, result.stderr
    assert "example-loss-logger: step 1 " in result.stderr  # the plugin's logger, shown like gaussedit's
    assert "example-loss-logger: step 20 " not in result.stderr  # every = 50 by default
    saved = json.loads((out / "example-losses.json").read_text())
    assert len(saved["losses"]) == 20 and all(isinstance(v, float) for v in saved["losses"])


@pytest.mark.slow
def test_a_raising_hook_stops_the_run_with_one_line_and_resumes(site, tmp_path, demo_scene, demo_scene_file):
    run = tmp_path / "run"
    sets = [a for item in [*SMALL, "hooks.boom-hook.at=3", "hooks.example-loss-logger.every=2"]
            for a in ("--set", item)]  # fmt: skip
    result = cli(site, "edit", str(demo_scene_file), "--config", "mock", "--roi", demo_scene.roi_spec,
                 "--prompt", "a red sphere", "--iterations", "6", "--out", str(run), *sets)  # fmt: skip
    assert result.returncode == 1, result.stderr
    assert "Traceback" not in result.stderr
    errors = [line for line in result.stderr.splitlines() if line.startswith("gaussedit edit:")]
    checkpoint = run / "checkpoints" / "step-000003.safetensors"
    assert errors == [
        "gaussedit edit: hook 'boom-hook' (boom-gaussedit-plugin 1.0.0) raised ValueError: boom at 3; the run stopped "
        f"after 3 iterations, checkpoint {checkpoint} (resume with gaussedit edit --resume {run})"
    ]
    assert "example-loss-logger: step 2 " in result.stderr  # [hooks.example-loss-logger] every = 2
    report = json.loads((run / "report.json").read_text())
    assert report["status"] == "failed" and report["error"]["type"] == "ValueError"
    assert report["error"]["plugin"]["name"] == "boom-hook" and report["error"]["step"] == 3
    assert checkpoint.is_file() and not (run / "edited.ply").exists()

    again = cli(site, "edit", "--resume", str(run), "--set", "hooks.boom-hook.enabled=false")
    assert again.returncode == 0, again.stderr
    report = json.loads((run / "report.json").read_text())
    assert report["status"] == "finished" and report["iterations"]["resumed_from"] == 3
    assert (run / "edited.ply").is_file()


def test_resume_refuses_other_overrides(site, tmp_path):
    result = cli(site, "edit", "--resume", str(tmp_path), "--set", "edit.lr.means=0.1")
    assert result.returncode == 2 and "drop --set" in result.stderr


def test_a_hook_raising_before_any_output_leaves_no_empty_folder(tmp_path, monkeypatch, demo_scene):
    from importlib.metadata import EntryPoint, entry_points

    from gaussedit.edit import load_edit_config, run_edit
    from gaussedit.registry import Registry
    from gaussedit.registry.failures import PluginFailure

    (tmp_path / "start_boom.py").write_text(
        "from gaussedit.registry import hookimpl\n\n@hookimpl\ndef gaussedit_edit_start():\n    raise KeyError('x')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    from gaussedit.registry import KINDS

    installed = [ep for group in KINDS.values() for ep in entry_points(group=group)]
    reg = Registry([*installed, EntryPoint("start-boom", "start_boom", "gaussedit.hooks")])
    cfg = load_edit_config("mock", SMALL, roi=demo_scene.roi_spec, prompt="a red sphere", iterations=2)
    out = tmp_path / "out"
    with pytest.raises(PluginFailure, match=r"^hook 'start-boom' \(unknown distribution\) raised KeyError: 'x'; "
                                            r"the run stopped after 0 iterations, no checkpoint was written"):
        run_edit(demo_scene.gaussians, cfg, registry=reg, out_dir=out)
    assert not out.exists()


MID_BOOM = '''
"""A guidance that works for two iterations, then raises (to test the failure policy mid-loop)."""
from dataclasses import dataclass
import torch
from gaussedit.registry import ComponentSpec

@dataclass
class MidBoomConfig:
    at: int = 2

class MidBoom:
    multiview = False

    def __init__(self, at):
        self.at = at

    def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
        if context["iteration"] >= self.at:
            raise RuntimeError(f"mid-run failure at iteration {context['iteration']}")
        return {"loss_mean": (images - 0.5).pow(2).mean()}

SPEC = ComponentSpec(kind="guidance", description="raises mid-run", config=MidBoomConfig,
                     build=lambda config, context: MidBoom(config.at))
'''


def test_a_component_raising_mid_loop_names_itself_and_resumes(tmp_path, monkeypatch, demo_scene):
    from importlib.metadata import EntryPoint, entry_points

    from gaussedit.edit import load_edit_config, run_edit
    from gaussedit.registry import KINDS, Registry
    from gaussedit.registry.failures import PluginFailure

    (tmp_path / "mid_boom.py").write_text(MID_BOOM)
    monkeypatch.syspath_prepend(str(tmp_path))
    installed = [ep for group in KINDS.values() for ep in entry_points(group=group)]
    reg = Registry([*installed, EntryPoint("mid-boom", "mid_boom:SPEC", "gaussedit.guidance")])
    cfg = load_edit_config("mock", [*SMALL, "guidance={name = 'mid-boom', at = 2}"], roi=demo_scene.roi_spec,
                           prompt="a red sphere", iterations=4)  # fmt: skip
    out = tmp_path / "out"
    with pytest.raises(PluginFailure) as exc:
        run_edit(demo_scene.gaussians, cfg, registry=reg, out_dir=out)
    message = str(exc.value)
    assert "\n" not in message
    assert message.startswith("guidance 'mid-boom' (unknown distribution) raised RuntimeError: mid-run failure")
    assert "the run stopped after 2 iterations" in message
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and report["error"]["step"] == 2
    assert (out / "checkpoints" / "step-000002.safetensors").is_file()
    # the plugin is fixed (its code, not the pipeline): the run resumes from its checkpoint and finishes
    import sys

    (tmp_path / "mid_boom.py").write_text(MID_BOOM.replace("if context[\"iteration\"] >= self.at:", "if False:"))
    sys.modules.pop("mid_boom", None)
    reg = Registry([*installed, EntryPoint("mid-boom", "mid_boom:SPEC", "gaussedit.guidance")])
    result = run_edit(demo_scene.gaussians, cfg, registry=reg, resume=out)
    assert result.report["status"] == "finished" and result.report["iterations"]["resumed_from"] == 2


def test_a_hook_raising_at_edit_end_keeps_the_finished_outputs(tmp_path, monkeypatch, demo_scene):
    """docs/hooks.md: the outputs of the finished edit stay; the run counts as failed (report rewritten)."""
    from importlib.metadata import EntryPoint, entry_points

    from gaussedit.edit import load_edit_config, run_edit
    from gaussedit.registry import KINDS, Registry
    from gaussedit.registry.failures import PluginFailure

    (tmp_path / "end_boom.py").write_text(
        "from gaussedit.registry import hookimpl\n\n@hookimpl\ndef gaussedit_edit_end(report):\n"
        "    raise RuntimeError('late')\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    installed = [ep for group in KINDS.values() for ep in entry_points(group=group)]
    reg = Registry([*installed, EntryPoint("end-boom", "end_boom", "gaussedit.hooks")])
    cfg = load_edit_config("mock", SMALL, roi=demo_scene.roi_spec, prompt="a red sphere", iterations=2)
    out = tmp_path / "out"
    with pytest.raises(PluginFailure, match=r"^hook 'end-boom' \(unknown distribution\) raised RuntimeError: late"):
        run_edit(demo_scene.gaussians, cfg, registry=reg, out_dir=out)
    assert (out / "edited.ply").stat().st_size > 0 and (out / "after.png").is_file()
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and report["error"]["plugin"]["name"] == "end-boom"
    assert report["iterations"]["total"] == 2 and len(report["loss_curve"]["loss"]) == 2
