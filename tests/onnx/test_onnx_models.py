"""sd-onnx / mvdream-onnx on tiny exports: every layout variant loads and gives gradients equal to torch's."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch

from gaussedit.errors import ConfigError
from gaussedit.guidance.sds import ScoreDistillation, SDSConfig
from gaussedit.protocols import Prompt
from gaussedit_onnx.models import MVDreamOnnxConfig, OnnxModelConfig, load_onnx_model

from onnx_helpers import ring_cameras, torch_reference

CONTEXT = {"object_center": torch.zeros(3), "object_rotation": torch.eye(3), "up_axis": "+z"}


def sds_image_grad(model, images: torch.Tensor, *, seed: int = 0, cfg: float = 7.5, context=None, prompt="a red horse"):
    sds = ScoreDistillation(model, SDSConfig(cfg_scale=cfg))
    x = images.clone().requires_grad_(True)
    out = sds.compute(
        x,
        Prompt(prompt, negative=""),
        ring_cameras(x.shape[0], x.shape[1]),
        timestep_range=(0.02, 0.98),
        generator=torch.Generator().manual_seed(seed),
        context=context,
    )
    out.loss.backward()
    return x.grad, out


def relative(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm().clamp_min(1e-30))


def images(n: int = 2, size: int = 64, seed: int = 1) -> torch.Tensor:
    return torch.rand(n, size, size, 3, generator=torch.Generator().manual_seed(seed))


VARIANTS = [
    dict(layout="diffusers"),
    dict(layout="optimum"),
    dict(layout="diffusers", dtype="fp16"),
    dict(layout="optimum", dtype="fp16"),
    dict(layout="diffusers", batch=2),
    dict(layout="optimum", batch=2, scalar_timestep=True),
    dict(layout="diffusers", scalar_timestep=True),
    dict(layout="optimum", ids_dtype=torch.int32, float_timestep=True),
]


@pytest.mark.parametrize("variant", VARIANTS, ids=lambda v: "-".join(f"{k}={v[k]}" for k in v))
def test_every_variant_loads_with_shapes_and_finite_gradients(tiny_export, variant) -> None:
    pipe = tiny_export(**variant)
    model = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), resolution=(64, 64)))
    assert model.resolution == (64, 64) and model.frames == 1
    cond = model.text_encoder.encode(["a red horse", "", "a blue cube"])
    assert cond.shape == (3, 77, 32) and cond.dtype == torch.float32 and torch.isfinite(cond).all()
    grad, out = sds_image_grad(model, images(3))
    assert out.latents.shape == (3, 4, 8, 8)
    assert grad.shape == (3, 64, 64, 3) and torch.isfinite(grad).all() and grad.abs().sum() > 0


@pytest.mark.parametrize(
    "variant, tolerance",
    [
        (dict(layout="diffusers"), 1e-5),
        (dict(layout="optimum"), 1e-5),
        (dict(layout="optimum", batch=2, scalar_timestep=True), 1e-5),
        (dict(layout="diffusers", dtype="fp16"), 1e-2),
        (dict(layout="optimum", dtype="fp16"), 1e-2),
    ],
    ids=["diffusers-fp32", "optimum-fp32", "static-scalar-fp32", "diffusers-fp16", "optimum-fp16"],
)
def test_twin_gradient_equals_the_torch_modules(tiny_export, variant, tolerance: float) -> None:
    pipe = tiny_export(**variant)
    onnx_model = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), resolution=(64, 64)))
    reference = torch_reference(pipe)
    x = images(4)
    got, out_onnx = sds_image_grad(onnx_model, x)
    want, out_ref = sds_image_grad(reference, x)
    assert torch.equal(out_onnx.timesteps, out_ref.timesteps) and torch.equal(out_onnx.noise, out_ref.noise)
    assert relative(out_onnx.latents.detach(), out_ref.latents.detach()) < tolerance
    assert relative(got, want) < tolerance


def test_decoded_target_equals_twin_on_an_exactly_invertible_vae(tiny_export) -> None:
    pipe = tiny_export(layout="optimum", orthogonal_vae=True, resolution=16)
    twin = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_gradient="twin"))
    decoded = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), vae_gradient="decoded-target"))
    x = images(2, 16)
    got, _ = sds_image_grad(decoded, x)
    want, _ = sds_image_grad(twin, x)
    assert relative(got, want) < 1e-5


def test_decoded_target_step_is_a_directional_derivative(tiny_export) -> None:
    pipe = tiny_export(layout="diffusers")
    base = dict(path=str(pipe.folder), resolution=(64, 64), vae_gradient="decoded-target")
    small = sds_image_grad(load_onnx_model(OnnxModelConfig(**base, decoded_target_step=1e-2)), images(2))[0]
    smaller = sds_image_grad(load_onnx_model(OnnxModelConfig(**base, decoded_target_step=5e-3)), images(2))[0]
    assert torch.isfinite(small).all() and relative(small, smaller) < 5e-2  # converges as h -> 0


def test_same_seed_same_bytes(tiny_export) -> None:
    pipe = tiny_export(layout="diffusers")
    model = load_onnx_model(OnnxModelConfig(path=str(pipe.folder), resolution=(64, 64)))
    a, _ = sds_image_grad(model, images(2), seed=5)
    b, _ = sds_image_grad(
        load_onnx_model(OnnxModelConfig(path=str(pipe.folder), resolution=(64, 64))), images(2), seed=5
    )
    assert torch.equal(a, b)


def test_resolution_and_scaling_from_the_export_configs(tiny_export) -> None:
    pipe = tiny_export(layout="optimum", scaling_factor=0.5)
    model = load_onnx_model(OnnxModelConfig(path=str(pipe.folder)))
    assert model.resolution == (64, 64)  # vae_encoder/config.json sample_size
    assert model.codec.scaling.scaling_factor == 0.5
    assert (
        load_onnx_model(OnnxModelConfig(path=str(pipe.folder), scaling_factor=0.25)).codec.scaling.scaling_factor
        == 0.25
    )


def test_no_scheduler_config_falls_back_to_sd_schedule(tiny_export, tmp_path: Path, caplog) -> None:
    folder = tmp_path / "copy"
    shutil.copytree(tiny_export(layout="optimum").folder, folder)
    shutil.rmtree(folder / "scheduler")
    model = load_onnx_model(OnnxModelConfig(path=str(folder)))
    assert model.schedule["beta_schedule"] == "scaled_linear" and model.num_train_timesteps == 1000
    assert "scheduler_config.json" in caplog.text


# ------------------------------------------------------------------------------------------------ MVDream
@pytest.mark.parametrize("num_frames_input", [False, True])
def test_mvdream_shares_one_timestep_per_four_frames(tiny_export, num_frames_input: bool) -> None:
    pipe = tiny_export(layout="optimum", multiview=True, num_frames_input=num_frames_input)
    model = load_onnx_model(MVDreamOnnxConfig(path=str(pipe.folder)), multiview=True, what="mvdream-onnx")
    assert model.frames == 4 and model.multiview
    grad, out = sds_image_grad(model, images(8), context=CONTEXT, prompt="a horse")
    t = out.timesteps.tolist()
    assert len(set(t[:4])) == 1 and len(set(t[4:])) == 1
    assert torch.isfinite(grad).all() and grad.abs().sum() > 0
    reference = torch_reference(pipe)
    want, _ = sds_image_grad(reference, images(8), context=CONTEXT, prompt="a horse")
    assert relative(grad, want) < 1e-5


def test_mvdream_camera_changes_the_prediction(tiny_export) -> None:
    pipe = tiny_export(layout="optimum", multiview=True)
    model = load_onnx_model(MVDreamOnnxConfig(path=str(pipe.folder)), multiview=True, what="mvdream-onnx")
    noisy = torch.randn(4, 4, 8, 8, generator=torch.Generator().manual_seed(0))
    cond = model.text_encoder.encode(["a horse"]).expand(4, -1, -1)
    t = torch.full((4,), 500)
    cams = ring_cameras(4)
    a = model.denoiser.predict_noise(noisy, t, cond, cameras=cams, context=CONTEXT)
    shifted = dict(CONTEXT, object_center=torch.tensor([0.0, 0.0, 5.0]))
    b = model.denoiser.predict_noise(noisy, t, cond, cameras=cams, context=shifted)
    assert not torch.allclose(a, b)


def test_sd_onnx_refuses_an_mvdream_export(tiny_export) -> None:
    pipe = tiny_export(layout="optimum", multiview=True)
    with pytest.raises(ConfigError, match="use mvdream-onnx"):
        load_onnx_model(OnnxModelConfig(path=str(pipe.folder)))


def test_mvdream_static_batch_must_hold_whole_samples(tiny_export) -> None:
    pipe = tiny_export(layout="optimum", multiview=True, batch=4)
    with pytest.raises(ConfigError, match="multiple of frames"):
        load_onnx_model(MVDreamOnnxConfig(path=str(pipe.folder), frames=3), multiview=True)
