"""The example plugin's own tests (examples/gaussedit-example-plugin/tests) pass with the plugin pip-installed, as
a plugin author runs them: the conformance checks of its model, guidance and stage, an edit with its guidance,
and its hook's logging and per-run settings."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from gaussedit.testing import pip_install

pytestmark = pytest.mark.slow

PLUGIN = Path(__file__).resolve().parents[2] / "examples" / "gaussedit-example-plugin"


def test_the_example_plugins_suite_passes_installed(tmp_path) -> None:
    site = pip_install(tmp_path / "site", PLUGIN)
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(PLUGIN / "tests")], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=900)  # fmt: skip
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert re.search(r"\b5 passed\b", done.stdout), done.stdout[-2000:]
