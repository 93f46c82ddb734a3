"""The numerical guard of the optimisation loops: NaN and infinity stop a run at the step that produced them.

A non-finite loss, gradient or parameter never reaches a checkpoint or an output. Each iteration of stage 2 (and
stage 3) is checked at three points, and the first failure raises :class:`NonFiniteError`, one line naming the
step, the stage and the component that produced the value::

    step 12 of stage 2 (optimisation): the guidance 'sds' (model 'mock-shape') returned a non-finite loss_sds (nan)
    step 40 of stage 2 (optimisation): the renderer 'cpu' produced a non-finite gradient of means (3 of 4096 rows)
    step 7 of stage 2 (optimisation): the Adam step made opacity_logits non-finite (12 of 4096 rows, edit.lr.opacity)

1. **losses** (:meth:`NumericalGuard.check_losses`): every ``loss_*`` term the guidance returned.
2. **gradients** (:meth:`NumericalGuard.watch_images` + :meth:`NumericalGuard.check_gradients`): a backward hook
   on the rendered images records whether the guidance's image gradient is finite, so a non-finite parameter
   gradient is blamed on the guidance when its image gradient already was, and on the renderer otherwise.
3. **parameters** (:meth:`NumericalGuard.check_parameters`): after the optimiser step (a learning rate too large).

The failure policy (:mod:`gaussedit.edit.failures`) then keeps the last good checkpoint (no checkpoint is written
of a state whose parameters are non-finite), writes ``report.json`` with ``"status": "failed"``, and the CLI exits
with code 2. All checks run on the loop's device and synchronise once per check.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from gaussedit.errors import GaussEditError


class NonFiniteError(GaussEditError):
    """A loss, gradient or parameter of an optimisation loop became NaN or infinite."""


def describe_component(role: str, ref: Any) -> str:
    """``"the guidance 'sds' (model 'mock-shape')"`` for a component reference (``.name``, ``.params``)."""
    model = (getattr(ref, "params", None) or {}).get("model")
    return f"the {role} {ref.name!r}" + (f" (model {model!r})" if isinstance(model, str) else "")


def _count_bad(t: Tensor) -> tuple[int, int]:
    """(rows with a non-finite value, rows) of ``t`` (rows along dim 0; a scalar is one row)."""
    bad = ~torch.isfinite(t.detach())
    rows = bad.reshape(bad.shape[0], -1).any(dim=1) if bad.ndim > 1 else bad.reshape(-1)
    return int(rows.sum()), int(rows.numel())


def _all_finite(tensors: list[Tensor]) -> bool:
    """Whether every tensor is finite, with a single device synchronisation.

    A sum reads each tensor once and is finite only when every element is (a NaN or an infinity makes it
    non-finite); only when some sum is not (a NaN, an infinity, or finite values whose sum overflows) are the
    elements checked one by one.
    """
    if not tensors:
        return True
    sums = torch.stack([t.detach().sum(dtype=torch.float32) for t in tensors])
    if bool(torch.isfinite(sums).all()):
        return True
    return bool(torch.stack([torch.isfinite(t.detach()).all() for t in tensors]).all())


@dataclass
class NumericalGuard:
    """The checks of one optimisation loop.

    Attributes:
        stage: the stage as it reads in messages ("stage 2 (optimisation)", "stage 3 (refinement)").
        renderer: the renderer's description ("the renderer 'cpu'").
        producers: who computes the losses, by the plan's guidance key ("primary", "regularizer") ->
            description ("the guidance 'sds' (model 'mock-shape')").
        lr_keys: parameter name -> the config key of its learning rate, named when an Adam step fails.
    """

    stage: str
    renderer: str
    producers: Mapping[str, str] = field(default_factory=dict)
    lr_keys: Mapping[str, str] = field(default_factory=dict)
    _image_grad_finite: bool = field(default=True, init=False, repr=False)
    _image_producer: str = field(default="the guidance", init=False, repr=False)

    @classmethod
    def for_pipeline(cls, config: Any, stage: str, lr_prefix: str, lr_keys: Mapping[str, str]) -> NumericalGuard:
        """The guard of a loop of an edit pipeline ``config`` (an EditPipelineConfig): its renderer, guidance and
        regulariser named from the config; ``lr_keys`` maps parameter names to their ``lr`` field names."""
        producers = {"primary": describe_component("guidance", config.guidance)}
        if config.regularizer is not None:
            producers["regularizer"] = describe_component("regularizer", config.regularizer)
        return cls(stage, describe_component("renderer", config.renderer), producers,
                   {name: f"{lr_prefix}.{key}" for name, key in lr_keys.items()})  # fmt: skip

    def producer(self, which: str) -> str:
        return self.producers.get(which, f"the {which} guidance")

    def _fail(self, step: int, what: str) -> NonFiniteError:
        return NonFiniteError(f"step {step} of {self.stage}: {what}; the run stopped and its last good checkpoint "
                              "is kept (lower the learning rates, or check the component named)")  # fmt: skip

    def check_losses(self, step: int, terms: Mapping[str, Tensor], which: str = "primary") -> None:
        """Raise when a ``loss_*`` term of ``terms`` is not finite; ``step`` is 1-based, ``which`` the plan's
        guidance key (see :attr:`producers`)."""
        producer = self.producer(which)
        losses = {k: v for k, v in terms.items() if k.startswith("loss_") and isinstance(v, Tensor)}
        if _all_finite(list(losses.values())):
            return
        for name, value in losses.items():
            if not bool(torch.isfinite(value.detach()).all()):
                shown = f"{float(value.detach().reshape(-1)[0])}" if value.numel() == 1 else "non-finite values"
                raise self._fail(step, f"{producer} returned a non-finite {name} ({shown})")

    def watch_images(self, images: Tensor, which: str = "primary") -> None:
        """Record, during the coming backward pass, whether the gradient reaching ``images`` (C, H, W, 3) from
        the guidance ``which`` is finite."""
        self._image_grad_finite = True
        self._image_producer = self.producer(which)
        if images.requires_grad:

            def record(grad: Tensor) -> None:
                self._image_grad_finite = _all_finite([grad])

            images.register_hook(record)

    def check_gradients(self, step: int, params: Mapping[str, Tensor]) -> None:
        """Raise when a gradient of ``params`` (name -> leaf tensor) is not finite, blaming the guidance when its
        image gradient already was (see :meth:`watch_images`), else the renderer."""
        grads = {name: p.grad for name, p in params.items() if p.grad is not None}
        if _all_finite(list(grads.values())):
            return
        producer = self.renderer if self._image_grad_finite else self._image_producer
        for name, grad in grads.items():
            bad, rows = _count_bad(grad)
            if bad:
                raise self._fail(step, f"{producer} produced a non-finite gradient of {name} ({bad} of {rows} rows)")

    def check_parameters(self, step: int, params: Mapping[str, Tensor]) -> None:
        """Raise when an optimiser step left a parameter of ``params`` non-finite (naming its learning rate)."""
        if _all_finite(list(params.values())):
            return
        for name, value in params.items():
            bad, rows = _count_bad(value)
            if bad:
                lr = f", {self.lr_keys[name]}" if name in self.lr_keys else ""
                raise self._fail(step, f"the Adam step made {name} non-finite ({bad} of {rows} rows{lr})")

    def check_values(self, step: int, name: str, value: Tensor, producer: str) -> None:
        """Raise when ``value`` (any tensor another component made, e.g. refinement targets) is not finite."""
        if not _all_finite([value]):
            bad, rows = _count_bad(value)
            raise self._fail(step, f"{producer} produced non-finite {name} ({bad} of {rows})")
