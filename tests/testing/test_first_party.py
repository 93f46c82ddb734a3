"""Every first-party component passes the conformance kit (core, and the cpu / onnx / gsplat plugins)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from gaussedit.concepts.concept import Concept
from gaussedit.concepts.files import save_concept
from gaussedit.testing import check_component, check_concept, check_encoder, check_model, check_renderer

SHAPE = {"resolution": [16, 16], "num_points": 256}
"""Tiny mock-shape parameters (the edit check renders 32 px and resizes to the model)."""

RANDOM = {"resolution": [16, 16], "channels": 8}

CORE = [
    ("renderer", "torch", {}),
    ("guidance", "sds", {"model": "mock-shape", "model_params": SHAPE, "cfg_scale": 1.0}),
    ("guidance", "sds", {"model": "mock-random", "model_params": RANDOM}),
    ("model", "mock-shape", SHAPE),
    ("model", "mock-janus", SHAPE),
    ("model", "mock-multiview", SHAPE),
    ("model", "mock-random", RANDOM),
    ("model", "mock-random", {**RANDOM, "latent": True}),
    ("model", "mock-concept", {"resolution": [16, 16]}),
    ("sampler", "ddpm", {}),
    ("sampler", "ddim", {}),
    ("refiner", "sdedit", {"model": "mock-shape", "model_params": SHAPE, "steps": 4, "cfg_scale": 1.0}),
    ("refiner", "sdedit", {"model": "mock-random", "model_params": RANDOM, "steps": 4, "sampler": "ddpm"}),
    ("view_sampler", "orbit", {}),
    ("view_sampler", "ring", {}),
    ("encoder", "mock-clip", {}),
    ("encoder", "mock-dino", {}),
]


@pytest.mark.parametrize(("kind", "name", "params"), CORE, ids=[f"{k}-{n}-{i}" for i, (k, n, _) in enumerate(CORE)])
def test_core_component_passes(kind, name, params, gaussedit_registry):
    report = check_component(kind, name, params, registry=gaussedit_registry)
    assert report.kind == kind and report.name == name
    assert {"config-rejects-unknown-key", "build-leaves-global-rng", "build-deterministic"} <= set(report.checks)
    if kind in ("model", "guidance"):
        assert "edit" in report.checks


def test_file_concept_passes(tmp_path: Path, gaussedit_registry):
    rows = torch.linspace(-1, 1, 32).reshape(2, 16)
    path = save_concept(Concept(token="<v1>", embedding=rows, category="horse"), tmp_path / "v1.safetensors")
    report = check_concept("file", {"path": str(path)}, registry=gaussedit_registry)
    assert "build-deterministic" in report.checks


def test_cpu_renderer_passes(gaussedit_registry):
    pytest.importorskip("gaussedit_cpu")
    report = check_renderer("cpu", registry=gaussedit_registry)
    assert "gradients" in report.checks and "render-background" in report.checks


def test_gsplat_renderer_passes(gaussedit_registry):
    pytest.importorskip("gaussedit_gsplat")
    if not torch.cuda.is_available():
        pytest.skip("gsplat needs a CUDA GPU")
    check_renderer("gsplat", registry=gaussedit_registry)


@pytest.fixture(scope="module")
def onnx_exports(tmp_path_factory):
    """Tiny SD, MVDream, CLIP and DINOv2 exports, each made on first use (once per module and worker)."""
    pytest.importorskip("onnx")
    export = pytest.importorskip("gaussedit_onnx.export")
    tiny = pytest.importorskip("gaussedit_onnx.tiny_encoders")
    makers = {
        "sd-onnx": lambda root: export.export_tiny_pipeline(root, resolution=32),
        "mvdream-onnx": lambda root: export.export_tiny_pipeline(root, multiview=True, resolution=32),
        "clip-onnx": tiny.export_tiny_clip,
        "dino-onnx": tiny.export_tiny_dino,
    }
    made: dict[str, Path] = {}

    def get(name: str) -> Path:
        if name not in made:
            made[name] = makers[name](Path(tmp_path_factory.mktemp(name)) / "export").folder
        return made[name]

    return get


@pytest.mark.parametrize("name", ["sd-onnx", "mvdream-onnx"])
def test_onnx_models_pass(name, onnx_exports, gaussedit_registry):
    report = check_model(name, {"path": str(onnx_exports(name)), "intra_op_threads": 1}, registry=gaussedit_registry)
    assert {"codec-gradient", "sds-backward", "edit"} <= set(report.checks)


@pytest.mark.parametrize("name", ["clip-onnx", "dino-onnx"])
def test_onnx_encoders_pass(name, onnx_exports, gaussedit_registry):
    report = check_encoder(name, {"path": str(onnx_exports(name)), "intra_op_threads": 1}, registry=gaussedit_registry)
    assert ("embed-texts" if name == "clip-onnx" else "embed-texts-refused") in report.checks
