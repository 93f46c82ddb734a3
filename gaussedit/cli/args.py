"""Argument types shared by the subcommands."""

from __future__ import annotations

import argparse
import math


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
