"""Copies of the sources for the scripts that run them side by side (``mutants.py``, ``same_bytes.py``): the
working tree as it is now, or a git revision, and the ``PYTHONPATH`` that imports a copy instead of the editable
install (the installed entry points name the same modules)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PLUGIN_DIRS = ("plugins/gaussedit-cpu", "plugins/gaussedit-gsplat", "plugins/gaussedit-onnx")


def copy_working_tree(dst: Path) -> None:
    """The working tree as it is now (tracked files and untracked, non-ignored ones) into ``dst``, mtimes kept."""
    listed = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                            capture_output=True, check=True).stdout.decode().split("\0")  # fmt: skip
    for rel in filter(None, listed):
        src = REPO / rel
        if src.is_file():  # deleted in the working tree: not copied
            target = dst / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


def check_revision(revision: str, script: str) -> None:
    """Exit with one stderr line and status 2 unless git knows ``revision`` as a commit."""
    known = subprocess.run(["git", "rev-parse", "--verify", "--quiet", f"{revision}^{{commit}}"], cwd=REPO,
                           capture_output=True, check=False)  # fmt: skip
    if known.returncode != 0:
        print(f"{script}: error: no git commit {revision!r} in {REPO}; pass a commit, tag or branch (e.g. HEAD~1)",
              file=sys.stderr)  # fmt: skip
        raise SystemExit(2)


def copy_revision(revision: str, dst: Path) -> None:
    """The files of git ``revision`` (checked with :func:`check_revision`) into ``dst``."""
    archive = subprocess.run(["git", "archive", revision], cwd=REPO, capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dst)], input=archive, check=True)


def python_path(tree: Path) -> str:
    """``PYTHONPATH`` that imports ``gaussedit`` and the first-party plugins from ``tree``."""
    return os.pathsep.join([str(tree), *(str(tree / d) for d in PLUGIN_DIRS)])
