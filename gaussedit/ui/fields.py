"""The editor's number fields: the text the user typed, read exactly, or refused with a message saying why.

viser's number inputs send partial values while a person types ("-" is dropped, so "-0.25" arrives as 0.25;
"12.5" in a field with step 1 arrives as 125), so the editor shows its numbers as text inputs and reads each text
here: a value arrives exactly as typed (``float("1e9")``, ``float("-0.05")``) or is refused with one line naming
the field, what was typed and what it takes. Refusals while typing are expected ("-" on the way to "-0.25"); the
editor shows the message under the fields and keeps the last accepted value until the text reads as a number
again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from gaussedit.errors import GaussEditError


class FieldRefused(GaussEditError):
    """The text of a field is not a value the field takes; ``str()`` is the one-line message for the page."""


@dataclass(frozen=True)
class NumberField:
    """What a number field takes.

    Attributes:
        label: the field's label on the page ("Center X").
        integer: whole numbers only (``"12"``; ``"12.5"`` and ``"1e3"`` are refused).
        minimum, maximum: the bounds, None for none.
        above_minimum: the minimum itself is refused (a half size must be above 0).
    """

    label: str
    integer: bool = False
    minimum: float | None = None
    maximum: float | None = None
    above_minimum: bool = False

    def parse(self, text: str) -> float | int:
        """The value of ``text`` (surrounding spaces ignored).

        Raises:
            FieldRefused: empty, not a number, not finite, not whole for an integer field, or out of bounds.
        """
        typed = str(text).strip()
        if not typed:
            raise FieldRefused(f"{self.label} is empty: type {self._takes()}")
        try:
            value: float | int = int(typed, 10) if self.integer else float(typed)
        except ValueError:
            raise FieldRefused(f"{self.label}: {typed!r} is not {self._takes()}") from None
        if not math.isfinite(value):
            raise FieldRefused(f"{self.label}: {typed!r} is not a finite number; type {self._takes()}")
        low, high = self.minimum, self.maximum
        if low is not None and (value < low or (self.above_minimum and value == low)):
            raise FieldRefused(f"{self.label}: {typed} is {'at or ' if self.above_minimum else ''}below "
                               f"{_number(low)}; type {self._takes()}")  # fmt: skip
        if high is not None and value > high:
            raise FieldRefused(f"{self.label}: {typed} is above {_number(high)}; type {self._takes()}")
        return value

    def _takes(self) -> str:
        kind = "a whole number" if self.integer else "a number"
        low, high = self.minimum, self.maximum
        if low is not None and high is not None:
            return f"{kind} from {_number(low)} to {_number(high)}"
        if low is not None:
            return f"{kind} {'above' if self.above_minimum else 'of at least'} {_number(low)}"
        if high is not None:
            return f"{kind} of at most {_number(high)}"
        return kind


def format_number(value: float) -> str:
    """A value as a field shows it: at most 6 significant digits, no trailing zeros (``0.5375``, ``-0.25``,
    ``1e+09``), ``0`` for negative zero."""
    return format(value + 0.0, ".6g")


def _number(value: float) -> str:
    return format_number(value)


__all__ = ["FieldRefused", "NumberField", "format_number"]
