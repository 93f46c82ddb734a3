"""docs/plugins.md's "From zero" walkthrough, run as written: its files written, the folder installed, its
commands run, and what it says they print and write checked.

A fenced block whose info string has ``file=PATH`` is that file (``PATH`` relative to the folder the reader
starts in). The ```bash walkthrough block is the commands, run one by one from that folder: ``cd DIR`` changes
folder; ``pip install -e .`` installs the current folder, here with ``pip install --target`` into a folder put on
``PYTHONPATH`` (so the suite's environment is left as it was; gaussedit finds the plugin by its entry points
either way); ``pytest`` and ``gaussedit`` are the environment's own scripts. Each must exit 0.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from gaussedit.testing import pip_install
from markdown_blocks import fenced_blocks

ROOT = Path(__file__).resolve().parents[2]
PLUGINS_MD = ROOT / "docs" / "plugins.md"

pytestmark = pytest.mark.slow


def walkthrough(path: Path) -> tuple[dict[str, str], list[str]]:
    """The walkthrough's files (relative path -> text) and its commands."""
    files, commands = {}, []
    for line, lang, words, text in fenced_blocks(path):
        for word in words:
            if word.startswith("file="):
                assert word[5:] not in files, f"{path.name}:{line}: {word[5:]} written twice"
                files[word[5:]] = text
        if lang == "bash" and "walkthrough" in words:
            commands += [c for c in text.splitlines() if c.strip() and not c.lstrip().startswith("#")]
    return files, commands


def run_walkthrough(root: Path, commands: list[str]) -> dict[str, str]:
    """Run ``commands`` from ``root``; returns each command's stdout + stderr by its text."""
    target, cwd, outputs = root / ".site", root, {}
    scripts = Path(sys.executable).parent
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST_")}  # not the outer run's options
    env["PYTHONPATH"] = os.pathsep.join([str(target), *filter(None, [os.environ.get("PYTHONPATH")])])
    for command in commands:
        words = shlex.split(command)
        if words[0] == "cd":
            cwd = (cwd / words[1]).resolve()
            continue
        if words[:2] == ["pip", "install"]:
            assert words[2:] == ["-e", "."], f"the walkthrough installs its folder: {command}"
            pip_install(target, cwd)
            continue
        assert words[0] in ("gaussedit", "pytest"), f"unexpected command in the walkthrough: {command}"
        result = subprocess.run([str(scripts / words[0]), *words[1:]], cwd=cwd, env=env, capture_output=True,
                                text=True, timeout=600)  # fmt: skip
        assert result.returncode == 0, f"{command!r} exited {result.returncode}:\n{result.stdout}\n{result.stderr}"
        outputs[command] = result.stdout + result.stderr
    return outputs


@pytest.fixture(scope="module")
def walked(tmp_path_factory) -> tuple[Path, dict[str, str]]:
    """The walkthrough's folder after its commands ran, and each command's output."""
    root = tmp_path_factory.mktemp("walkthrough")
    files, commands = walkthrough(PLUGINS_MD)
    assert {"gaussedit-hue/pyproject.toml", "gaussedit-hue/tests/test_hue.py", "gaussedit-hue/hue.toml"} <= set(files)
    for relative, text in files.items():
        (root / relative).parent.mkdir(parents=True, exist_ok=True)
        (root / relative).write_text(text, encoding="utf-8")
    return root, run_walkthrough(root, commands)


def test_the_from_zero_walkthrough_works_as_written(walked) -> None:
    root, outputs = walked
    listing = next(text for command, text in outputs.items() if command.startswith("gaussedit plugins"))
    rows = [line.split() for line in listing.splitlines()]
    for kind, name in (("guidance", "hue"), ("hooks", "hue-tracker")):
        row = next(r for r in rows if name in r and kind in r)
        assert "ok" in row and "gaussedit-hue" in " ".join(row), row
    tests = next(text for command, text in outputs.items() if command.startswith("pytest"))
    assert re.search(r"\b2 passed\b", tests), tests

    run = root / "gaussedit-hue" / "hue-run"
    report = json.loads((run / "report.json").read_text())
    assert report["status"] == "finished" and (run / "edited.ply").is_file()
    terms = report["loss_curve"]["terms"]
    assert len(terms) == 60 and all({"loss_hue", "hue.hue_error", "weight.hue"} <= set(t) for t in terms)
    recorded = json.loads((run / "hue.json").read_text())["hue_error"]
    assert recorded == [t["hue.hue_error"] for t in terms]  # the hook saw every step
    assert recorded[-1] < recorded[0]  # the edit moved towards the term's colour
    edit_log = next(text for command, text in outputs.items() if command.startswith("gaussedit edit"))
    assert "step 10: hue error" in edit_log and "step 60: hue error" in edit_log


def test_a_typo_in_the_walkthroughs_pipeline_is_one_line(walked) -> None:
    root, outputs = walked
    folder = root / "gaussedit-hue"
    edit = next(command for command in outputs if command.startswith("gaussedit edit"))
    typo = folder / "typo.toml"
    typo.write_text((folder / "hue.toml").read_text().replace("color = [1.0", "colour = [1.0"), encoding="utf-8")
    words = [w if w != "hue.toml" else "typo.toml" for w in shlex.split(edit)]
    words[words.index("--out") + 1] = "typo-run"
    env = {**os.environ, "PYTHONPATH": str(root / ".site")}
    result = subprocess.run([str(Path(sys.executable).parent / "gaussedit"), *words[1:]], cwd=folder, env=env,
                            capture_output=True, text=True, timeout=300)  # fmt: skip
    assert result.returncode == 2 and result.stdout == "", result
    assert len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "guidance.terms.1.colour: unknown key; did you mean 'color'" in result.stderr
    assert not (folder / "typo-run").exists()
