"""Edits as layers (issue 26): what an edit changed in its source scene, small enough to keep many of, applied in
order on a base scene, reverted, and rerun from its recipe.

An :class:`EditLayer` holds

* the source scene's fingerprint and size (:func:`gaussedit.scene.fingerprint.scene_fingerprint`), and the
  fingerprint of the result, so a chain of layers checks itself;
* the rows of the source it removed (``removed_rows``, sorted), with a 64-bit digest of each removed row's values
  (``removed_digests``, :func:`row_digests`): what ``--rebase`` finds them by in another scene;
* the Gaussians it added (any SH degree, with their per-Gaussian extras);
* its recipe (a JSON-able dict: the resolved pipeline, prompts, concept, seed, region, iterations, model and
  concept fingerprints, versions), written by the edit.

Applying it is the edit's own assembly, ``G_n ⊕ G_e`` (:meth:`gaussedit.edit.context.EditContext.scene`): the
source's rows that were not removed, in their order, then the added Gaussians at the scene's SH degree. So
applying the layer of an edit to its source gives the edit's ``edited.ply`` bit for bit.

The file (``gaussedit.io.layer_file``) is a safetensors file with these tensors and JSON metadata, with a SHA-256
of the tensors' bytes in the metadata: a truncated or tampered file is refused with one line.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import ConfigError
from gaussedit.scene.fingerprint import scene_fingerprint
from gaussedit.scene.gaussians import Gaussians

logger = logging.getLogger(__name__)

LAYER_FORMAT = "gaussedit-layer/1"
"""The ``format`` metadata value of a layer file."""

_MIX = np.uint64(0x9E3779B97F4A7C15)


def row_digests(gaussians: Gaussians) -> Tensor:
    """(N,) int64: a 64-bit digest of each row's values (every tensor field's bytes, in the scene's dtype).

    Two rows with the same values get the same digest; a changed bit changes it (splitmix64 finalisers chained over
    the row's 64-bit words). What a layer finds its removed rows by in a scene they may have moved in.
    """
    g = gaussians.detach().to("cpu")
    n = len(g)
    columns = [t.reshape(n, -1).contiguous().numpy() for _, t in g.tensors()]
    raw = np.ascontiguousarray(np.concatenate([c.view(np.uint8).reshape(n, -1) for c in columns], axis=1))
    pad = (-raw.shape[1]) % 8
    if pad:
        raw = np.concatenate([raw, np.zeros((n, pad), np.uint8)], axis=1)
    words = np.ascontiguousarray(raw).view(np.uint64)
    h = np.full(n, np.uint64(words.shape[1]), dtype=np.uint64)
    with np.errstate(over="ignore"):
        for k in range(words.shape[1]):
            h = _splitmix(h ^ words[:, k]) + _MIX
    return torch.from_numpy(h.view(np.int64).copy())


def _splitmix(x: np.ndarray) -> np.ndarray:
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@dataclass
class EditLayer:
    """One edit of one scene (module docstring).

    Attributes:
        source_fingerprint, source_count: the scene it was made on.
        result_fingerprint, result_count: the scene applying it to that source gives.
        removed_rows: (R,) int64, sorted rows of the source the edit replaced.
        removed_digests: (R,) int64, :func:`row_digests` of those rows.
        added: the Gaussians the edit added (appended after the kept rows).
        recipe: how the edit was made (JSON-able).
    """

    source_fingerprint: str
    source_count: int
    result_fingerprint: str
    result_count: int
    removed_rows: Tensor
    removed_digests: Tensor
    added: Gaussians
    recipe: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_edit(cls, source: Gaussians, removed: Tensor, added: Gaussians, recipe: dict[str, Any] | None = None,
                  *, result: Gaussians | None = None, source_fingerprint: str | None = None) -> EditLayer:  # fmt: skip
        """The layer of an edit that replaced the rows ``removed`` ((N,) bool) of ``source`` by ``added``.

        ``result``: the edited scene when the caller has it (else it is assembled here, for its fingerprint);
        ``source_fingerprint``: the source's, when the caller has it.
        """
        removed = torch.as_tensor(removed).detach().to("cpu").bool()
        if removed.shape != (len(source),):
            raise ConfigError(f"a layer of a scene of {len(source)} Gaussians needs a ({len(source)},) mask of the "
                              f"removed rows; got {tuple(removed.shape)}")  # fmt: skip
        rows = torch.nonzero(removed).reshape(-1).to(torch.int64)
        digests = row_digests(source.subset(rows)) if len(rows) else torch.zeros(0, dtype=torch.int64)
        layer = cls(source_fingerprint or scene_fingerprint(source), len(source), "", 0, rows, digests,
                    added.detach().to("cpu"), dict(recipe or {}))  # fmt: skip
        result = result if result is not None else layer.assemble(source, ~removed)
        layer.result_fingerprint, layer.result_count = scene_fingerprint(result), len(result)
        return layer

    # ------------------------------------------------------------------ summaries
    @property
    def removed_count(self) -> int:
        return int(self.removed_rows.numel())

    @property
    def added_count(self) -> int:
        return len(self.added)

    def removed_mask(self) -> Tensor:
        """(source_count,) bool: the removed rows of the source."""
        mask = torch.zeros(self.source_count, dtype=torch.bool)
        mask[self.removed_rows] = True
        return mask

    # ------------------------------------------------------------------ applying
    def apply(self, scene: Gaussians, *, rebase: bool = False, check_result: bool = True,
              label: str = "the layer") -> Gaussians:  # fmt: skip
        """``scene`` with this edit: its rows less the removed ones, in order, then the added Gaussians at the
        scene's SH degree.

        Args:
            rebase: ``scene`` need not be the source: the removed rows are found in it by their digests (those
                no longer there are counted and logged) and the added Gaussians appended.
            check_result: on the source, the result must have the recorded fingerprint (a damaged layer fails).
            label: names the layer in messages.

        Raises:
            ConfigError: ``scene`` is not the source (without ``rebase``), or the result is not the recorded one.
        """
        fingerprint = scene_fingerprint(scene)
        if not rebase or fingerprint == self.source_fingerprint:
            self._check_source(scene, fingerprint, label)
            result = self.assemble(scene, ~self.removed_mask())
            if check_result and self.result_fingerprint and scene_fingerprint(result) != self.result_fingerprint:
                raise ConfigError(f"{label} does not give the scene it recorded on its source (a damaged or edited "
                                  "layer file); make the edit again")  # fmt: skip
            return result
        keep, missing = self.rebased_keep(scene)
        logger.info("%s rebased: %d of its %d removed rows found and removed, %d no longer there; %d added", label,
                    self.removed_count - missing, self.removed_count, missing, self.added_count)  # fmt: skip
        return self.assemble(scene, keep)

    def keep_in(self, scene: Gaussians) -> Tensor:
        """(N,) bool: the rows of ``scene`` this layer keeps (its source: all but the removed; another scene: all
        but those found by their digests)."""
        if len(scene) == self.source_count and scene_fingerprint(scene) == self.source_fingerprint:
            return ~self.removed_mask()
        return self.rebased_keep(scene)[0]

    def assemble(self, scene: Gaussians, keep: Tensor) -> Gaussians:
        """``scene``'s rows where ``keep`` (N,) bool, in order, then the added Gaussians at its SH degree."""
        added = self.added.with_sh_degree(scene.sh_degree).to(scene.device, scene.dtype)
        return Gaussians.concat([scene.subset(keep.to(scene.device)), added])

    def rebased_keep(self, scene: Gaussians) -> tuple[Tensor, int]:
        """((N,) bool rows of ``scene`` to keep, how many removed rows are not in it): each removed row is found
        by its digest (the first unclaimed row with it, so duplicates pair up in order)."""
        digests = row_digests(scene).numpy()
        order = np.argsort(digests, kind="stable")
        sorted_digests = digests[order]
        keep = np.ones(len(scene), dtype=bool)
        missing = 0
        wanted, counts = np.unique(self.removed_digests.numpy(), return_counts=True)
        for value, count in zip(wanted, counts):
            lo, hi = np.searchsorted(sorted_digests, value, "left"), np.searchsorted(sorted_digests, value, "right")
            found = order[lo:hi][:count]
            keep[found] = False
            missing += int(count - len(found))
        return torch.from_numpy(keep), missing

    def _check_source(self, scene: Gaussians, fingerprint: str, label: str) -> None:
        """``scene`` (whose fingerprint is ``fingerprint``) is the source, else a one-line ConfigError."""
        if len(scene) != self.source_count or fingerprint != self.source_fingerprint:
            raise ConfigError(f"{label} was made on a scene of {self.source_count} Gaussians (fingerprint "
                              f"{self.source_fingerprint[:12]}), not this one of {len(scene)} ({fingerprint[:12]}); "
                              "apply the layers in the order they were made, or pass --rebase")  # fmt: skip


def apply_layers(scene: Gaussians, layers: list[tuple[str, EditLayer]], *, rebase: bool = False) -> Gaussians:
    """``scene`` with each (name, layer) applied in order (each to the result of the ones before it).

    Raises:
        ConfigError: a layer made on another scene than the one before it gives (without ``rebase``).
    """
    for name, layer in layers:
        scene = layer.apply(scene, rebase=rebase, label=name)
    return scene


__all__ = ["LAYER_FORMAT", "EditLayer", "apply_layers", "row_digests"]
