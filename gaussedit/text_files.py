"""The one reader of user text files (pipeline TOML, cameras JSON, COLMAP text models, tokenizer files, reports).

Every text file a user hands to gaussedit is read through :func:`read_text_file`: UTF-8 (a leading byte-order mark,
as Windows editors write it, is dropped), a size bound so a wrong path to a multi-gigabyte file cannot exhaust
memory, and one-line errors that name the file and, for bytes that are not UTF-8, the byte offset::

    pipeline.toml: not UTF-8 text (byte 0xff at offset 11 cannot be decoded); save the file as UTF-8

The error class is the caller's (a :class:`~gaussedit.errors.ConfigError` for configs, a
:class:`~gaussedit.errors.CameraFormatError` for cameras, ...), so the CLI turns it into exit code 2.
"""

from __future__ import annotations

import codecs
import os
from pathlib import Path

from gaussedit.errors import GaussEditError

DEFAULT_MAX_BYTES = 256 * 1024**2
"""Largest text file read (256 MiB): far above any config, cameras or vocabulary file."""


def read_text_file(
    path: str | os.PathLike[str],
    *,
    what: str = "text file",
    error: type[GaussEditError] = GaussEditError,
    max_bytes: int = DEFAULT_MAX_BYTES,
    fix: str | None = None,
) -> str:
    """The UTF-8 text of ``path``, without a leading byte-order mark.

    Args:
        path: the file.
        what: what the file is, for messages ("pipeline file", "cameras file").
        error: the exception class raised for every failure.
        max_bytes: files larger than this are refused before reading.
        fix: what to do about bytes that are not UTF-8 (default: save the file as UTF-8).

    Raises:
        error: missing or unreadable file, a folder, larger than ``max_bytes``, or bytes that are not UTF-8 (the
            message gives the offset of the first bad byte).
    """
    p = Path(path)
    try:
        size = p.stat().st_size
        if p.is_dir():
            raise error(f"{p}: is a folder, expected a {what}")
        if size > max_bytes:
            raise error(f"{p}: {size} bytes is too large for a {what} (at most {max_bytes}); check the path")
        data = p.read_bytes()
    except OSError as exc:
        raise error(f"{p}: cannot read the {what} ({exc.strerror or exc})") from None
    skip = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        return data[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        offset = skip + exc.start
        bad = data[offset : offset + 1].hex()
        raise error(
            f"{p}: not UTF-8 text (byte 0x{bad} at offset {offset} cannot be decoded); "
            f"{fix or f'save the {what} as UTF-8'}"
        ) from None
