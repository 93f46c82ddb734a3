"""The real-model export scripts (run on machines with the weights) parse and document themselves here."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPTS = sorted((Path(__file__).resolve().parents[2] / "examples" / "export").glob("export_*.py"))


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_script_help_runs_without_the_heavy_dependencies(script: Path) -> None:
    result = subprocess.run([sys.executable, str(script), "--help"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "--out" in result.stdout


def test_both_scripts_exist() -> None:
    assert {p.name for p in SCRIPTS} == {"export_sd15.py", "export_mvdream.py"}
