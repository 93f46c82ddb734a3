"""int8 dynamic quantization of the UNet (issue 20): a quantized export loads like any other, its agreement with
fp32 is measured and recorded, the model parameter quantizes once into the cache, and bad targets are refused."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from gaussedit.errors import ConfigError
from gaussedit_onnx import quantize as quantize_module
from gaussedit_onnx.models import OnnxModelConfig, load_onnx_model
from gaussedit_onnx.quantize import REPORT, QuantizeOptions, quantize_export


@pytest.mark.parametrize("layout", ["diffusers", "optimum"])
def test_quantized_export_loads_and_agrees_with_fp32(tiny_export, tmp_path: Path, layout: str) -> None:
    pipe = tiny_export(layout=layout)
    out = tmp_path / "int8"
    report = quantize_export(pipe.folder, out, QuantizeOptions(probe_latent=(8, 8)))
    assert report.quantized_nodes > 0
    recorded = json.loads((out / "unet" / REPORT).read_text())
    assert recorded["agreement"]["cosine"] == report.agreement["cosine"] > 0.99
    assert 0 < recorded["agreement"]["relative_error"] < 0.15
    assert recorded["options"]["op_types"] == ["MatMul"]
    assert (pipe.folder / "unet").exists() and sorted(p.name for p in (out / "tokenizer").iterdir())
    fp32 = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), intra_op_threads=1))
    int8 = load_onnx_model(OnnxModelConfig(path=str(out), intra_op_threads=1))
    g = torch.Generator().manual_seed(0)
    noisy, t = torch.randn(2, 4, 8, 8, generator=g), torch.tensor([100, 700])
    cond = fp32.text_encoder.encode(["a horse", ""])
    a, b = fp32.denoiser.predict_noise(noisy, t, cond), int8.denoiser.predict_noise(noisy, t, cond)
    assert torch.nn.functional.cosine_similarity(a.flatten(), b.flatten(), dim=0) > 0.99
    assert not torch.equal(a, b)  # it is really another graph


def test_model_parameter_quantizes_once_into_the_cache(tiny_export, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("GAUSSEDIT_CACHE_DIR", str(tmp_path / "cache"))
    pipe = tiny_export()
    config = OnnxModelConfig(path=str(pipe.folder), unet_quantization="int8", intra_op_threads=1)
    model = load_onnx_model(config)
    cached = list((tmp_path / "cache" / "quantized").iterdir())
    assert len(cached) == 1 and (cached[0] / REPORT).is_file()
    assert not [p for p in (tmp_path / "cache" / "quantized").iterdir() if p.name.startswith(".")]

    def no_second_time(*args, **kwargs):
        raise AssertionError("quantized again")

    monkeypatch.setattr(quantize_module, "quantize_unet", no_second_time)
    again = load_onnx_model(config)
    assert again.fingerprint == model.fingerprint == load_onnx_model(OnnxModelConfig(path=str(pipe.folder))).fingerprint


def test_a_used_target_is_refused_and_nothing_is_written(tiny_export, tmp_path: Path, capsys) -> None:
    pipe = tiny_export()
    used = tmp_path / "used"
    used.mkdir()
    (used / "keep.txt").write_text("mine")
    with pytest.raises(ConfigError, match="not an empty folder"):
        quantize_export(pipe.folder, used)
    assert [p.name for p in used.iterdir()] == ["keep.txt"]
    assert quantize_module.main([str(pipe.folder), str(used)]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert quantize_module.main([str(tmp_path / "missing"), str(tmp_path / "new")]) == 2
    assert not (tmp_path / "new").exists()


def test_a_tiny_encoder_over_an_int8_unet_is_cached_under_the_exports_own_fingerprint(
    tiny_export, tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setenv("GAUSSEDIT_CACHE_DIR", str(tmp_path / "cache"))
    pipe = tiny_export()
    plain = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_gradient="tiny"))
    int8 = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_gradient="tiny", unet_quantization="int8"))
    assert int8.codec.fingerprint == plain.codec.fingerprint == plain.fingerprint
    assert int8.codec.cache_key("scene") == plain.codec.cache_key("scene")
