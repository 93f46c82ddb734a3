"""SDS with multi-view models (``DiffusionModel.frames``: groups of views share one timestep) and the error for a
codec that returns latents without gradient."""

from __future__ import annotations

import pytest
import torch

from gaussedit.errors import ConfigError
from gaussedit.guidance.mock import MockRandomConfig, MockShapeConfig, build_random_model
from gaussedit.guidance.sds import SDSConfig, ScoreDistillation, sample_timesteps, timestep_bounds
from gaussedit.protocols import DiffusionModel, Prompt

from guidance_helpers import ring_cameras

RANGE = (0.02, 0.98)


def _images(b, size=16, seed=0):
    return torch.rand(b, size, size, 3, generator=torch.Generator().manual_seed(seed)).requires_grad_(True)


def _compute(sds, images, seed=0):
    cams = ring_cameras([90.0 * i for i in range(images.shape[0])], size=images.shape[1])
    return sds.compute(images, Prompt("a red sphere"), cams, timestep_range=RANGE,
                       generator=torch.Generator().manual_seed(seed))  # fmt: skip


def _random_sds(frames=1, **kwargs):
    model = build_random_model(MockRandomConfig(resolution=(16, 16), channels=8, frames=frames, **kwargs))
    return ScoreDistillation(model, SDSConfig(cfg_scale=2.0))


def test_frames_one_draws_exactly_as_before():
    sds = _random_sds()
    assert sds.frames == 1 and sds.model.frames == 1
    images = _images(6)
    out = _compute(sds, images, seed=11)
    # the formula before frames existed: B timesteps, then the noise, from the same generator
    g = torch.Generator().manual_seed(11)
    t_lo, t_hi = timestep_bounds(RANGE, 1000)
    expected_t = torch.randint(t_lo, t_hi + 1, (6,), generator=g)
    expected_noise = torch.randn(out.latents.shape, generator=g, dtype=out.latents.dtype)
    assert torch.equal(out.timesteps, expected_t)
    assert torch.equal(out.noise, expected_noise)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frames_four_share_one_timestep_per_group(seed):
    sds = _random_sds(frames=4, multiview=True)
    assert sds.frames == 4 and sds.multiview
    out = _compute(sds, _images(12), seed=seed)
    groups = out.timesteps.reshape(3, 4)
    assert torch.equal(groups, groups[:, :1].expand(3, 4))
    # B / F draws, repeated: the groups are the first three numbers of the generator, then the noise follows
    g = torch.Generator().manual_seed(seed)
    t_lo, t_hi = timestep_bounds(RANGE, 1000)
    draws = torch.randint(t_lo, t_hi + 1, (3,), generator=g)
    assert torch.equal(groups[:, 0], draws)
    assert torch.equal(out.noise, torch.randn(out.latents.shape, generator=g, dtype=out.latents.dtype))
    assert torch.equal(out.weights.reshape(3, 4), out.weights.reshape(3, 4)[:, :1].expand(3, 4))


def test_groups_draw_different_timesteps():
    t = sample_timesteps(64, RANGE, 1000, torch.Generator().manual_seed(0), frames=4).reshape(16, 4)
    assert torch.equal(t, t[:, :1].expand(16, 4))
    assert len(set(t[:, 0].tolist())) > 8


def test_batch_not_a_multiple_of_frames_is_an_error():
    sds = _random_sds(frames=4)
    with pytest.raises(ConfigError, match=r"model 'mock-random' takes 4 views per sample \(frames = 4\) but got a "
                                          r"batch of 6; pass a multiple of 4 images"):  # fmt: skip
        _compute(sds, _images(6))
    with pytest.raises(ValueError, match="a batch of 6 is not a multiple of frames = 4"):
        sample_timesteps(6, RANGE, 1000, torch.Generator(), frames=4)


def test_invalid_frames_are_config_errors():
    with pytest.raises(ConfigError, match="frames is 0; it must be at least 1"):
        MockRandomConfig(frames=0)
    with pytest.raises(ConfigError, match="frames is -1; it must be at least 1"):
        MockShapeConfig(frames=-1)
    model = build_random_model(MockRandomConfig(resolution=(16, 16), channels=8))
    model.frames = 0
    with pytest.raises(ConfigError, match="model 'mock-random' declares frames = 0"):
        ScoreDistillation(model)


# ---------------------------------------------------------------------------------------------- codec gradient
class NoGradCodec:
    """A codec whose encoder is not differentiable (like an ONNX encoder run without a gradient path)."""

    def encode(self, images):
        with torch.no_grad():
            return torch.nn.functional.avg_pool2d(images, 2)

    def decode(self, latents):
        return torch.nn.functional.interpolate(latents, scale_factor=2.0)


class ZeroDenoiser:
    def predict_noise(self, noisy, timesteps, conditioning, *, cameras=None, context=None):
        return torch.zeros_like(noisy)


class OneEncoder:
    def encode(self, texts):
        return torch.ones(len(texts), 1)


def _no_grad_codec_sds():
    model = DiffusionModel(denoiser=ZeroDenoiser(), text_encoder=OneEncoder(), codec=NoGradCodec(),
                           resolution=(16, 16), name="sd-onnx")  # fmt: skip
    return ScoreDistillation(model, SDSConfig(cfg_scale=1.0))


def test_codec_without_gradient_names_the_model():
    sds = _no_grad_codec_sds()
    with pytest.raises(ConfigError, match=r"model 'sd-onnx''s codec returned latents without gradient; its encoder "
                                          r"must be differentiable \(for ONNX models use vae_gradient = 'twin' or "
                                          r"'decoded-target'\)"):  # fmt: skip
        _compute(sds, _images(2))


def test_codec_without_gradient_is_fine_when_no_gradient_is_needed():
    sds = _no_grad_codec_sds()
    out = _compute(sds, _images(2).detach())
    assert out.latents.shape == (2, 3, 8, 8) and not out.latents.requires_grad
    with torch.no_grad():
        assert sds.encode_images(_images(2)).shape == (2, 3, 8, 8)
