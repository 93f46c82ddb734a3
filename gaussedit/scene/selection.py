"""Selections: which rows of one scene an edit may change, as a per-Gaussian mask tied to that scene.

A box, a sphere or an oriented box selects by position; a :class:`Selection` selects rows: a (N,) boolean mask
over the N Gaussians of one scene, with that scene's fingerprint (:func:`gaussedit.scene.fingerprint.scene_fingerprint`)
so it is never applied to another. It is an :class:`~gaussedit.scene.roi.ROI` like the shapes, so it works
wherever an ROI does (``--roi select:sel.safetensors``, ``roi = "select:sel.safetensors"`` in a pipeline or a batch
job, ``export-mesh --roi``): the engine splits the scene with :meth:`Selection.select_rows`, and places its
cameras, frames its previews and tells the guidance the object's frame from the axis-aligned box around the
selected Gaussians' centres (``center``, ``half_extents``; ``contains`` tests points against that box).

Selections combine: ``a | b`` (union), ``a & b`` (intersection), ``a - b`` (difference), on one scene's
selections; any shape becomes one on a scene with :meth:`Selection.from_roi`. The file (``.safetensors``):
tensor ``mask`` (N,) uint8 (1 = selected), metadata ``format`` = ``gaussedit-selection/1``, ``scene_fingerprint``,
``count`` (selected), ``total`` (N), ``bounds`` (JSON ``[[xmin, ymin, zmin], [xmax, ymax, zmax]]``) and
``description`` (how it was made), written by :func:`gaussedit.io.selection_file.save_selection`. No pickle is
ever read.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.gaussians import Gaussians
from gaussedit.scene.region import ROI

SELECTION_FORMAT = "gaussedit-selection/1"
SELECTION_SUFFIX = ".safetensors"


class Selection(ROI):
    """A per-Gaussian selection of one scene.

    Args:
        mask: (N,) bool, True for the selected rows of the scene (any device; kept on the CPU).
        scene_fingerprint: the fingerprint of the scene whose rows ``mask`` indexes.
        bounds: ((3,), (3,)) float64 min and max of the selected Gaussians' centres.
        path: the file it was read from or saved to (its spec string is ``select:PATH``); None while unsaved.
        description: how it was made (``"box:... | select:a.safetensors"``), kept in the file.

    Raises:
        ConfigError: the mask is not (N,) or selects nothing.
    """

    kind = "select"

    def __init__(self, mask: Tensor, scene_fingerprint: str, bounds: tuple[Tensor, Tensor], *,
                 path: str | os.PathLike[str] | None = None, description: str = "") -> None:  # fmt: skip
        mask = torch.as_tensor(mask).detach().to("cpu").bool()
        if mask.ndim != 1:
            raise ConfigError(f"a selection's mask has shape {tuple(mask.shape)}; expected (N,)")
        if not bool(mask.any()):
            raise ConfigError(f"the selection selects none of the scene's {mask.numel()} Gaussians; select some")
        self.mask = mask
        self.scene_fingerprint = str(scene_fingerprint)
        lo, hi = (torch.as_tensor(b, dtype=torch.float64).reshape(3) for b in bounds)
        self._lo, self._hi = lo, hi
        self.path = None if path is None else Path(path)
        self.description = description

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_mask(cls, mask: Tensor, gaussians: Gaussians, *, description: str = "") -> Selection:
        """The selection of ``gaussians``'s rows where ``mask`` (N,) is True (bounds from their centres)."""
        mask = torch.as_tensor(mask).detach().to("cpu").bool()
        if mask.shape != (len(gaussians),):
            raise ConfigError(f"a selection of a scene of {len(gaussians)} Gaussians needs a ({len(gaussians)},) "
                              f"mask; got {tuple(mask.shape)}")  # fmt: skip
        if not bool(mask.any()):
            raise ConfigError(f"the selection selects none of the scene's {len(gaussians)} Gaussians; select some")
        means = gaussians.means.detach().to("cpu", torch.float64)[mask]
        bounds = (means.min(dim=0).values, means.max(dim=0).values)
        return cls(mask, scene_fingerprint(gaussians), bounds, description=description)

    @classmethod
    def from_roi(cls, roi: ROI, gaussians: Gaussians) -> Selection:
        """The rows of ``gaussians`` that ``roi`` (a shape, or a selection of this scene) selects."""
        mask = roi.select_rows(gaussians.means, lambda: scene_fingerprint(gaussians))
        return cls.from_mask(mask, gaussians, description=roi_description(roi))

    # ------------------------------------------------------------------ the ROI interface
    @property
    def center(self) -> Tensor:
        return (self._lo + self._hi) / 2

    @property
    def half_extents(self) -> Tensor:
        """Half sizes of the box around the selected centres (at least 1e-6, so a single point has a size)."""
        return ((self._hi - self._lo) / 2).clamp_min(1e-6)

    def world_bounds(self) -> tuple[Tensor, Tensor]:
        return self._lo.clone(), self._hi.clone()

    def contains(self, points: Tensor) -> Tensor:
        """Whether points lie in the box around the selected centres (for framing; rows are chosen by
        :meth:`select_rows`)."""
        p = points.detach().to(torch.float64)
        lo, hi = self._lo.to(p.device), self._hi.to(p.device)
        return ((p >= lo) & (p <= hi)).all(dim=-1)

    def select_rows(self, means: Tensor, fingerprint: Callable[[], str] | str) -> Tensor:
        """The mask, on ``means``'s device, after checking that the scene is the selection's.

        Raises:
            ConfigError: another scene (count or fingerprint), one line saying which file and how to fix it.
        """
        total = int(self.mask.numel())
        where = f"selection {str(self.path)!r}" if self.path is not None else "the selection"
        if means.shape[0] != total:
            raise ConfigError(f"{where} was made on a scene of {total} Gaussians, not this one of "
                              f"{means.shape[0]}; make the selection on this scene (gaussedit select)")  # fmt: skip
        actual = fingerprint() if callable(fingerprint) else fingerprint
        if actual != self.scene_fingerprint:
            raise ConfigError(f"{where} was made on another scene (fingerprint {self.scene_fingerprint[:12]}, this "
                              f"scene's {actual[:12]}); make the selection on this scene (gaussedit select)")  # fmt: skip
        return self.mask.to(means.device)

    def to_spec(self) -> str:
        """``select:PATH`` (read back by :func:`~gaussedit.scene.roi.parse_roi`); an unsaved selection says so."""
        if self.path is None:
            return f"select:(unsaved: {self.count} of {self.total} Gaussians)"
        return f"select:{self.path}"

    def _sample_local(self, n: int, generator: torch.Generator) -> Tensor:
        u = torch.rand(n, 3, generator=generator, dtype=torch.float64)
        return self._lo + u * (self._hi - self._lo)

    # ------------------------------------------------------------------ counts and combination
    @property
    def count(self) -> int:
        """How many rows are selected."""
        return int(self.mask.sum())

    @property
    def total(self) -> int:
        """The scene's row count N."""
        return int(self.mask.numel())

    def _combine(self, other: Selection, mask: Tensor, op: str, bounds: tuple[Tensor, Tensor]) -> Selection:
        if not isinstance(other, Selection):
            return NotImplemented  # type: ignore[return-value]
        if other.scene_fingerprint != self.scene_fingerprint or other.total != self.total:
            raise ConfigError(f"cannot combine selections of two scenes ({self.to_spec()} and {other.to_spec()}); "
                              "make both on one scene")  # fmt: skip
        return Selection(mask, self.scene_fingerprint, bounds,
                         description=f"({self.description or self.to_spec()}) {op} "
                                     f"({other.description or other.to_spec()})")  # fmt: skip

    def __or__(self, other: Selection) -> Selection:
        bounds = (torch.minimum(self._lo, other._lo), torch.maximum(self._hi, other._hi))
        return self._combine(other, self.mask | other.mask, "|", bounds)

    def __and__(self, other: Selection) -> Selection:
        bounds = (torch.maximum(self._lo, other._lo), torch.minimum(self._hi, other._hi))
        return self._combine(other, self.mask & other.mask, "&", bounds)

    def __sub__(self, other: Selection) -> Selection:
        return self._combine(other, self.mask & ~other.mask, "-", (self._lo, self._hi))

    # ------------------------------------------------------------------ files
    def file_metadata(self) -> dict[str, str]:
        """The metadata of the selection file (the ``mask`` tensor is ``mask`` as uint8); written by
        :func:`gaussedit.io.selection_file.save_selection`."""
        return {
            "format": SELECTION_FORMAT, "scene_fingerprint": self.scene_fingerprint, "count": str(self.count),
            "total": str(self.total), "bounds": json.dumps([self._lo.tolist(), self._hi.tolist()]),
            "description": self.description,
        }  # fmt: skip

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Selection:
        """Read a selection file.

        Raises:
            ConfigError: missing, not a safetensors file (a pickle is refused unread), not a gaussedit selection,
                inconsistent (count, total, mask values), or empty; one line naming the file.
        """
        from safetensors import safe_open

        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"selection file {str(path)!r} does not exist; make one with gaussedit select")
        try:
            with safe_open(str(path), framework="pt", device="cpu") as f:
                metadata = dict(f.metadata() or {})
                mask = f.get_tensor("mask") if "mask" in f.keys() else None
        except Exception as exc:  # safetensors' own error types for damaged or foreign files
            reason = " ".join(str(exc).split())[:160]
            raise ConfigError(f"{str(path)!r} is not a readable selection file ({reason}); make one with "
                              "gaussedit select") from None  # fmt: skip
        if metadata.get("format") != SELECTION_FORMAT or mask is None:
            raise ConfigError(f"{str(path)!r} is not a gaussedit selection (format {metadata.get('format')!r}, "
                              f"expected {SELECTION_FORMAT!r} with a 'mask' tensor)")  # fmt: skip
        try:
            lo, hi = json.loads(metadata["bounds"])
            count, total = int(metadata["count"]), int(metadata["total"])
            fingerprint = metadata["scene_fingerprint"]
        except (KeyError, ValueError, TypeError) as exc:
            raise ConfigError(f"{str(path)!r}: damaged selection metadata ({exc}); make the selection again") from None
        if mask.ndim != 1 or mask.numel() != total or not bool(((mask == 0) | (mask == 1)).all()):
            raise ConfigError(f"{str(path)!r}: the mask is not {total} values of 0 or 1; make the selection again")
        if int(mask.sum()) != count:
            raise ConfigError(f"{str(path)!r}: the mask selects {int(mask.sum())} rows, its metadata says {count}; "
                              "make the selection again")  # fmt: skip
        return cls(mask.bool(), fingerprint, (torch.tensor(lo), torch.tensor(hi)), path=path,
                   description=metadata.get("description", ""))  # fmt: skip


