"""Tiny Stable Diffusion / MVDream exports made at test time (both layouts; see gaussedit_onnx.export)."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("onnx")
pytest.importorskip("gaussedit_onnx")

from gaussedit_onnx.export import TinyPipeline, export_tiny_pipeline  # noqa: E402


@pytest.fixture(scope="session")
def tiny_export(tmp_path_factory: pytest.TempPathFactory):
    """Export on first use, keyed by the export options; shared by the whole session."""
    made: dict[tuple, TinyPipeline] = {}

    def get(**options) -> TinyPipeline:
        key = tuple(sorted(options.items(), key=lambda kv: kv[0]))
        if key not in made:
            folder = tmp_path_factory.mktemp("export")
            made[key] = export_tiny_pipeline(Path(folder) / "model", **options)
        return made[key]

    return get


@pytest.fixture(scope="module")
def cube_scene_file(tmp_path_factory: pytest.TempPathFactory):
    """The procedural cube on a ground plane (faces of 6 x 6, ground spacing 0.25) saved as a .ply: (scene, path)."""
    from gaussedit.io import save_scene
    from gaussedit.scene.procedural import cube_on_ground

    scene = cube_on_ground(face_resolution=6, ground_spacing=0.25)
    path = tmp_path_factory.mktemp("scene") / "scene.ply"
    save_scene(scene.gaussians, path)
    return scene, path
