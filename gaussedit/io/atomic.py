"""Atomic file writes: a failure part-way never leaves a partial output, and the old file (if any) survives.

The data goes to a hidden temporary file in the destination's folder (same file system, so the final
``os.replace`` is atomic on POSIX and Windows); it is flushed and fsync'ed, given the permissions a normal
``open(path, "wb")`` would give, and only then moved over ``path``. On any exception the temporary file is
removed and the exception propagates unchanged.

Used by the scene writers, and meant for the CLI and engine too (configs, reports, checkpoints)::

    with atomic_write(out_path) as f:
        f.write(payload)

After the replace the folder itself is fsync'ed too (where the OS allows it), so the new name is durable before a
caller deletes older files (checkpoint rotation).

A process killed with SIGKILL (or a power loss) cannot remove its temporary file: ``.<name>.<random>.tmp`` stays
in the folder, ``<random>`` being ``tempfile.mkstemp``'s 8 characters. :func:`temporary_target` recognises such
a name (the pattern is defined in this module only, with the ``mkstemp`` arguments) and :func:`remove_stale_temporaries`
deletes the ones of chosen targets, e.g. when a run folder is reused or resumed.
"""

from __future__ import annotations

import contextlib
import os
import re
import stat
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

_DEFAULT_UMASK = 0o022

TEMP_SUFFIX = ".tmp"
"""Suffix of :func:`atomic_write`'s temporary files (``.<name>.<random>.tmp``)."""
_TEMP_RE = re.compile(r"^\.(?P<target>.+)\.[a-z0-9_]{8}" + re.escape(TEMP_SUFFIX) + r"$", re.DOTALL)
# tempfile.mkstemp(prefix, suffix) names a file prefix + 8 characters of "abcdefghijklmnopqrstuvwxyz0123456789_" +
# suffix; tests/edit/test_checkpoint.py checks this pattern against the names it really makes.


def _temp_prefix(name: str) -> str:
    return f".{name}."


def temporary_target(name: str | os.PathLike[str]) -> str | None:
    """The file name that a temporary file of :func:`atomic_write` was going to replace, or None.

    ``".edited.ply.k3j_9x2a.tmp"`` -> ``"edited.ply"``; any other name (``"notes.tmp"``, ``".edited.ply.tmp"``,
    ``"edited.ply"``) -> None. Only the base name of a path is looked at.
    """
    match = _TEMP_RE.match(Path(name).name)
    return match.group("target") if match else None


def stale_temporaries(folder: str | os.PathLike[str], accept: Callable[[str], bool]) -> list[Path]:
    """Temporary files of :func:`atomic_write` in ``folder`` (not its subfolders) whose target name ``accept``
    takes, sorted by name. Regular files only (no symlinks, no folders); a missing folder gives []."""
    try:
        entries = list(os.scandir(folder))
    except (FileNotFoundError, NotADirectoryError):
        return []
    found = []
    for entry in entries:
        target = temporary_target(entry.name)
        if target is not None and accept(target) and entry.is_file(follow_symlinks=False):
            found.append(Path(entry.path))
    return sorted(found)


def remove_stale_temporaries(folder: str | os.PathLike[str], accept: Callable[[str], bool]) -> list[Path]:
    """Delete what :func:`stale_temporaries` finds: the leftovers of writes that were killed part-way.

    Only call it on a folder no other process is writing into at the same time (a live write's temporary file
    looks the same). Returns the paths removed (one already gone is skipped).
    """
    removed = []
    for path in stale_temporaries(folder, accept):
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
            removed.append(path)
    return removed


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[BinaryIO]:
    """Open a binary file object whose contents replace ``path`` only when the ``with`` block succeeds.

    Args:
        path: destination file. Its folder must exist. An existing file is replaced (its permission bits are
            kept); a missing one is created with the usual ``0o666 & ~umask`` permissions.

    Yields:
        A writable binary file object (a temporary file next to ``path``).

    Raises:
        OSError: when the folder does not exist or is not writable (raised before the block runs), or when the
            final replace fails. Exceptions raised inside the block propagate after the temporary file is
            deleted; ``path`` is then untouched.
    """
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    fd, tmp_name = tempfile.mkstemp(prefix=_temp_prefix(target.name), suffix=TEMP_SUFFIX, dir=folder)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, _target_mode(target))
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_folder(folder)


def _fsync_folder(folder: Path) -> None:
    """Make a rename in ``folder`` durable (POSIX); a no-op where folders cannot be opened (Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _target_mode(target: Path) -> int:
    """Permission bits for the new file: those of the file being replaced, else ``0o666 & ~umask``."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except OSError:
        return 0o666 & ~_current_umask()


def _current_umask() -> int:
    """The process umask, read without changing it (Linux ``/proc``); 0o022 where it cannot be read."""
    try:
        with open("/proc/self/status", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return _DEFAULT_UMASK
