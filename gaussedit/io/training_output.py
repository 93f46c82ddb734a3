"""3DGS training-output folders as scene inputs.

The reference trainer (graphdeco-inria/gaussian-splatting) and most of its forks write a model folder::

    output/<run>/
        cfg_args                                   # the training arguments (a Python Namespace repr)
        cameras.json                               # the cameras (gaussedit.cameras.inria)
        input.ply                                  # the SfM points it started from (not a Gaussian scene)
        point_cloud/iteration_7000/point_cloud.ply
        point_cloud/iteration_30000/point_cloud.ply

Every command that takes a SCENE accepts such a folder: it reads the ``point_cloud.ply`` of the **highest**
``iteration_N`` (numerically: 30000 beats 7000), and its ``cameras.json`` gives the up axis, ``render
--cameras``'s default and the edit's preview views (:mod:`gaussedit.io.scene_source`). ``cfg_args`` is read (never
evaluated) for ``source_path`` and ``white_background``. A folder that is neither this layout nor an unbundled SOG
scene is a one-line :class:`~gaussedit.errors.SceneFormatError` saying what was expected.
"""

from __future__ import annotations

import ast
import os
import re
from dataclasses import dataclass
from pathlib import Path

from gaussedit.errors import SceneFormatError
from gaussedit.io._common import PathLike

POINT_CLOUD_DIR = "point_cloud"
POINT_CLOUD_FILE = "point_cloud.ply"
CAMERAS_FILE = "cameras.json"
CFG_ARGS_FILE = "cfg_args"
_ITERATION_RE = re.compile(r"^iteration_(\d+)$")
_CFG_FIELD_RE = r"\b{key}\s*=\s*('(?:[^'\\]|\\.)*'|\"(?:[^\"\\]|\\.)*\"|True|False)"
EXPECTED = (
    "expected a scene file, a 3DGS training-output folder (point_cloud/iteration_N/point_cloud.ply, "
    "optionally with cameras.json) or an unbundled SOG folder (meta.json)"
)


@dataclass(frozen=True)
class TrainingOutput:
    """A training-output folder, resolved.

    Attributes:
        root: the model folder.
        scene_file: ``root/point_cloud/iteration_N/point_cloud.ply`` of the highest N.
        iteration: that N.
        iterations: every N found with a ``point_cloud.ply``, ascending.
        cameras_file: ``root/cameras.json`` when present, else None.
        source_path: ``source_path`` from ``cfg_args`` (the training data folder, possibly on another machine),
            else None.
        white_background: ``white_background`` from ``cfg_args``, else None.
    """

    root: Path
    scene_file: Path
    iteration: int
    iterations: tuple[int, ...]
    cameras_file: Path | None = None
    source_path: Path | None = None
    white_background: bool | None = None


def _iterations(root: Path) -> dict[int, Path]:
    """N -> ``point_cloud/iteration_N/point_cloud.ply`` for every such file under ``root``."""
    folder = root / POINT_CLOUD_DIR
    found: dict[int, Path] = {}
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return found
    for entry in entries:
        match = _ITERATION_RE.match(entry.name)
        if match and entry.is_dir() and (Path(entry.path) / POINT_CLOUD_FILE).is_file():
            found[int(match.group(1))] = Path(entry.path) / POINT_CLOUD_FILE
    return found


def is_training_output(path: PathLike) -> bool:
    """Whether ``path`` is a folder holding at least one ``point_cloud/iteration_N/point_cloud.ply``."""
    p = Path(path)
    return p.is_dir() and bool(_iterations(p))


def find_training_output(path: PathLike) -> TrainingOutput:
    """Resolve a training-output folder (see the module docstring).

    Raises:
        SceneFormatError: the folder is missing, or holds no ``point_cloud/iteration_N/point_cloud.ply`` (the
            message says what was expected and what ``point_cloud/`` holds, if anything).
    """
    root = Path(path)
    if not root.is_dir():
        raise SceneFormatError(f"{os.fspath(path)}: no such folder; {EXPECTED}")
    found = _iterations(root)
    if not found:
        if (root / POINT_CLOUD_DIR).is_dir():
            problem = f"{POINT_CLOUD_DIR}/ holds no iteration_N/{POINT_CLOUD_FILE}"
        else:
            problem = "is a folder but not a 3DGS training output"
        raise SceneFormatError(f"{os.fspath(path)}: {problem}; {EXPECTED}")
    best = max(found)
    cameras = root / CAMERAS_FILE
    source, white = _read_cfg_args(root / CFG_ARGS_FILE)
    return TrainingOutput(
        root=root,
        scene_file=found[best],
        iteration=best,
        iterations=tuple(sorted(found)),
        cameras_file=cameras if cameras.is_file() else None,
        source_path=source,
        white_background=white,
    )


def training_output_of_file(path: PathLike) -> TrainingOutput | None:
    """The training output a scene file belongs to, when it is ``ROOT/point_cloud/iteration_N/point_cloud.ply``
    (any N, not only the highest: the returned ``scene_file`` is ``path`` itself); else None."""
    p = Path(path)
    match = _ITERATION_RE.match(p.parent.name)
    if p.name != POINT_CLOUD_FILE or not match or p.parent.parent.name != POINT_CLOUD_DIR:
        return None
    try:
        found = find_training_output(p.parent.parent.parent)
    except SceneFormatError:
        return None
    iteration = int(match.group(1))
    return TrainingOutput(found.root, p, iteration, found.iterations, found.cameras_file, found.source_path,
                          found.white_background)  # fmt: skip


def resolve_scene_file(path: PathLike) -> PathLike:
    """The file to read for a SCENE argument: a training-output folder's newest ``point_cloud.ply``; anything
    else (a file, a SOG folder, a missing path) unchanged, for the format readers to judge.

    Raises:
        SceneFormatError: ``path`` is a folder that is neither a training output nor an unbundled SOG scene.
    """
    from gaussedit.io import sog

    p = Path(path)
    if not p.is_dir() or sog.is_sog_path(p):
        return path
    return find_training_output(p).scene_file


def _read_cfg_args(path: Path) -> tuple[Path | None, bool | None]:
    """``source_path`` and ``white_background`` of a ``cfg_args`` file (``Namespace(...)`` text), parsed with a
    regular expression and :func:`ast.literal_eval` of the one value (the file is never evaluated); (None, None)
    for a missing or unreadable file."""
    if not path.is_file():
        return None, None
    from gaussedit.text_files import read_text_file

    try:
        text = read_text_file(path, what="cfg_args file", error=SceneFormatError, max_bytes=1 << 20)
    except SceneFormatError:
        return None, None
    values: dict[str, object] = {}
    for key in ("source_path", "white_background"):
        match = re.search(_CFG_FIELD_RE.format(key=key), text)
        if match:
            try:
                values[key] = ast.literal_eval(match.group(1))
            except (ValueError, SyntaxError):
                pass
    source = values.get("source_path")
    white = values.get("white_background")
    return (Path(source) if isinstance(source, str) and source else None,
            white if isinstance(white, bool) else None)  # fmt: skip


__all__ = [
    "CAMERAS_FILE",
    "TrainingOutput",
    "find_training_output",
    "is_training_output",
    "resolve_scene_file",
    "training_output_of_file",
]
