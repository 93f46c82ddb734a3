"""A test kit for gaussedit plugins: tiny fixtures and one-line conformance checks per component kind.

>>> from gaussedit.testing import check_model, check_renderer        # doctest: +SKIP
>>> check_model("example-flat-color")                                 # raises ConformanceError on a broken rule
>>> check_renderer(MY_SPEC, {"tile_size": 8})

Importable without pytest; the pytest fixtures live in :mod:`gaussedit.testing.pytest_plugin` (registered as the
``gaussedit`` pytest plugin). See ``docs/testing-plugins.md``.
"""

from __future__ import annotations

from gaussedit.testing.checker import ConformanceError, ConformanceReport, registry_with
from gaussedit.testing.conformance import (
    CHECKS,
    check_component,
    check_concept,
    check_encoder,
    check_guidance,
    check_model,
    check_refiner,
    check_renderer,
    check_sampler,
    check_segmenter,
    check_view_sampler,
)
from gaussedit.testing.distributions import pip_install, write_distribution
from gaussedit.testing.fixtures import (
    demo_scene,
    make_cameras,
    random_images,
    scene_context,
    shrink_pipeline,
    tiny_edit_config,
    tiny_edit_mapping,
)
from gaussedit.testing.stage_check import check_stage

__all__ = [
    "CHECKS",
    "ConformanceError",
    "ConformanceReport",
    "check_component",
    "check_concept",
    "check_encoder",
    "check_guidance",
    "check_model",
    "check_refiner",
    "check_renderer",
    "check_sampler",
    "check_segmenter",
    "check_stage",
    "check_view_sampler",
    "demo_scene",
    "make_cameras",
    "pip_install",
    "random_images",
    "registry_with",
    "scene_context",
    "shrink_pipeline",
    "tiny_edit_config",
    "tiny_edit_mapping",
    "write_distribution",
]
