"""Acceptance: a ``gaussedit edit`` killed with SIGKILL resumes to the same bytes as a run that was never killed.

The kills are deterministic, not timed: a tiny hook distribution (``kill-switch``, pip-installed into a temporary
folder that only the subprocesses see on PYTHONPATH) SIGKILLs its own process

* right after iteration ``at_step`` (``--set hooks.kill-switch.at_step=K``, a ``gaussedit_iteration_end`` hook), or
* half-way through the atomic write of one file (``--set hooks.kill-switch.in_write=NAME``): its
  ``gaussedit_configure`` wraps :func:`gaussedit.io.atomic.atomic_write` so that the write of ``NAME`` puts the
  first half of its bytes into the temporary file and then kills the process, as a crash mid-write would.

The moments are drawn from a seeded generator. After each kill the stale ``.NAME.*.tmp`` file is checked, the run
is resumed (``--resume DIR --set hooks.kill-switch.enabled=false``, as a subprocess), and ``edited.ply``, the
previews, the report's deterministic fields and the checkpoints' tensors must equal an uninterrupted run's.
Also: a damaged newest checkpoint falls back to the previous one with one warning line, and ``--resume FILE`` on a
damaged file is a one-line error (exit 2).
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from gaussedit.cli.main import main
from gaussedit.run.folder import list_checkpoints
from gaussedit.testing import pip_install, write_distribution

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX signals")]

TINY = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
]  # fmt: skip
ITERATIONS, EVERY = 12, 4  # checkpoints at 4, 8 and 12 (the end); keep_checkpoints = 2
SETTINGS = [*TINY, f"edit.checkpoint_every={EVERY}", "edit.keep_checkpoints=2", "edit.log_every=0"]

_rng = random.Random(20240612)
KILL_STEP = _rng.randrange(2 * EVERY + 1, ITERATIONS)  # after the second checkpoint, before the last one
KILL_CHECKPOINT = f"step-{EVERY * _rng.randint(2, ITERATIONS // EVERY):06d}.safetensors"  # not the first one
MOMENTS = {
    f"after-iteration-{KILL_STEP}": f"hooks.kill-switch.at_step={KILL_STEP}",
    f"writing-{KILL_CHECKPOINT}": f"hooks.kill-switch.in_write={KILL_CHECKPOINT!r}",
    "writing-edited.ply": "hooks.kill-switch.in_write='edited.ply'",
}

KILL_SWITCH = '''
"""Test-only hook plugin: SIGKILLs its own process at a chosen, deterministic moment of an edit."""
import contextlib
import io
import os
import signal
import sys
from dataclasses import dataclass
from pathlib import Path

from gaussedit.registry import hookimpl


@dataclass
class KillConfig:
    at_step: int = 0  # SIGKILL right after this iteration (0: never)
    in_write: str = ""  # SIGKILL half-way through the atomic write of the file of this name ("": never)


CONFIG = KillConfig
_at_step = [0]


def _die():
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)


def _kill_while_writing(name):
    """Wrap atomic_write (in every gaussedit module that imported it) so that writing ``name`` stops half-way."""
    import gaussedit.io.atomic as atomic

    original = atomic.atomic_write

    @contextlib.contextmanager
    def atomic_write(path):
        with original(path) as f:
            if Path(path).name != name:
                yield f
                return
            buffer = io.BytesIO()
            yield buffer
            data = buffer.getvalue()
            f.write(data[: len(data) // 2])
            f.flush()
            os.fsync(f.fileno())
            _die()

    for module in list(sys.modules.values()):
        if getattr(module, "__name__", "").startswith("gaussedit") and getattr(module, "atomic_write", None) is original:
            module.atomic_write = atomic_write


@hookimpl
def gaussedit_configure(config):
    _at_step[0] = config.at_step
    if config.in_write:
        _kill_while_writing(config.in_write)


@hookimpl
def gaussedit_iteration_end(step):
    if step == _at_step[0]:
        _die()
'''


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    """Environment of the subprocesses: the kill-switch distribution on PYTHONPATH, one thread, wide log lines."""
    root = tmp_path_factory.mktemp("kill-switch")
    project = write_distribution(
        root / "project", "gaussedit-kill-switch",
        {"gaussedit_kill_switch/__init__.py": KILL_SWITCH}, {"gaussedit.hooks": {"kill-switch": "gaussedit_kill_switch"}},
    )  # fmt: skip
    site = pip_install(root / "site", project)
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH", "")) if p)
    return {**os.environ, "PYTHONPATH": path, "COLUMNS": "1000", "OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1"}


def gaussedit(env: dict, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gaussedit", *args], env=env, capture_output=True, text=True,
                          timeout=300, check=False)  # fmt: skip


def edit(env: dict, scene: Path, roi: str, out: Path, *sets: str) -> subprocess.CompletedProcess:
    flags = [arg for item in (*SETTINGS, *sets) for arg in ("--set", item)]
    return gaussedit(env, "edit", str(scene), "--config", "mock", "--roi", roi, "--prompt", "a red sphere",
                     "--seed", "7", "--iterations", str(ITERATIONS), "--out", str(out), *flags)  # fmt: skip


def resume(env: dict, run: Path, *extra: str) -> subprocess.CompletedProcess:
    return gaussedit(env, *extra, "edit", "--resume", str(run), "--set", "hooks.kill-switch.enabled=false")


@pytest.fixture(scope="module")
def straight(env, demo_scene, demo_scene_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("straight") / "run"
    done = edit(env, demo_scene_file, demo_scene.roi_spec, out)
    assert done.returncode == 0, done.stderr
    return out


def _copy(run: Path, tmp_path: Path) -> Path:
    return Path(shutil.copytree(run, tmp_path / run.name))


def _temporaries(run: Path) -> list[str]:
    return sorted(str(p.relative_to(run)) for p in run.rglob("*.tmp"))


def _steps(run: Path) -> list[int]:
    return [int(p.name[5:11]) for p in list_checkpoints(run)]


def _report(run: Path) -> dict:
    report = json.loads((run / "report.json").read_text())
    for key in ("timings_s", "iterations_per_second", "memory"):  # the machine's, not the run's
        report.pop(key)
    report["iterations"].pop("resumed_from")
    report["config"].pop("hooks")  # the kill switch's settings: hooks observe a run, they do not change it
    return report


def _checkpoint(path: Path) -> tuple[dict, dict]:
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as f:
        tensors = {key: f.get_tensor(key) for key in f.keys()}
        state = json.loads(f.metadata()["state"])
    state["config"].pop("hooks")
    return tensors, state


def assert_same_as_straight(run: Path, straight: Path) -> None:
    for name in ("edited.ply", "before.png", "after.png"):
        assert (run / name).read_bytes() == (straight / name).read_bytes(), name
    assert _report(run) == _report(straight)
    assert [p.name for p in list_checkpoints(run)] == [p.name for p in list_checkpoints(straight)]
    for mine, theirs in zip(list_checkpoints(run), list_checkpoints(straight)):
        (ta, sa), (tb, sb) = _checkpoint(mine), _checkpoint(theirs)
        assert sorted(ta) == sorted(tb) and sa == sb, mine.name
        for key in ta:
            assert ta[key].dtype == tb[key].dtype and ta[key].tobytes() == tb[key].tobytes(), (mine.name, key)
    assert _temporaries(run) == []


@pytest.mark.parametrize("moment", list(MOMENTS))
def test_sigkill_then_resume_matches_an_uninterrupted_run(moment, env, straight, demo_scene, demo_scene_file, tmp_path):
    run = tmp_path / "run"
    done = edit(env, demo_scene_file, demo_scene.roi_spec, run, MOMENTS[moment])
    assert done.returncode == -signal.SIGKILL, (done.returncode, done.stderr)
    assert not (run / "edited.ply").exists()
    if moment.startswith("after-iteration"):
        assert _steps(run) == [EVERY, 2 * EVERY] and _temporaries(run) == []
        stale = []
    elif moment == "writing-edited.ply":  # the final checkpoint is written before the outputs
        assert _steps(run) == [2 * EVERY, ITERATIONS]
        stale = _temporaries(run)
        assert len(stale) == 1 and stale[0].startswith(".edited.ply.") and (run / stale[0]).stat().st_size > 0
    else:
        killed_step = int(KILL_CHECKPOINT[5:11])
        assert _steps(run) == [s for s in (EVERY, 2 * EVERY) if s < killed_step][-2:]
        stale = _temporaries(run)
        assert len(stale) == 1 and stale[0].startswith(f"checkpoints/.{KILL_CHECKPOINT}.")
        assert (run / stale[0]).stat().st_size > 0

    done = resume(env, run)
    assert done.returncode == 0, done.stderr
    if stale:
        assert f"removed 1 stale temporary file of interrupted writes from {run}: {stale[0]}" in done.stderr
    else:
        assert "stale temporary" not in done.stderr
    assert_same_as_straight(run, straight)


def test_damaged_newest_checkpoint_falls_back_to_the_previous_one(env, straight, tmp_path):
    run = _copy(straight, tmp_path)
    for name in ("edited.ply", "before.png", "after.png", "report.json"):
        (run / name).unlink()
    newest = list_checkpoints(run)[-1]
    assert newest.name == f"step-{ITERATIONS:06d}.safetensors"
    truncated = newest.read_bytes()[: newest.stat().st_size // 3]
    newest.write_bytes(truncated)

    done = resume(env, run, "--quiet")
    assert done.returncode == 0, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("WARNING") and str(newest) in lines[0] and "not a readable checkpoint" in lines[0]
    assert f"resuming from step-{ITERATIONS - EVERY:06d}.safetensors" in lines[0]
    damaged = newest.with_name(newest.name + ".damaged")  # kept for inspection, out of the rotation's way
    assert damaged.read_bytes() == truncated
    assert_same_as_straight(run, straight)


def test_resume_of_a_damaged_file_is_one_line_and_no_fallback(straight, tmp_path, capsys):
    run = _copy(straight, tmp_path)
    (run / "edited.ply").unlink()
    older, newest = list_checkpoints(run)
    raw = bytearray(newest.read_bytes())
    raw[10] ^= 0x20  # a flipped bit in the safetensors header
    newest.write_bytes(bytes(raw))
    before = sorted(p.name for p in (run / "checkpoints").iterdir())

    code = main(["--quiet", "edit", "--resume", str(newest)])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert lines[0].startswith(f"gaussedit edit: error: {newest}: ") and "resume from another checkpoint" in lines[0]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before  # not renamed, nothing written
    assert newest.read_bytes() == bytes(raw) and not (run / "edited.ply").exists()

    older.write_bytes(b"not a checkpoint at all")  # every checkpoint of the folder damaged: one line, exit 2
    code = main(["--quiet", "edit", "--resume", str(run)])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2 and len(lines) == 1, err
    assert "none of the 2 checkpoint(s)" in lines[0] and older.name in lines[0] and newest.name in lines[0]
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == before


def test_force_into_a_run_folder_removes_only_stale_temporaries(demo_scene, demo_scene_file, tmp_path, caplog):
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    stale = [run / ".edited.ply.a1b2c3d4.tmp", run / ".report.json.zz_9y8x7.tmp",
             run / "checkpoints" / ".step-000140.safetensors.k3j_9x2a.tmp"]  # fmt: skip
    kept = [run / "notes.txt", run / ".notes.txt.a1b2c3d4.tmp", run / ".edited.ply.tmp", run / "edited.ply.a1b2c3d4.tmp",
            run / "checkpoints" / ".edited.ply.a1b2c3d4.tmp"]  # fmt: skip
    for path in stale + kept:
        path.write_bytes(b"x")
    flags = [arg for item in SETTINGS for arg in ("--set", item)]
    code = main(["--quiet", "edit", str(demo_scene_file), "--config", "mock", "--roi", demo_scene.roi_spec,
                 "--prompt", "a red sphere", "--iterations", "2", "--out", str(run), "--force", *flags])  # fmt: skip
    assert code == 0
    assert not any(p.exists() for p in stale) and all(p.exists() for p in kept)
    assert (run / "edited.ply").is_file()
