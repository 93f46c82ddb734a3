"""Path safety of the web editor: the browser only ever names files relative to the folders the user opened.

The server holds a few *roots* (the scene's folder, the workspace, folders given with ``gaussedit ui --allow``),
each under a short label. The browser sees and sends names of the form ``LABEL/relative/path`` only; every such
name is resolved here, and refused (:class:`UnsafePathError`) when it

* is absolute, empty, or has a ``..`` component (also after ``\\`` -> ``/``),
* names an unknown root,
* resolves (following symlinks, for an existing file and for the folder of a new one) outside its root.

Absolute paths never leave the server: :meth:`AllowedRoots.name_of` turns a server path back into a name, and
refuses paths outside every root.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from gaussedit.errors import GaussEditError

_LABEL_RE = re.compile(r"[^A-Za-z0-9_.-]+")


class UnsafePathError(GaussEditError):
    """A name the browser sent is not inside one of the opened folders (or is malformed)."""


@dataclass(frozen=True)
class Root:
    """One opened folder.

    Attributes:
        label: the first component of every browser-facing name under this folder (``workspace``, ``scene``).
        path: the folder, resolved (symlinks followed) when the root was made.
        writable: whether Save and runs may write under it.
    """

    label: str
    path: Path
    writable: bool = True


class AllowedRoots:
    """The folders the browser may name files in, with resolution and listing that never leave them.

    Args:
        roots: ``(label, folder, writable)`` triples; labels are made unique and safe (``data``, ``data-2``).

    Raises:
        GaussEditError: a folder does not exist.
    """

    def __init__(self, roots: Iterable[tuple[str, str | os.PathLike[str], bool]]) -> None:
        self._roots: dict[str, Root] = {}
        for label, folder, writable in roots:
            path = Path(folder).expanduser()
            if not path.is_dir():
                raise GaussEditError(f"{os.fspath(path)!r} is not a folder; pass an existing folder")
            resolved = path.resolve()
            if any(r.path == resolved for r in self._roots.values()):
                continue  # the same folder twice (e.g. the scene lies in the workspace): one root
            unique = self._unique(label)
            self._roots[unique] = Root(unique, resolved, writable)

    def _unique(self, label: str) -> str:
        base = _LABEL_RE.sub("-", label).strip("-.") or "folder"
        name, n = base, 2
        while name in self._roots:
            name, n = f"{base}-{n}", n + 1
        return name

    @property
    def roots(self) -> list[Root]:
        """The roots, in the order they were given."""
        return list(self._roots.values())

    def root(self, label: str) -> Root:
        """The root with this label.

        Raises:
            UnsafePathError: no such root.
        """
        try:
            return self._roots[label]
        except KeyError:
            raise UnsafePathError(
                f"{label!r} is not an opened folder; names start with one of: {', '.join(self._roots)}"
            ) from None

    # ------------------------------------------------------------------ browser name -> server path
    def resolve(self, name: str, *, must_exist: bool = True, for_write: bool = False) -> Path:
        """The server path of a browser-facing name ``LABEL/rel/path``.

        Args:
            name: the name from the browser.
            must_exist: the file (or folder) must exist.
            for_write: the target is to be written: its root must be writable and its folder must exist.

        Raises:
            UnsafePathError: malformed, ``..``, absolute, unknown root, or outside its root after resolving
                symlinks; a missing file (``must_exist``) or folder (``for_write``).
        """
        if not isinstance(name, str) or not name.strip():
            raise UnsafePathError("no file name given; use a name like workspace/edited.ply")
        text = name.strip().replace("\\", "/")
        if text.startswith(("/", "~")) or re.match(r"^[A-Za-z]:", text):
            raise UnsafePathError(f"{name!r} is an absolute path; use a name inside an opened folder, like "
                                  f"{self._example()}")
        parts = [p for p in PurePosixPath(text).parts if p not in ("", ".")]
        if ".." in parts:
            raise UnsafePathError(f"{name!r} has a '..' component; names stay inside the opened folders")
        if not parts:
            raise UnsafePathError(f"{name!r} names no file; use a name like {self._example()}")
        root = self.root(parts[0])
        if for_write and not root.writable:
            raise UnsafePathError(f"{root.label!r} is opened read-only; save under another folder")
        target = root.path.joinpath(*parts[1:])
        resolved = target.resolve()  # follows symlinks of existing components, keeps the rest
        if not _inside(resolved, root.path):
            raise UnsafePathError(f"{name!r} leads outside the opened folder {root.label!r} (a symlink?)")
        if must_exist and not resolved.exists():
            raise UnsafePathError(f"{name!r} does not exist")
        if for_write:
            if len(parts) == 1:
                raise UnsafePathError(f"{name!r} is an opened folder, not a file name; add a file name")
            if not resolved.parent.is_dir():
                raise UnsafePathError(f"the folder of {name!r} does not exist")
            if resolved.is_dir():
                raise UnsafePathError(f"{name!r} is a folder; give a file name")
        return resolved

    # ------------------------------------------------------------------ server path -> browser name
    def name_of(self, path: str | os.PathLike[str]) -> str:
        """The browser-facing name of a server path inside a root (the first root that holds it).

        Raises:
            UnsafePathError: the path is outside every root.
        """
        resolved = Path(path).resolve()
        for root in self._roots.values():
            if _inside(resolved, root.path):
                rel = resolved.relative_to(root.path).as_posix()
                return root.label if rel == "." else f"{root.label}/{rel}"
        raise UnsafePathError("that file is outside the opened folders")

    def list_files(self, suffixes: Sequence[str], *, max_depth: int = 2, limit: int = 200) -> list[str]:
        """Names of the files under the roots whose names end with one of ``suffixes`` (case-insensitive).

        Symlinks leading outside a root are skipped; hidden entries too. At most ``max_depth`` folder levels
        below each root, at most ``limit`` names in all, sorted per root.
        """
        wanted = tuple(s.lower() for s in suffixes)
        names: list[str] = []
        for root in self._roots.values():
            found: list[str] = []
            for dirpath, dirnames, filenames in os.walk(root.path):
                here = Path(dirpath)
                depth = len(here.relative_to(root.path).parts)
                dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and depth < max_depth
                                     and _inside((here / d).resolve(), root.path))  # fmt: skip
                for f in filenames:
                    if f.startswith(".") or not f.lower().endswith(wanted):
                        continue
                    p = here / f
                    if _inside(p.resolve(), root.path):
                        found.append(f"{root.label}/{p.relative_to(root.path).as_posix()}")
            names += sorted(found)
            if len(names) >= limit:
                break
        return names[:limit]

    def _example(self) -> str:
        first = next(iter(self._roots), "workspace")
        return f"{first}/edited.ply"


def _inside(path: Path, root: Path) -> bool:
    return path == root or root in path.parents
