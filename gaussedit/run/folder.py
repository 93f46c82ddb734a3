"""A run folder's layout and the ``--out`` rules: what an edit writes, when it may write into an existing folder,
and what ``--force`` removes.

``<out>/`` holds :data:`OUTPUT_FILES` (``edited.ply``, ``before.png``, ``after.png``, ``report.json``,
``turntable.mp4`` (gaussedit.edit.preview), ``layer.safetensors`` (gaussedit.scene.layer)) and
``checkpoints/`` (:mod:`gaussedit.run.checkpoint`); ``gaussedit demo`` adds ``input.ply`` and a mesh export
``edited_mesh.*``. Other files in the folder are the user's and are never touched.
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)

SCENE_FILE = "edited.ply"
BEFORE_FILE = "before.png"
AFTER_FILE = "after.png"
REPORT_FILE = "report.json"
TURNTABLE_FILE = "turntable.mp4"
LAYER_FILE = "layer.safetensors"
"""The edit as a layer (:mod:`gaussedit.scene.layer`): what it removed and added, and its recipe."""
RECIPE_SELECTION_FILE = "recipe-selection.safetensors"
"""The region of a ``--recipe`` rerun whose ``select:`` file is gone: the layer's rows, written first
(:mod:`gaussedit.edit.recipe`); a folder holding only it counts as empty."""
OUTPUT_FILES = (SCENE_FILE, BEFORE_FILE, AFTER_FILE, REPORT_FILE, TURNTABLE_FILE, LAYER_FILE)
MESH_FILE = "edited_mesh"
"""Stem of the mesh export: ``edited_mesh.<format>`` (gaussedit.edit.export)."""
_MESH_SUFFIXES = ("glb", "obj", "ply", "mtl", "png")  # edited_mesh.<format>, and an OBJ's material and texture
CHECKPOINT_DIR = "checkpoints"
DAMAGED_SUFFIX = ".damaged"
CHECKPOINT_NAME = re.compile(r"^step-(\d{6,})\.safetensors$")
"""A checkpoint file's name; group 1 is its step."""


def check_writable_folder(folder: Path, *, flag: str = "--out") -> None:
    """Refuse, before anything is read, an output folder that is a file or cannot be created and written: the
    nearest existing folder on its path gets a probe folder made and removed (the only reliable test: permission
    bits say nothing to root, read-only mounts and special file systems).

    Raises:
        GaussEditError: one line naming ``flag``, the path and the reason, with what to do.
    """
    import tempfile

    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise GaussEditError(f"{flag} {str(folder)!r} is a file; pass the name of a folder (new or empty)")
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise GaussEditError(f"{flag} {str(folder)!r}: {str(existing)!r} is a file, so no folder can be made there; "
                             "choose another path")  # fmt: skip
    try:
        Path(tempfile.mkdtemp(prefix=".gaussedit-write-probe-", dir=existing)).rmdir()
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise GaussEditError(f"{flag} {str(folder)!r}: cannot write in {str(existing)!r} ({reason}); choose a folder "
                             "you can write to") from None  # fmt: skip


def check_out_dir(out_dir: Path, *, force: bool = False, resuming: bool = False) -> None:
    """Refuse to write into a folder that holds anything, unless ``force`` (or it is the run being resumed), and
    one that is a file or cannot be written (:func:`check_writable_folder`).

    Raises:
        GaussEditError: the folder exists and is not empty, is a file, or cannot be written.
    """
    out_dir = Path(out_dir)
    check_writable_folder(out_dir)
    if resuming or not out_dir.exists() or not any(p.name != RECIPE_SELECTION_FILE for p in out_dir.iterdir()):
        return
    if not force:
        raise GaussEditError(
            f"--out {str(out_dir)!r} is not empty; choose a new folder, pass --force to overwrite it, or "
            f"--resume {out_dir} to continue a run there"
        )


def clean_out_dir(out_dir: Path) -> None:
    """Remove earlier gaussedit outputs and checkpoints (good and set-aside damaged ones) from a folder
    (``--force``; other files stay), so a later ``--resume`` cannot pick up a stale checkpoint."""
    out_dir = Path(out_dir)
    if not out_dir.is_dir():
        return
    for name in (*OUTPUT_FILES, RECIPE_SELECTION_FILE):
        (out_dir / name).unlink(missing_ok=True)
    for old in list_checkpoints(out_dir):
        old.unlink()
    folder = checkpoint_dir(out_dir)
    if folder.is_dir():
        for damaged in folder.glob(f"step-*.safetensors{DAMAGED_SUFFIX}*"):
            damaged.unlink()


def checkpoint_name(step: int) -> str:
    return f"step-{step:06d}.safetensors"


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / CHECKPOINT_DIR


def list_checkpoints(run_dir: Path) -> list[Path]:
    """Checkpoint files of a run, oldest first. ``run_dir`` may be the run folder or its ``checkpoints/``."""
    run_dir = Path(run_dir)
    folder = run_dir if run_dir.name == CHECKPOINT_DIR else checkpoint_dir(run_dir)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := CHECKPOINT_NAME.match(p.name))]
    return [p for _, p in sorted(found)]


def short_path(path: Path, run_dir: Path) -> str:
    """``path`` relative to ``run_dir`` where it lies inside it (for messages)."""
    try:
        return str(path.relative_to(run_dir))
    except ValueError:
        return str(path)


def _is_run_output(name: str) -> bool:
    """Whether gaussedit writes a file of this name into a run folder (the engine's outputs, the mesh export with an
    OBJ's sidecars, and ``gaussedit demo``'s ``input.ply``)."""
    stem, _, suffix = name.partition(".")
    return (name in OUTPUT_FILES or name in ("input.ply", RECIPE_SELECTION_FILE)
            or (stem == MESH_FILE and suffix in _MESH_SUFFIXES))  # fmt: skip


def remove_stale_temporaries(run_dir: str | Path) -> list[Path]:
    """Delete the temporary files that killed writes left in a run folder and its ``checkpoints/``.

    Only :func:`gaussedit.io.atomic.atomic_write` temporaries of gaussedit's own outputs go (``edited.ply``, the
    previews, ``report.json``, the demo's ``input.ply``, ``edited_mesh.*``, ``checkpoints/step-*.safetensors``);
    every other file stays. Logs one line with the count when there were any. Returns the removed paths.
    """
    from gaussedit.io.atomic import remove_stale_temporaries as remove

    run_dir = Path(run_dir)
    removed = remove(run_dir, _is_run_output) + remove(checkpoint_dir(run_dir), lambda n: bool(CHECKPOINT_NAME.match(n)))
    if removed:
        logger.info(
            "removed %d stale temporary file%s of interrupted writes from %s: %s", len(removed),
            "" if len(removed) == 1 else "s", run_dir, ", ".join(short_path(p, run_dir) for p in removed),
        )  # fmt: skip
    return removed
