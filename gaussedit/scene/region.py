"""The region interface every ROI implements: the shapes of :mod:`gaussedit.scene.roi` and the per-Gaussian
selections of :mod:`gaussedit.scene.selection` (its own module so that both build on it without importing each
other)."""

from __future__ import annotations

import abc
from typing import Any

import torch
from torch import Tensor


class ROI(abc.ABC):
    """A closed region of world space. Subclasses are immutable; their tensors are float64 on the CPU."""

    kind: str = ""

    @property
    @abc.abstractmethod
    def center(self) -> Tensor:
        """(3,) float64 centre in world coordinates."""

    @property
    @abc.abstractmethod
    def half_extents(self) -> Tensor:
        """(3,) float64 half sizes along the ROI's own axes (the radius, three times, for a sphere)."""

    @property
    def rotation(self) -> Tensor:
        """(3, 3) float64 local-to-world rotation; columns are the ROI's axes in world coordinates."""
        return torch.eye(3, dtype=torch.float64)

    @property
    def radius_scale(self) -> float:
        """Scene-unit size used for camera distances: the half diagonal of a box, the radius of a sphere."""
        return float(self.half_extents.norm())

    @abc.abstractmethod
    def contains(self, points: Tensor) -> Tensor:
        """Which points lie inside (boundary included).

        Args:
            points: (N, 3) floating world positions, any device.

        Returns:
            (N,) bool on the device of ``points`` (the test runs in float64).
        """

    def select_rows(self, means: Tensor, fingerprint: Any = None) -> Tensor:
        """The rows of a scene this ROI selects: for a shape, the Gaussians whose centres it contains.

        Args:
            means: (N, 3) the scene's centres.
            fingerprint: the scene's fingerprint, or a callable giving it (only a
                :class:`~gaussedit.scene.selection.Selection`, which selects rows of one scene, needs it).

        Returns:
            (N,) bool on the device of ``means``.
        """
        return self.contains(means)

    @abc.abstractmethod
    def to_spec(self) -> str:
        """The spec string :func:`parse_roi` reads back to an equal ROI."""

    @abc.abstractmethod
    def _sample_local(self, n: int, generator: torch.Generator) -> Tensor:
        """(n, 3) float64 CPU points inside, in world coordinates."""

    def sample_uniform(
        self, n: int, generator: torch.Generator, *, dtype: torch.dtype = torch.float32, device: Any = None
    ) -> Tensor:
        """``n`` points drawn uniformly inside the ROI (by volume) from ``generator``.

        Returns:
            (n, 3) points in ``dtype`` on ``device`` (CPU by default).
        """
        return self._sample_local(int(n), generator).to(device=device, dtype=dtype)

    def world_bounds(self) -> tuple[Tensor, Tensor]:
        """(min (3,), max (3,)) float64 axis-aligned bounds of the ROI in world coordinates."""
        extent = self.rotation.abs() @ self.half_extents
        return self.center - extent, self.center + extent

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.to_spec()!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ROI) and self.to_spec() == other.to_spec()

    def __hash__(self) -> int:
        return hash(self.to_spec())


__all__ = ["ROI"]
