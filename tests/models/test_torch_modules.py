"""DiffusionModel from torch modules: SDS with full autograd, prediction types, latent scaling."""

from __future__ import annotations


import pytest
import torch

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.errors import ConfigError
from gaussedit.guidance.sds import ScoreDistillation, SDSConfig
from gaussedit.models.prediction import epsilon_from_prediction
from gaussedit.models.tiny import (
    OrthogonalDecoder,
    OrthogonalEncoder,
    TinyTextEncoder,
    TinyUNet,
    TinyVAEDecoder,
    TinyVAEEncoder,
    write_tiny_clip_tokenizer,
)
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit.models.torch_modules import TorchModules, diffusion_model_from_modules
from gaussedit.protocols import Prompt
from gaussedit.samplers.schedule import NoiseSchedule


def cameras(n: int, size: int = 32) -> Cameras:
    angles = torch.linspace(0, 2 * torch.pi, n + 1)[:n]
    eyes = torch.stack([2 * angles.cos(), 2 * angles.sin(), torch.full_like(angles, 0.5)], dim=1)
    K = intrinsics_from_fov(50.0, size, size).expand(n, 3, 3).clone()
    return Cameras(look_at(eyes, torch.zeros(n, 3)), K, size, size)


@pytest.fixture(scope="module")
def tokenizer(tmp_path_factory: pytest.TempPathFactory):
    return load_clip_tokenizer(write_tiny_clip_tokenizer(tmp_path_factory.mktemp("tok") / "tokenizer"))


def tiny_modules(tokenizer, **overrides) -> TorchModules:
    values = dict(
        unet=TinyUNet(),
        text_encoder=TinyTextEncoder(tokenizer.vocab_size),
        tokenizer=tokenizer,
        vae_encoder=TinyVAEEncoder(),
        vae_decoder=TinyVAEDecoder(),
        resolution=(64, 64),
        name="tiny",
    )
    values.update(overrides)
    return TorchModules(**values)


def test_sds_gradient_reaches_the_renders(tokenizer) -> None:
    model = diffusion_model_from_modules(tiny_modules(tokenizer))
    sds = ScoreDistillation(model, SDSConfig(cfg_scale=7.5))
    images = torch.rand(2, 48, 48, 3, requires_grad=True)
    out = sds.compute(
        images,
        Prompt("a red horse"),
        cameras(2, 48),
        timestep_range=(0.02, 0.98),
        generator=torch.Generator().manual_seed(0),
    )
    assert out.latents.shape == (2, 4, 8, 8)
    out.loss.backward()
    assert images.grad is not None and images.grad.shape == images.shape
    assert torch.isfinite(images.grad).all() and images.grad.abs().sum() > 0


def test_prompts_change_the_conditioning(tokenizer) -> None:
    model = diffusion_model_from_modules(tiny_modules(tokenizer))
    a, b, empty = model.text_encoder.encode(["a red horse", "a blue cube", ""])
    assert a.shape == (77, 32)
    assert not torch.allclose(a, b) and not torch.allclose(a, empty)


def test_latents_are_the_scaled_posterior_mean(tokenizer) -> None:
    modules = tiny_modules(tokenizer)
    model = diffusion_model_from_modules(modules)
    x = torch.rand(1, 3, 64, 64) * 2 - 1
    mean = modules.vae_encoder(x)[:, :4]
    torch.testing.assert_close(model.codec.encode(x), mean * 0.18215)
    torch.testing.assert_close(model.codec.decode(mean * 0.18215), modules.vae_decoder(mean))


def test_orthogonal_vae_is_exactly_invertible() -> None:
    enc = OrthogonalEncoder()
    dec = OrthogonalDecoder(enc)
    x = torch.randn(2, 3, 16, 16)
    torch.testing.assert_close(dec(enc(x)[:, :4]), x, atol=1e-6, rtol=0)


def test_camera_conditioned_unet_gets_the_mvdream_camera(tokenizer) -> None:
    seen = {}

    class Spy(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.unet = TinyUNet(camera=True, frames=4)

        def forward(self, sample, timestep, encoder_hidden_states, camera=None):
            seen["camera"] = camera
            seen["timestep"] = timestep
            return self.unet(sample, timestep, encoder_hidden_states, camera)

    model = diffusion_model_from_modules(tiny_modules(tokenizer, unet=Spy(), multiview=True, frames=4))
    assert model.frames == 4 and model.multiview
    sds = ScoreDistillation(model, SDSConfig(cfg_scale=1.0))
    context = {"object_center": torch.zeros(3), "object_rotation": torch.eye(3), "up_axis": "+z"}
    images = torch.rand(4, 64, 64, 3, requires_grad=True)
    out = sds.compute(
        images,
        Prompt("a horse"),
        cameras(4, 64),
        timestep_range=(0.02, 0.98),
        generator=torch.Generator().manual_seed(3),
        context=context,
    )
    assert seen["camera"].shape == (4, 16)
    assert torch.allclose(seen["camera"][:, 3::4][:, :3].norm(dim=1), torch.ones(4))  # unit-length positions
    assert len(set(out.timesteps.tolist())) == 1  # one sample of 4 frames: one timestep


@pytest.mark.parametrize("prediction", ["v_prediction", "sample"])
def test_prediction_types_convert_to_epsilon(prediction: str) -> None:
    schedule = NoiseSchedule()
    g = torch.Generator().manual_seed(0)
    x0, eps = torch.randn(3, 4, 2, 2, generator=g), torch.randn(3, 4, 2, 2, generator=g)
    t = torch.tensor([10, 500, 990])
    ab = schedule.alphas_cumprod[t].to(torch.float32).reshape(-1, 1, 1, 1)
    xt = ab.sqrt() * x0 + (1 - ab).sqrt() * eps
    output = ab.sqrt() * eps - (1 - ab).sqrt() * x0 if prediction == "v_prediction" else x0
    got = epsilon_from_prediction(output, xt, t, schedule.alphas_cumprod, prediction)
    torch.testing.assert_close(got, eps, atol=1e-4, rtol=1e-4)


def test_unknown_prediction_type_is_a_config_error(tokenizer) -> None:
    with pytest.raises(ConfigError, match="prediction_type"):
        diffusion_model_from_modules(tiny_modules(tokenizer, prediction_type="flow"))
