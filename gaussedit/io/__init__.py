"""Scene file I/O: INRIA ``.ply``, SuperSplat compressed ``.ply`` (read), antimatter15 ``.splat``, Niantic ``.spz``
and PlayCanvas SOG (``.sog`` / ``meta.json``, read).

>>> g = load_scene("scene.ply")                  # doctest: +SKIP
>>> save_scene(g, "edited.splat")                # doctest: +SKIP

Format names: ``"ply"`` (INRIA 3DGS), ``"compressed_ply"`` (PlayCanvas SuperSplat), ``"splat"``
(antimatter15), ``"spz"`` (Niantic, versions 2-4 read, 3 written) and ``"sog"`` (PlayCanvas SOG version 2). A ``.ply`` file is told apart from a compressed one by its header (a ``chunk`` element), not by
its name. Every user-caused failure raises :class:`~gaussedit.errors.SceneFormatError` (bad file) or
:class:`~gaussedit.errors.SceneValidationError` (NaN/inf, bad shapes) with a one-line message that starts with
the file name. Writes are atomic (:func:`gaussedit.io.atomic.atomic_write`). See ``docs/formats.md``.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from gaussedit.errors import SceneFormatError, SceneValidationError
from gaussedit.io import compressed_ply, ply, sog, splat, spz, spz_write, training_output
from gaussedit.io._common import (
    PathLike,
    check_input_file,
    check_writable,
    format_error,
    one_line,
    read_header_lines,
)
from gaussedit.io.atomic import atomic_write
from gaussedit.scene.gaussians import Gaussians

SUPPORTED_READ = ("ply", "compressed_ply", "splat", "spz", "sog")
"""Formats :func:`load_scene` reads."""

SUPPORTED_WRITE = ("ply", "splat", "spz")
"""Formats :func:`save_scene` writes."""

_READERS = {
    "ply": ply.read_ply,
    "compressed_ply": compressed_ply.read_compressed_ply,
    "splat": splat.read_splat,
    "spz": spz.read_spz,
    "sog": sog.read_sog,
}
_WRITERS = {"ply": ply.write_ply, "splat": splat.write_splat, "spz": spz_write.write_spz}


def detect_format(path: PathLike) -> str:
    """The format of an existing scene: "ply", "compressed_ply", "splat", "spz" or "sog".

    ``.splat`` (no magic number) is recognised by its suffix; a file starting with ``ply`` is a compressed PLY
    when its header declares a ``chunk`` element, else an INRIA PLY (whatever its suffix). ``.spz`` and ``.sog``
    go by suffix too, and by content otherwise (an ``NGSP`` header, or a gzip stream starting with one; a zip
    archive holding ``meta.json``). An unbundled SOG is named by its ``meta.json`` or by the folder holding it.

    Raises:
        SceneFormatError: missing/empty file, or none of the formats above.
    """
    p = Path(path)
    if p.is_dir() and sog.is_sog_path(p):
        return "sog"
    if p.is_dir():  # a 3DGS training-output folder: its newest point_cloud.ply (else a one-line error)
        return detect_format(training_output.resolve_scene_file(p))
    check_input_file(path, "a scene file (.ply, .splat, .spz, .sog or meta.json)")
    suffix = p.suffix.lower()
    if suffix == ".splat":
        return "splat"
    if suffix == ".spz":
        return "spz"
    if sog.is_sog_path(p):
        return "sog"
    lines = read_header_lines(p) if p.suffix.lower() == ".ply" or _starts_with_ply(p) else None
    if lines is None:
        if spz.looks_like_spz(p):
            return "spz"
        if sog.looks_like_sog_bundle(p):
            return "sog"
        raise format_error(
            path, "unknown scene format; expected a .ply (INRIA or compressed), .splat, .spz, .sog or SOG meta.json"
        )
    return "compressed_ply" if any(line.split()[:2] == ["element", "chunk"] for line in lines) else "ply"


def _starts_with_ply(p: Path) -> bool:
    try:
        with open(p, "rb") as f:
            return f.read(4) in (b"ply\n", b"ply\r")
    except OSError:
        return False


def load_scene(
    path: PathLike,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    validate: bool = True,
) -> Gaussians:
    """Read a scene file of any supported format (see :func:`detect_format`).

    Args:
        path: the file, or a 3DGS training-output folder (its newest ``point_cloud/iteration_N/point_cloud.ply``,
            :mod:`gaussedit.io.training_output`).
        device, dtype: where the tensors go and their floating dtype.
        validate: check shapes and finiteness (:meth:`Gaussians.validate`); pass False to load files with
            NaN/inf values as they are.

    Raises:
        SceneFormatError: the file is missing, malformed, truncated, or of an unsupported layout.
        SceneValidationError: ``validate`` and the scene has non-finite values (message starts with the path).
    """
    path = training_output.resolve_scene_file(path)  # a training-output folder -> its newest point_cloud.ply
    g = _READERS[detect_format(path)](path, device=device, dtype=dtype)
    if validate:
        try:
            g.validate()
        except SceneValidationError as e:
            raise SceneValidationError(one_line(f"{os.fspath(path)}: {e}")) from None
    return g


def save_scene(gaussians: Gaussians, path: PathLike, *, format: str | None = None) -> None:  # noqa: A002
    """Write a scene atomically; the format comes from ``format`` or else the suffix (``.ply``, ``.splat``, ``.spz``).

    Writing SuperSplat compressed PLY is not supported: a ``*.compressed.ply`` name needs ``format="ply"``
    (which writes an INRIA PLY under that name).

    Raises:
        SceneFormatError: unknown/unsupported format, or the folder does not exist / is not writable.
        SceneValidationError: the scene is inconsistent, or has NaN/inf in a field or a floating extra (checked
            here for every format, before any file is created).
    """
    fmt = format if format is not None else _format_from_suffix(path)
    if fmt not in SUPPORTED_WRITE:
        raise format_error(path, f"cannot write format {fmt!r}; supported: {', '.join(SUPPORTED_WRITE)}")
    folder = Path(path).parent
    if not folder.is_dir():
        raise format_error(path, f"cannot write: folder {os.fspath(folder)} does not exist")
    check_writable(gaussians, path, f".{fmt}")
    try:
        _WRITERS[fmt](gaussians, path)
    except OSError as e:
        raise format_error(path, f"cannot write ({e.strerror or e})") from None


def _format_from_suffix(path: PathLike) -> str:
    name = Path(path).name.lower()
    if name.endswith(".compressed.ply"):
        raise format_error(
            path, "writing SuperSplat compressed PLY is not supported; save as .ply or .splat (or pass format='ply')"
        )
    if name.endswith(".ply"):
        return "ply"
    if name.endswith(".splat"):
        return "splat"
    if name.endswith(".spz"):
        return "spz"
    if name.endswith((".sog", "meta.json")):
        raise format_error(path, "writing SOG is not supported; save as .ply, .splat or .spz")
    raise format_error(
        path, "unknown scene format from the file name; use a .ply, .splat or .spz suffix or pass format="
    )


__all__ = [
    "SUPPORTED_READ",
    "SUPPORTED_WRITE",
    "SceneFormatError",
    "SceneValidationError",
    "atomic_write",
    "detect_format",
    "load_scene",
    "save_scene",
]