def roi_description(roi: ROI) -> str:
    """How an ROI reads in a selection's description: its spec string, or a selection's own description."""
    if isinstance(roi, Selection):
        return roi.description or roi.to_spec()
    return roi.to_spec()


_OPERATIONS = {"union": ("|", lambda a, b: a | b), "intersect": ("&", lambda a, b: a & b),
               "subtract": ("-", lambda a, b: a & ~b)}  # fmt: skip
"""Selection operations by name: (symbol, mask function)."""


def combine(gaussians: Gaussians, first: ROI, steps: list[tuple[str, ROI]]) -> Selection:
    """``first``, then each ``(op, roi)`` of ``steps`` in order (op: ``union``, ``intersect``, ``subtract``),
    every ROI a shape or a selection of ``gaussians``; the result's bounds from ``gaussians``'s centres. A region
    may select nothing on its own (a sphere subtracted from the inside of a hollow shell); the result may not.

    Raises:
        ConfigError: an unknown op, a selection of another scene, an empty result.
    """
    fingerprint = _LazyFingerprint(gaussians)
    mask = first.select_rows(gaussians.means, fingerprint).to("cpu").bool()
    description = roi_description(first)
    for op, roi in steps:
        if op not in _OPERATIONS:
            raise ConfigError(f"unknown selection operation {op!r}; expected one of {', '.join(_OPERATIONS)}")
        symbol, function = _OPERATIONS[op]
        mask = function(mask, roi.select_rows(gaussians.means, fingerprint).to("cpu").bool())
        description = f"({description}) {symbol} ({roi_description(roi)})"
    if not bool(mask.any()):
        raise ConfigError(f"{description} selects none of the scene's {len(gaussians)} Gaussians; change the regions")
    return Selection.from_mask(mask, gaussians, description=description)


class _LazyFingerprint:
    """The scene's fingerprint, computed on first call (only selections need it) and then kept."""

    def __init__(self, gaussians: Gaussians) -> None:
        self._gaussians, self._value = gaussians, None

    def __call__(self) -> str:
        if self._value is None:
            self._value = scene_fingerprint(self._gaussians)
        return self._value


__all__ = ["SELECTION_FORMAT", "Selection", "combine", "roi_description"]
