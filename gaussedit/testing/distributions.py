"""Real distributions for tests: write a tiny plugin project and pip-install projects into a folder.

Entry points are only real once a distribution is installed, so the tests that matter (discovery, broken plugins,
hooks that raise) install one. These two helpers are what they share; plugin authors can use them to test their
own distribution before a release::

    project = write_distribution(tmp_path / "src", "my-plugin", {"my_plugin/__init__.py": CODE},
                                 {"gaussedit.models": {"my-model": "my_plugin:SPEC"}})
    pip_install(tmp_path / "site", project)   # then PYTHONPATH=tmp_path/site, or sys.path.insert
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Mapping


def write_distribution(
    folder: str | Path,
    name: str,
    files: Mapping[str, str],
    entry_points: Mapping[str, Mapping[str, str]],
    *,
    version: str = "0.0.1",
) -> Path:
    """A setuptools project in ``folder``: ``files`` (relative path -> text) and ``entry_points`` (group -> name ->
    "module:attribute"); its packages are the top-level folders of ``files``. Returns the folder."""
    folder = Path(folder)
    for relative, text in files.items():
        path = folder / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text), encoding="utf-8")
    packages = sorted({Path(r).parts[0] for r in files if len(Path(r).parts) > 1})
    groups = "".join(
        f'[project.entry-points."{group}"]\n' + "".join(f'{key} = "{value}"\n' for key, value in eps.items())
        for group, eps in entry_points.items()
    )
    (folder / "pyproject.toml").write_text(
        '[build-system]\nrequires = ["setuptools>=68"]\nbuild-backend = "setuptools.build_meta"\n'
        f'[project]\nname = "{name}"\nversion = "{version}"\n{groups}'
        f"[tool.setuptools]\npackages = {packages!r}\n".replace("'", '"'),
        encoding="utf-8",
    )
    return folder


def pip_install(target: str | Path, *projects: str | Path) -> Path:
    """``pip install --target TARGET --no-deps --no-build-isolation PROJECT...`` (offline, quiet); returns TARGET."""
    cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
           "--disable-pip-version-check", "--target", str(target), *map(str, projects)]  # fmt: skip
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    return Path(target)
