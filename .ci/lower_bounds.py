"""Print a pip constraints file that holds every runtime dependency of gaussedit and its first-party plugins (and the
named extras) in the release series of its declared lower bound: ``numpy>=1.24`` becomes ``numpy==1.24.*`` (the
series' newest bugfix release, the one with wheels for this Python). .ci/run's lowest lane installs with it, so each
lower bound in a pyproject.toml is one that is tested. Usage: python .ci/lower_bounds.py [EXTRA ...]
"""

from __future__ import annotations

import sys
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.version import Version

ROOT = Path(__file__).resolve().parents[1]
PROJECTS = [ROOT, *(ROOT / "plugins" / name for name in ("gaussedit-cpu", "gaussedit-onnx", "gaussedit-gsplat"))]
OWN = {"gaussedit", "gaussedit-cpu", "gaussedit-onnx", "gaussedit-gsplat"}


def lower_bounds(extras: list[str]) -> dict[str, str]:
    """``{name: version}`` of every ``>=`` (or ``==``) bound; a name bounded twice keeps its highest bound."""
    bounds: dict[str, str] = {}
    for project in PROJECTS:
        table = tomllib.loads((project / "pyproject.toml").read_text())["project"]
        listed = list(table.get("dependencies", []))
        for extra in extras:
            listed += table.get("optional-dependencies", {}).get(extra, [])
        for line in listed:
            requirement = Requirement(line)
            name = requirement.name.lower().replace("_", "-")
            if name in OWN:
                continue
            for spec in requirement.specifier:
                if spec.operator in (">=", "=="):
                    previous = bounds.get(name)
                    if previous is None or Version(spec.version) > Version(previous):
                        bounds[name] = spec.version
    return bounds


if __name__ == "__main__":
    for name, version in sorted(lower_bounds(sys.argv[1:]).items()):
        print(f"{name}=={version}.*")
