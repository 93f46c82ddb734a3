"""Fixtures of the web editor's tests: a session on the demo scene with tiny mock runs."""

from __future__ import annotations

import pytest
from ui_helpers import TINY


@pytest.fixture
def session(tmp_path, monkeypatch):
    """A session on the built-in demo scene with the workspace in ``tmp_path/ws`` and tiny runs (one torch thread
    per run: the suite runs two workers on two cores, see tests/conftest.py)."""
    from gaussedit.ui.state import UiConfig, UiSession

    monkeypatch.setenv("OMP_NUM_THREADS", "1")  # inherited by the runs' subprocesses
    s = UiSession.open(UiConfig(workspace=tmp_path / "ws", overrides=TINY, seed=3))
    yield s
    s.close(timeout=30)
