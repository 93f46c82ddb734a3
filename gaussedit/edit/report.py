"""The run report (``report.json``) and its pieces: software versions, timings, the loss curve.

Report keys (all JSON):

* ``gaussedit_run``: format version; ``status``: "finished";
* ``config`` (the validated pipeline, as :func:`gaussedit.config.config_to_dict` writes it), ``pipeline`` (its
  label), ``seed``, ``roi`` (the ROI's spec string), ``prompts``;
* ``scene``: input path, SHA-256 fingerprint of its tensors, count and SH degree;
* ``versions``: python, gaussedit, torch, numpy, numba (when installed), and for every component the
  distribution and version that provided it;
* ``memory``: ``peak_rss_gib`` (the process's peak resident set) and ``available_gib_at_end``; ``adaptation``:
  role -> the figures of a scene-adaptive codec fitted before the loop (:mod:`gaussedit.edit.adapt`);
* ``counts``: scene, inside and outside the ROI, edited Gaussians at the start and end, output rows;
* ``iterations``: total, resumed_from, local/global/regularizer step counts;
* ``timings_s``: seconds per phase (``setup``, ``loop`` and its split ``loop_views``, ``loop_context``,
  ``loop_render``, ``loop_guidance``, ``loop_backward``, ``loop_optimizer``, ``loop_densify``, ``loop_other``;
  ``outputs``, ``evaluation``) and ``iterations_per_second``; timings of a resumed run cover its last part only;
* ``loss_curve``: columns ``step`` (1-based), ``loss``, ``mode`` ("local"/"global"), ``guidance``
  ("primary"/"regularizer");
* ``evaluation``: figures on held-out views (e.g. the Janus marker counts);
* ``outputs``: file names in the run folder.
"""

from __future__ import annotations

import json
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

from gaussedit.io.atomic import atomic_write
from gaussedit.registry.spec import KINDS
from gaussedit.text_files import read_text_file

REPORT_VERSION = 1


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def component_origin(kind: str, name: str) -> dict[str, Any]:
    """{"name", "distribution", "version"} of the entry point ``name`` of component ``kind``."""
    for ep in metadata.entry_points(group=KINDS[kind]):
        if ep.name == name:
            dist = getattr(ep, "dist", None)
            return {
                "name": name,
                "distribution": dist.metadata["Name"] if dist is not None else None,
                "version": dist.version if dist is not None else None,
            }
    return {"name": name, "distribution": None, "version": None}


def software_versions(components: dict[str, tuple[str, str]]) -> dict[str, Any]:
    """Versions of the interpreter, the core libraries and each component used.

    Args:
        components: role -> (kind, entry-point name), e.g. {"renderer": ("renderer", "cpu")}.
    """
    import numpy
    import torch

    import gaussedit

    out: dict[str, Any] = {
        "python": platform.python_version(),
        "gaussedit": gaussedit.__version__,
        "torch": torch.__version__,
        "numpy": numpy.__version__,
    }
    numba = _version("numba")
    if numba:
        out["numba"] = numba
    out["components"] = {role: component_origin(kind, name) for role, (kind, name) in components.items()}
    return out


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as indented UTF-8 JSON, atomically."""
    text = json.dumps(data, indent=2, sort_keys=False, allow_nan=True) + "\n"
    with atomic_write(path) as f:
        f.write(text.encode("utf-8"))


def read_json(path: Path) -> Any:
    return json.loads(read_text_file(path, what="report"))
