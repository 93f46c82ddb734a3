"""The ``gaussedit`` pytest plugin (entry point ``pytest11``): fixtures for plugin tests.

Installed with gaussedit, so any test suite can use them without a conftest. Nothing is autouse and nothing is
imported until a fixture is requested:

* ``gaussedit_registry``: a :class:`~gaussedit.registry.Registry` of the installed plugins (one per session);
* ``gaussedit_cameras``: :func:`gaussedit.testing.make_cameras` (4 cameras of 32 px, seed 0);
* ``gaussedit_demo_scene``: the small demo scene (:func:`gaussedit.testing.demo_scene`, 616 Gaussians + ROI);
* ``gaussedit_tiny_config``: a factory, ``gaussedit_tiny_config("mock", "edit.p_local=1.0", iterations=3)``
  returns a validated tiny :class:`~gaussedit.edit.EditPipelineConfig` (:func:`gaussedit.testing.tiny_edit_config`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest


@pytest.fixture(scope="session")
def gaussedit_registry() -> Any:
    """A Registry of every installed gaussedit plugin (shared by the session; do not mutate it)."""
    from gaussedit.registry import Registry

    return Registry()


@pytest.fixture
def gaussedit_cameras() -> Any:
    """Four 32 x 32 cameras looking at the origin from radius 3 (seeded; the same bytes every time)."""
    from gaussedit.testing import make_cameras

    return make_cameras()


@pytest.fixture(scope="session")
def gaussedit_demo_scene() -> Any:
    """The small demo scene (a cube on a coarse ground, 616 Gaussians): ``.gaussians`` and ``.roi_spec``."""
    from gaussedit.testing import demo_scene

    return demo_scene(small=True)


@pytest.fixture
def gaussedit_tiny_config() -> Callable[..., Any]:
    """Factory ``(pipeline="mock", *overrides, iterations=4, prompt=..., seed=0, roi=None)`` -> a tiny edit config
    for the small demo scene."""
    from gaussedit.testing import tiny_edit_config

    return tiny_edit_config
