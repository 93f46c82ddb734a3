"""The kit's helpers and the pytest plugin's fixtures."""

from __future__ import annotations

import ast
from pathlib import Path

import torch

import gaussedit.testing
from gaussedit.cameras import Cameras
from gaussedit.edit import EditEngine, EditPipelineConfig
from gaussedit.registry import Registry
from gaussedit.testing import demo_scene, make_cameras, tiny_edit_config


def test_make_cameras_is_seeded_and_leaves_the_global_rng():
    state = torch.random.get_rng_state()
    a, b, c = make_cameras(3, 16, seed=1), make_cameras(3, 16, seed=1), make_cameras(3, 16, seed=2)
    assert torch.equal(state, torch.random.get_rng_state())
    assert isinstance(a, Cameras) and len(a) == 3 and (a.width, a.height) == (16, 16)
    assert torch.equal(a.viewmats, b.viewmats) and not torch.equal(a.viewmats, c.viewmats)
    z = (a.viewmats[:, :3, :3] @ torch.zeros(3) + a.viewmats[:, :3, 3])[:, 2]
    assert bool((z > 0).all())  # the origin is in front of every camera


def test_demo_scene_small_is_cached():
    scene = demo_scene()
    assert scene is demo_scene(small=True) and len(scene.gaussians.means) == 616 and scene.roi_spec


def test_tiny_edit_config_is_tiny_and_overridable():
    config = tiny_edit_config("mock", "edit.p_local=1.0", iterations=3)
    assert isinstance(config, EditPipelineConfig)
    assert config.edit.iterations == 3 and config.edit.p_local == 1.0 and list(config.edit.resolution) == [32, 32]
    assert config.guidance.params["model_params"]["num_points"] == 1024
    concept = tiny_edit_config("mock-concept", iterations=2)  # pipelines without mock-shape keys validate too
    assert "num_points" not in concept.guidance.params["model_params"]


def test_fixtures_of_the_pytest_plugin(gaussedit_registry, gaussedit_cameras, gaussedit_demo_scene,
                                       gaussedit_tiny_config):  # fmt: skip
    assert isinstance(gaussedit_registry, Registry) and "torch" in gaussedit_registry.names("renderer")
    assert len(gaussedit_cameras) == 4 and gaussedit_cameras.width == 32
    config = gaussedit_tiny_config("mock", iterations=2)
    result = EditEngine(gaussedit_demo_scene.gaussians, config, registry=gaussedit_registry).run()
    assert bool(torch.isfinite(result.edited.means).all())


def test_plugin_is_registered_and_the_kit_imports_no_pytest():
    from importlib.metadata import entry_points

    assert any(ep.value == "gaussedit.testing.pytest_plugin" for ep in entry_points(group="pytest11"))
    for path in Path(gaussedit.testing.__file__).parent.glob("*.py"):
        if path.name == "pytest_plugin.py":
            continue
        imported = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module:
                imported.add(node.module.split(".")[0])
        assert "pytest" not in imported, path.name
