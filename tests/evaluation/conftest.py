"""Fixtures of the evaluation tests: the procedural cube scene and a copy with the cube recoloured red, on disk."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from gaussedit.io import save_scene
from gaussedit.scene.procedural import cube_on_ground

RED = (1.0, 0.0, 0.0)


@pytest.fixture(scope="session")
def cube_scenes(tmp_path_factory) -> dict[str, Path | str]:
    """The demo cube scene (blue cube) and the same scene with the cube recoloured red, as .ply files."""
    folder = tmp_path_factory.mktemp("cube_scenes")
    blue = cube_on_ground()
    red = cube_on_ground(cube_rgb=RED)
    assert torch.equal(blue.gaussians.means, red.gaussians.means)  # same geometry, other colour
    save_scene(blue.gaussians, folder / "blue.ply")
    save_scene(red.gaussians, folder / "red.ply")
    return {"blue": folder / "blue.ply", "red": folder / "red.ply", "roi": blue.roi_spec}
