"""Conformance checks: one call per component tells a plugin author whether it keeps the protocol's contract.

>>> from gaussedit.testing import check_model                     # doctest: +SKIP
>>> check_model("example-flat-color")                              # an installed entry point, by name
>>> check_model(SPEC, {"color": [1.0, 0.0, 0.0]})                  # or the ComponentSpec object itself

Each ``check_*`` builds the component through its spec (``spec.build(validated_config, BuildContext(...))``),
then calls it on tiny seeded inputs and asserts the contract of its protocol (:mod:`gaussedit.protocols`):
shapes, dtypes, finite outputs, gradients where promised, same seed -> same bytes, the global RNG untouched,
strict config validation, and, for models and guidance, a 2-iteration in-memory edit of the ``mock`` pipeline with
the component swapped in. The first broken rule raises :class:`ConformanceError` (an ``AssertionError``, so
pytest shows it as a test failure) with one line: which check failed and what to fix. On success a
:class:`ConformanceReport` lists the checks that ran. See ``docs/testing-plugins.md``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from gaussedit.registry import ComponentSpec
from gaussedit.testing.checker import ConformanceReport
from gaussedit.testing.image_checks import check_concept, check_encoder, check_refiner
from gaussedit.testing.model_checks import check_guidance, check_model
from gaussedit.testing.scene_checks import check_renderer, check_sampler, check_view_sampler
from gaussedit.testing.segment_check import check_segmenter
from gaussedit.testing.stage_check import check_stage

CHECKS: dict[str, Callable[..., ConformanceReport]] = {
    "model": check_model,
    "guidance": check_guidance,
    "renderer": check_renderer,
    "sampler": check_sampler,
    "refiner": check_refiner,
    "view_sampler": check_view_sampler,
    "encoder": check_encoder,
    "concept": check_concept,
    "stage": check_stage,
    "segmenter": check_segmenter,
}
"""Component kind -> its check."""


def check_component(kind: str, spec_or_name: ComponentSpec | str, params: Mapping[str, Any] | None = None,
                    **kwargs: Any) -> ConformanceReport:  # fmt: skip
    """The check of ``kind`` (one of :data:`CHECKS`)."""
    if kind not in CHECKS:
        raise ValueError(f"unknown component kind {kind!r}; expected one of {', '.join(sorted(CHECKS))}")
    return CHECKS[kind](spec_or_name, params, **kwargs)
