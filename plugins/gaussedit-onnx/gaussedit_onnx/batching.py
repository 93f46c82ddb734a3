"""Calls in chunks of rows: static batch axes, and chunks sized from the memory available.

* :func:`run_in_batches` concatenates a callee's output over chunks of at most ``size`` rows, padding the last
  chunk of a static batch by repeating its last row (:func:`padded`) and dropping the pad.
* :class:`RowBudget` decides how many rows one call of a large graph (a full-size UNet: ~1.5 GiB of activations
  per 64² latent row in onnxruntime) may take: a fixed number when the user set one, else as many as fit in the
  memory budget, from the per-row cost **measured** on the first call of each input shape (that call runs one
  row alone; its resident-set growth is the cost, never less than the graph's own estimate from its shapes when
one is given: the kernel's counters miss memory an allocator reuses). The budget is ``budget_bytes`` when given, else
  ``fraction`` (a third) of the memory available at the call (:func:`gaussedit.memory.available_memory`), so a
  run adapts to what else the machine holds and leaves room for the other model and the backward. On a CPU a
  call is also capped at ``call_cap_bytes`` (2 GiB) of activations: rows beyond that buy no speed there (one
  64² UNet row already keeps every core busy; measured: 2 rows in one call 38 s, in two calls 32 s), only
  memory; a GPU provider lifts the cap.

Chunking changes no values: each row's output depends on that row alone (diffusion UNets, VAEs and text
encoders have no cross-row ops), so any chunk size gives the same bytes.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Callable, Hashable, Sequence

import torch
from torch import Tensor

from gaussedit.memory import GIB, available_memory, gib, measure_peak

logger = logging.getLogger(__name__)

DEFAULT_FRACTION = 1 / 3
"""Share of the available memory one model call may use when no budget is given."""

CPU_CALL_CAP = 2 * 2**30
"""Activations per call on a CPU beyond which more rows per call buy no speed (see the module docstring)."""

MIN_ROW_COST = 16 * 2**20
"""Floor of a measured per-row cost (a tiny graph's growth can read as 0: noise, page reuse)."""


def call_cap(providers: Sequence[str]) -> int | None:
    """The per-call activation cap for these onnxruntime providers: :data:`CPU_CALL_CAP` when the CPU runs the
    graph, none when a GPU provider comes first."""
    return None if providers and providers[0] != "CPUExecutionProvider" else CPU_CALL_CAP


def padded(x: Tensor, pad: int) -> Tensor:
    """``x`` with its last row repeated ``pad`` more times along axis 0."""
    return torch.cat([x, x[-1:].expand(pad, *x.shape[1:])]) if pad else x


def run_in_batches(
    rows: int, size: int | None, run: Callable[[slice, int], Tensor], *, static: bool = True
) -> Tensor:
    """Concatenate ``run(rows_slice, pad)`` over chunks of at most ``size`` rows (all rows when None).

    ``pad`` is how many rows the callee must append (repeating its last row) to fill a static batch of ``size``
    (always 0 when ``static`` is false: a dynamic axis in chunks); it returns the chunk's output including them,
    and the padding is dropped here.
    """
    if size is None or size == rows:
        return run(slice(0, rows), 0)
    outs = []
    for start in range(0, rows, size):
        stop = min(start + size, rows)
        pad = size - (stop - start) if static else 0
        outs.append(run(slice(start, stop), pad)[: stop - start])
    return torch.cat(outs)


def run_in_chunks(rows: int, size: int, run: Callable[[slice], Tensor]) -> Tensor:
    """Concatenate ``run(rows_slice)`` over chunks of at most ``size`` rows of a dynamic batch (no padding)."""
    if size >= rows:
        return run(slice(0, rows))
    return torch.cat([run(slice(s, min(s + size, rows))) for s in range(0, rows, size)])


@dataclass
class RowBudget:
    """Rows per call of one graph: fixed, or from the measured per-row cost and the memory budget.

    Args:
        label: for log lines ("unet/model.onnx").
        fixed: rows per call set by the user (None: automatic).
        budget_bytes: memory the calls may use beyond what is resident (None: ``fraction`` of the available).
        fraction: share of the available memory used when ``budget_bytes`` is None.
        call_cap_bytes: most activations per call (None: no cap; GPU providers).
        estimate: input-shape key -> bytes per row from the graph's shapes (a floor under the measurement, which
            reads low where an allocator reuses memory already resident; None: the measurement alone).

    Attributes:
        row_cost: input-shape key -> measured bytes per row.
    """

    label: str
    fixed: int | None = None
    budget_bytes: int | None = None
    fraction: float = DEFAULT_FRACTION
    call_cap_bytes: int | None = CPU_CALL_CAP
    estimate: Callable[[Hashable], int] | None = None
    row_cost: dict[Hashable, int] = field(default_factory=dict)

    def budget(self) -> int:
        """The bytes one call may use now (the budget, within the per-call cap)."""
        budget = int(self.budget_bytes) if self.budget_bytes is not None else int(available_memory() * self.fraction)
        return min(budget, self.call_cap_bytes) if self.call_cap_bytes is not None else budget

    def rows_for(self, key: Hashable) -> int | None:
        """Rows per call for inputs of shape ``key`` (None: not measured yet, or the whole batch when fixed)."""
        if self.fixed is not None:
            return self.fixed
        cost = self.row_cost.get(key)
        if cost is None:
            return None
        return max(1, self.budget() // cost)

    def _estimated(self, key: Hashable) -> int:
        if self.estimate is None:
            return 0
        try:
            return max(0, int(self.estimate(key)))
        except Exception as exc:  # an estimate only: the measurement stands alone
            logger.debug("%s: no shape estimate at %s (%s)", self.label, key, exc)
            return 0

    def run(self, rows: int, key: Hashable, run: Callable[[slice], Tensor]) -> Tensor:
        """``run`` over all ``rows`` in chunks this budget allows; the first call of a new ``key`` measures."""
        size = self.rows_for(key)
        if size is not None:
            return run_in_chunks(rows, size, run)
        with measure_peak() as window:
            first = run(slice(0, 1))
        estimated = self._estimated(key)
        cost = max(window.growth, estimated, MIN_ROW_COST)
        self.row_cost[key] = cost
        size = max(1, self.budget() // cost)
        logger.info(
            "%s: %.2f GiB of activations per row at %s (measured %.2f, estimated from the shapes %.2f); %d row(s) "
            "per call in a budget of %.1f GiB",
            self.label, cost / GIB, key, window.growth / GIB, estimated / GIB, size, gib(self.budget()),
        )  # fmt: skip
        if rows == 1:
            return first
        rest = run_in_chunks(rows - 1, size, lambda s: run(slice(s.start + 1, s.stop + 1)))
        return torch.cat([first, rest])
