"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse
import math
from pathlib import Path


def finite_float(text: str) -> float:
    """A float flag that must be a finite number (``nan`` and ``inf`` are refused with argparse's one-line error)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


SIGNED_AXIS_FLAGS = ("--up",)
"""Flags whose values may be a signed axis such as ``-y``, which argparse would otherwise read as an option."""


def join_signed_axis_values(argv: list[str], flags: tuple[str, ...] = SIGNED_AXIS_FLAGS) -> list[str]:
    """``["--up", "-y"]`` -> ``["--up=-y"]`` (and the same for ``-x``/``-z``), so ``--up -y`` works as typed."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] in flags and i + 1 < len(argv) and argv[i + 1] in ("-x", "-y", "-z"):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def check_output_file(path: Path, *, what: str = "output", suffixes: tuple[str, ...] = (), inputs: tuple[Path, ...] = (),
                      force: bool = False) -> None:  # fmt: skip
    """Refuse an output file before any work: a suffix not in ``suffixes`` (when given), one of the ``inputs``, a
    folder, an existing file without ``force``, a folder that does not exist.

    Raises:
        GaussEditError: one line naming ``what`` and the path.
    """
    from gaussedit.errors import GaussEditError

    path = Path(path)
    name = f"{what} {str(path)!r}"
    if len(suffixes) == 1 and not str(path).lower().endswith(suffixes[0]):
        raise GaussEditError(f"{name} must end in {suffixes[0]}")
    if suffixes and not any(str(path).lower().endswith(s) for s in suffixes):
        raise GaussEditError(f"{name} has an unsupported suffix; use one of {', '.join(suffixes)}")
    if path.exists() and any(i.exists() and path.resolve() == i.resolve() for i in map(Path, inputs)):
        raise GaussEditError(f"{name} is the input file; choose another output path")
    if path.is_dir():
        raise GaussEditError(f"{name} is a folder; give a file name" + (f" ending in {suffixes[0]}" if suffixes else ""))
    if path.exists() and not force:
        raise GaussEditError(f"{name} already exists; pass --force to overwrite it")
    if not (path.parent if str(path.parent) else Path(".")).is_dir():
        raise GaussEditError(f"the folder of {name} does not exist; create it first")
