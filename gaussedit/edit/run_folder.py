"""A run folder's layout and the ``--out`` rules: what an edit writes, when it may write into an existing folder,
and what ``--force`` removes.

``<out>/`` holds :data:`OUTPUT_FILES` (``edited.ply``, ``before.png``, ``after.png``, ``report.json``,
``turntable.mp4`` (gaussedit.edit.preview)) and
``checkpoints/`` (:mod:`gaussedit.edit.checkpoint`); ``gaussedit demo`` adds ``input.ply`` and a mesh export
``edited_mesh.*``. Other files in the folder are the user's and are never touched.
"""

from __future__ import annotations

from pathlib import Path

from gaussedit.edit import checkpoint as ckpt
from gaussedit.errors import GaussEditError

SCENE_FILE = "edited.ply"
BEFORE_FILE = "before.png"
AFTER_FILE = "after.png"
REPORT_FILE = "report.json"
TURNTABLE_FILE = "turntable.mp4"
OUTPUT_FILES = (SCENE_FILE, BEFORE_FILE, AFTER_FILE, REPORT_FILE, TURNTABLE_FILE)


def check_out_dir(out_dir: Path, *, force: bool = False, resuming: bool = False) -> None:
    """Refuse to write into a folder that holds anything, unless ``force`` (or it is the run being resumed).

    Raises:
        GaussEditError: the folder exists and is not empty, or is a file.
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise GaussEditError(f"--out {str(out_dir)!r} is a file; pass a folder")
    if resuming or not out_dir.exists() or not any(out_dir.iterdir()):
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
    for name in OUTPUT_FILES:
        (out_dir / name).unlink(missing_ok=True)
    for old in ckpt.list_checkpoints(out_dir):
        old.unlink()
    folder = ckpt.checkpoint_dir(out_dir)
    if folder.is_dir():
        for damaged in folder.glob(f"step-*.safetensors{ckpt.DAMAGED_SUFFIX}*"):
            damaged.unlink()
