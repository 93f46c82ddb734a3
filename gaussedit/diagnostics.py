"""What ``gaussedit doctor`` reports: one :class:`Finding` per check, from the core and from plugins.

A plugin's :class:`~gaussedit.registry.ComponentSpec` may carry ``doctor(config) -> list[Finding]``: the checks of
one of its components on this machine (for ``onnx`` models: the export folder's layout, fingerprint, dtype and
whether the torch twin converts every op), run by ``gaussedit doctor --model PATH``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Literal

Status = Literal["ok", "warning", "error"]
STATUSES: tuple[Status, ...] = ("ok", "warning", "error")


@dataclass(frozen=True)
class Finding:
    """One check's result.

    Attributes:
        check: what was checked ("python", "tokenizers", "cpu kernels", "model layout", ...).
        status: "ok", "warning" (works, with a limit the detail says) or "error" (this will fail).
        detail: what was found (versions, paths, counts).
        fix: what to do, for warnings and errors ("" when nothing is to be done).
    """

    check: str
    status: Status
    detail: str
    fix: str = ""

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"status {self.status!r} is not one of {STATUSES}")

    def line(self) -> str:
        """``ok       python: 3.11.9`` (the fix after " -> " for warnings and errors)."""
        fix = f" -> {self.fix}" if self.fix and self.status != "ok" else ""
        return f"{self.status:<8} {self.check}: {self.detail}{fix}"

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)
