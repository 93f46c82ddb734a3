"""vae_gradient = "tiny" (issue 20): TAESD's encoder loaded from its published layouts or from ONNX, distilled
from the model's own VAE on the scene's renders (deterministic, cached), its agreement reported, and an edit with
it resuming to the same bytes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import save_file

from gaussedit.cli.main import main
from gaussedit.errors import ConfigError
from gaussedit_onnx.export import export_module
from gaussedit_onnx.models import OnnxModelConfig, load_onnx_model
from gaussedit_onnx.tiny_vae import DistillOptions, TinyCodec, TinyEncoder, distill_tiny_encoder, load_tiny_encoder

QUICK = {"steps": 20, "crops": 16, "batch": 4, "crop": 32, "width": 8}


def _encoder() -> TinyEncoder:
    torch.manual_seed(0)
    return TinyEncoder(latent_channels=4, width=16).eval()


def test_tiny_encoder_shapes_and_range_convention() -> None:
    enc = _encoder()
    x = torch.rand(2, 3, 48, 64) * 2 - 1
    assert enc(x).shape == (2, 4, 6, 8)
    assert torch.equal(enc(x), enc.layers((x + 1) / 2))  # TAESD's [0, 1] inside
    assert len(enc.layers) == 15


@pytest.mark.parametrize("prefix", ["", "encoder.layers."])
def test_taesd_and_autoencoder_tiny_weights_load(tmp_path: Path, prefix: str) -> None:
    enc = _encoder()
    state = {f"{prefix}{k.removeprefix('layers.')}": v for k, v in enc.state_dict().items()}
    if prefix:
        state["decoder.layers.0.weight"] = torch.zeros(1)  # AutoencoderTiny's decoder: ignored
    path = tmp_path / "diffusion_pytorch_model.safetensors"
    save_file(state, str(path))
    x = torch.rand(1, 3, 32, 32) * 2 - 1
    for source in (path, tmp_path):
        loaded = load_tiny_encoder(source)
        assert torch.equal(loaded(x), enc(x))
        assert not any(p.requires_grad for p in loaded.parameters())


def test_onnx_tiny_encoder_runs_through_the_twin(tmp_path: Path) -> None:
    enc = _encoder()
    path = export_module(enc, [torch.rand(1, 3, 32, 32)], tmp_path / "tiny" / "model.onnx", input_names=["sample"],
                         output_names=["latents"], dynamic_axes={"sample": {0: "b", 2: "h", 3: "w"}})  # fmt: skip
    loaded = load_tiny_encoder(path.parent)
    x = (torch.rand(2, 3, 40, 48) * 2 - 1).requires_grad_(True)
    torch.testing.assert_close(loaded(x), enc(x), rtol=1e-5, atol=1e-6)
    loaded(x).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_bad_tiny_encoder_files_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="does not exist"):
        load_tiny_encoder(tmp_path / "missing.safetensors")
    (tmp_path / "taesd_encoder.pth").write_bytes(b"\x80\x04pickle")
    with pytest.raises(ConfigError, match="no pickles"):
        load_tiny_encoder(tmp_path / "taesd_encoder.pth")
    save_file({"conv.weight": torch.zeros(1)}, str(tmp_path / "other.safetensors"))
    with pytest.raises(ConfigError, match="no TAESD encoder weights"):
        load_tiny_encoder(tmp_path / "other.safetensors")
    with pytest.raises(ConfigError, match="multiple of 8"):
        DistillOptions(crop=30)


def test_distillation_is_deterministic_and_learns_the_teacher() -> None:
    torch.manual_seed(7)
    teacher = TinyEncoder(4, 16).eval()
    images = torch.rand(4, 3, 64, 64, generator=torch.Generator().manual_seed(3)) * 2 - 1
    options = DistillOptions(steps=60, crops=32, batch=8, crop=32, width=16, lr=3e-3)
    a = distill_tiny_encoder(teacher, images, 4, options)
    b = distill_tiny_encoder(teacher, images, 4, options)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    torch.manual_seed(0)
    untrained = TinyEncoder(4, 16)
    with torch.no_grad():
        target = teacher(images)
        assert (a(images) - target).norm() < 0.8 * (untrained(images) - target).norm()


def test_adapted_codec_is_cached_by_export_and_scene(tiny_export, tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("GAUSSEDIT_CACHE_DIR", str(tmp_path / "cache"))
    pipe = tiny_export()
    config = OnnxModelConfig(path=str(pipe.folder), vae_gradient="tiny", tiny_distill=QUICK)
    model = load_onnx_model(config)
    assert isinstance(model.codec, TinyCodec)
    images = torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(0)) * 2 - 1
    figures = model.codec.adapt_to_scene(images, "scene-a")
    assert figures["cached"] is False and figures["distill_seconds"] is not None
    assert 0 <= figures["latent_error"] and -1 <= figures["gradient_cosine"] <= 1
    again = load_onnx_model(config)
    assert again.codec.adapt_to_scene(images, "scene-a")["cached"] is True
    x = images.clone()
    assert torch.equal(again.codec.encode(x), model.codec.encode(x))
    assert load_onnx_model(config).codec.adapt_to_scene(images, "scene-b")["cached"] is False
    assert len(list((tmp_path / "cache" / "tiny_encoders").glob("*.safetensors"))) == 2


def test_exact_values_take_the_real_latents_and_the_tiny_gradient(tiny_export) -> None:
    pipe = tiny_export()
    tiny = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_gradient="tiny", tiny_distill=QUICK))
    exact = load_onnx_model(
        OnnxModelConfig(path=str(pipe.folder), vae_gradient="tiny", tiny_values="exact", tiny_distill=QUICK)
    )
    twin = load_onnx_model(OnnxModelConfig(path=str(pipe.folder)))
    images = torch.rand(3, 3, 32, 32, generator=torch.Generator().manual_seed(0)) * 2 - 1
    for model in (tiny, exact):
        model.codec.adapt_to_scene(images, "s")
    x = images[:2].clone().requires_grad_(True)
    z = exact.codec.encode(x)
    torch.testing.assert_close(z.detach(), twin.codec.encode(images[:2]), rtol=1e-4, atol=1e-5)
    z.sum().backward()
    y = images[:2].clone().requires_grad_(True)
    tiny.codec.encode(y).sum().backward()
    assert torch.equal(x.grad, y.grad)


@pytest.mark.slow
def test_edit_with_a_distilled_tiny_encoder_reports_it_and_resumes_to_the_same_bytes(
    tiny_export, tmp_path: Path, monkeypatch, capsys
) -> None:
    from gaussedit.io import save_scene
    from gaussedit.scene.procedural import cube_on_ground

    monkeypatch.setenv("GAUSSEDIT_CACHE_DIR", str(tmp_path / "cache"))
    scene = cube_on_ground(face_resolution=6, ground_spacing=0.25)
    path = tmp_path / "scene.ply"
    save_scene(scene.gaussians, path)
    sd, mv = tiny_export(), tiny_export(layout="diffusers", multiview=True)
    sets = ["edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32", "init.num_points=200",
            "regularizer_views.width=64", "regularizer_views.height=64", "edit.regularizer.resolution=[64, 64]",
            "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.checkpoint_every=2",
            "edit.timesteps.milestones=[2]", f"guidance.model_params.path={str(sd.folder)!r}",
            f"regularizer.model_params.path={str(mv.folder)!r}", "regularizer.model_params.resolution=[64, 64]",
            "guidance.model_params.vae_gradient='tiny'", "guidance.model_params.intra_op_threads=1",
            "regularizer.model_params.intra_op_threads=1",
            *[f"guidance.model_params.tiny_distill.{k}={v}" for k, v in QUICK.items()]]  # fmt: skip

    def edit(out: Path, *extra: str) -> int:
        args = ["--quiet", "edit", str(path), "--config", "sd-mvdream", "--roi", scene.roi_spec, "--prompt", "a horse",
                "--iterations", "4", "--seed", "1", "--out", str(out)]  # fmt: skip
        for item in sets:
            args += ["--set", item]
        return main(args + list(extra))

    straight = tmp_path / "straight"
    assert edit(straight) == 0, capsys.readouterr().err
    report = json.loads((straight / "report.json").read_text())
    figures = report["adaptation"]["guidance"]
    assert figures["images"] == 1 and "gradient_cosine" in figures
    assert report["memory"]["peak_rss_gib"] > 0
    half = tmp_path / "half"
    assert edit(half, "--iterations", "2") == 0
    assert main(["--quiet", "edit", "--resume", str(half), "--iterations", "4"]) == 0, capsys.readouterr().err
    assert json.loads((half / "report.json").read_text())["adaptation"]["guidance"]["cached"] is True
    assert (half / "edited.ply").read_bytes() == (straight / "edited.ply").read_bytes()
