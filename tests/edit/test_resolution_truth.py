"""One resolution truth (issue 20): a model whose resolution comes from its export runs at the render size of
its steps, and a model that runs at another size anyway gets one warning that says what it costs."""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

from gaussedit.edit.resolution import (
    follows_render_resolution,
    mismatch_warning,
    resolution_from_pipeline,
    with_render_resolution,
)


@dataclass
class FromExport:
    path: str = ""
    resolution: tuple[int, int] | None = None


@dataclass
class Fixed:
    resolution: tuple[int, int] = (64, 64)


class FakeRegistry:
    def spec(self, kind: str, name: str) -> Any:
        configs = {"from-export": FromExport, "fixed": Fixed}
        if name not in configs:
            raise KeyError(name)
        return SimpleNamespace(config=configs[name])


def test_a_model_from_the_export_follows_the_render_size() -> None:
    reg = FakeRegistry()
    params = {"model": "from-export", "model_params": {"path": "/m"}, "cfg_scale": 7.5}
    out = with_render_resolution(reg, params, (384, 256))  # (width, height)
    assert out["model_params"] == {"path": "/m", "resolution": [256, 384]}  # (height, width)
    assert params["model_params"] == {"path": "/m"}  # not modified
    assert out["cfg_scale"] == 7.5


def test_explicit_fixed_or_unknown_models_are_left_alone() -> None:
    reg = FakeRegistry()
    explicit = {"model": "from-export", "model_params": {"path": "/m", "resolution": [512, 512]}}
    assert with_render_resolution(reg, explicit, (256, 256)) == explicit
    assert not follows_render_resolution(reg, {"model": "fixed", "model_params": {}})
    assert not follows_render_resolution(reg, {"model": "nope", "model_params": {}})
    assert not follows_render_resolution(reg, {"name": "mock"})
    assert resolution_from_pipeline(reg, explicit) and not resolution_from_pipeline(reg, {"model": "fixed"})


def test_a_mismatch_names_its_cost_and_the_fix() -> None:
    guidance = SimpleNamespace(model=SimpleNamespace(resolution=(512, 512), name="sd-onnx:sd15"))
    message = mismatch_warning("guidance", guidance, (256, 256), "edit.resolution")
    assert message is not None
    assert "4.0x the pixels" in message and "edit.resolution = [512, 512]" in message
    assert "guidance.model_params.resolution = [256, 256]" in message
    smaller = mismatch_warning("guidance", guidance, (1024, 1024), "edit.resolution")
    assert "downsampled 4.0x" in smaller
    assert mismatch_warning("guidance", guidance, (512, 512), "edit.resolution") is None
    assert mismatch_warning("guidance", SimpleNamespace(), (64, 64), "edit.resolution") is None
