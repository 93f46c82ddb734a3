"""Deliberately broken components: each fails the check that guards the broken rule, with a one-line message."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import pytest
import torch

from gaussedit.cameras.orbit import OrbitViewSampler
from gaussedit.concepts.concept import Concept
from gaussedit.evaluation.encoders import MockClipEncoder
from gaussedit.protocols import DiffusionModel
from gaussedit.registry import ComponentSpec, EmptyConfig
from gaussedit.render.reference import SPEC as TORCH_RENDERER
from gaussedit.samplers.ddpm import DDIMSampler
from gaussedit.samplers.schedule import NoiseSchedule
from gaussedit.testing import (
    ConformanceError,
    check_concept,
    check_encoder,
    check_guidance,
    check_model,
    check_renderer,
    check_sampler,
    check_view_sampler,
)


# ---------------------------------------------------------------------------------------------- a small model
@dataclass
class FlatConfig:
    """Config of the test's flat-colour model."""

    resolution: int = 8


class FlatText:
    def encode(self, texts):
        return torch.tensor([[1.0 if t else 0.0] for t in texts])


class FlatDenoiser:
    """A correct ε-predictor for a flat grey clean image; subclasses break one rule each."""

    def __init__(self) -> None:
        self.alphas_cumprod = NoiseSchedule().alphas_cumprod

    def predict_noise(self, noisy, timesteps, conditioning, *, cameras=None, context=None):
        a = self.alphas_cumprod.to(noisy)[timesteps].view(-1, 1, 1, 1)
        return (noisy - a.sqrt() * 0.2) / (1 - a).sqrt()


class WrongShape(FlatDenoiser):
    def predict_noise(self, noisy, *args, **kwargs):
        return super().predict_noise(noisy, *args, **kwargs)[:, :2]


class MakesNaN(FlatDenoiser):
    def predict_noise(self, noisy, *args, **kwargs):
        return super().predict_noise(noisy, *args, **kwargs) * float("nan")


class GlobalRng(FlatDenoiser):
    def predict_noise(self, noisy, *args, **kwargs):
        return super().predict_noise(noisy, *args, **kwargs) + 0.0 * torch.randn_like(noisy)


class Mutates(FlatDenoiser):
    def __init__(self) -> None:
        super().__init__()
        self.calls = torch.zeros(())

    def predict_noise(self, noisy, *args, **kwargs):
        self.calls += 1  # state changed in place by a call
        return super().predict_noise(noisy, *args, **kwargs)


class NoGradCodec:
    """A VAE-like codec whose encoder detaches (SDS cannot reach the renders)."""

    def encode(self, images):
        with torch.no_grad():
            return torch.nn.functional.avg_pool2d(images, 2)

    def decode(self, latents):
        return torch.nn.functional.interpolate(latents, scale_factor=2)


def model_spec(denoiser=FlatDenoiser, *, codec=None, text=FlatText, seed_globally=False) -> ComponentSpec:
    def build(config: FlatConfig, context) -> DiffusionModel:
        if seed_globally:
            torch.manual_seed(0)
        return DiffusionModel(denoiser=denoiser(), text_encoder=text(), codec=codec() if codec else None,
                              resolution=(config.resolution, config.resolution), name="flat")  # fmt: skip

    return ComponentSpec(kind="model", description="test model", config=FlatConfig, build=build)


def fails(check: str, call) -> str:
    with pytest.raises(ConformanceError) as info:
        call()
    message = str(info.value)
    assert f"[{check}]" in message, message
    assert "\n" not in message and isinstance(info.value, AssertionError)
    return message


def test_the_good_flat_model_passes():
    report = check_model(model_spec(), name="flat")
    assert "edit" in report and str(report).startswith("model flat:")


def test_wrong_shape_model():
    msg = fails("denoiser-shape", lambda: check_model(model_spec(WrongShape), name="flat", edit=False))
    assert "check_model(flat)" in msg and "(2, 2, 8, 8) for noisy (2, 3, 8, 8)" in msg
    assert "must return the noisy input's shape" in msg


def test_nan_model():
    assert "NaN" in fails("denoiser-finite", lambda: check_model(model_spec(MakesNaN), edit=False))


def test_global_rng_model():
    assert "torch.Generator" in fails("denoiser-leaves-global-rng", lambda: check_model(model_spec(GlobalRng)))


def test_build_that_seeds_the_global_rng():
    fails("build-leaves-global-rng", lambda: check_model(model_spec(seed_globally=True)))


def test_model_mutated_by_a_call():
    assert "immutable" in fails("model-immutable", lambda: check_model(model_spec(Mutates), edit=False))


def test_non_differentiable_codec():
    fails("codec-gradient", lambda: check_model(model_spec(codec=NoGradCodec), edit=False))


def test_text_encoder_refusing_the_empty_prompt():
    class NoEmpty(FlatText):
        def encode(self, texts):
            if "" in texts:
                raise ValueError("empty prompt")
            return super().encode(texts)

    assert "empty prompt" in fails("text-encoder", lambda: check_model(model_spec(text=NoEmpty), edit=False))


def test_build_returning_something_else():
    spec = ComponentSpec(kind="model", description="x", config=EmptyConfig, build=lambda c, ctx: object())
    fails("model-type", lambda: check_model(spec))


def test_spec_of_the_wrong_kind_and_not_a_spec():
    fails("spec", lambda: check_model(TORCH_RENDERER))
    fails("spec", lambda: check_model({"kind": "model"}))
    fails("spec", lambda: check_model("no-such-model"))


# ---------------------------------------------------------------------------------------------- configs
def test_config_that_is_not_a_dataclass():
    spec = model_spec()
    object.__setattr__(spec, "config", dict)  # what a hand-made spec object could carry
    assert "not a dataclass" in fails("config-dataclass", lambda: check_model(spec))


def test_config_validation_raising_the_wrong_error():
    @dataclass
    class Strict:
        size: int = 0

        def __post_init__(self) -> None:
            if self.size < 1:
                raise TypeError("size must be positive")  # pydantic passes a TypeError through unwrapped

    spec = ComponentSpec(kind="sampler", description="x", config=Strict, build=lambda c, ctx: DDIMSampler())
    assert "must raise gaussedit.errors.ConfigError" in fails("config-valid", lambda: check_sampler(spec))


def test_config_that_does_not_round_trip():
    @dataclass
    class Growing:
        steps: list[int] = dataclasses.field(default_factory=list)

        def __post_init__(self) -> None:
            self.steps = [*self.steps, 1]  # not idempotent

    spec = ComponentSpec(kind="sampler", description="x", config=Growing, build=lambda c, ctx: DDIMSampler())
    fails("config-round-trip", lambda: check_sampler(spec))


# ---------------------------------------------------------------------------------------------- other kinds
def test_renderer_without_gradients():
    def build(config, context):
        inner = TORCH_RENDERER.build(TORCH_RENDERER.config(), context)

        class Detached:
            def rasterize(self, *args, **kwargs):
                with torch.no_grad():
                    return inner.rasterize(*args, **kwargs)

        return Detached()

    spec = ComponentSpec(kind="renderer", description="x", config=EmptyConfig, build=build)
    assert "differentiable" in fails("gradients", lambda: check_renderer(spec))


def test_renderer_channel_first():
    def build(config, context):
        inner = TORCH_RENDERER.build(TORCH_RENDERER.config(), context)

        class ChannelFirst:
            def rasterize(self, *args, **kwargs):
                rgb, alpha, meta = inner.rasterize(*args, **kwargs)
                return rgb.permute(0, 3, 1, 2), alpha, meta

        return ChannelFirst()

    spec = ComponentSpec(kind="renderer", description="x", config=EmptyConfig, build=build)
    assert "(2, 3, 16, 16)" in fails("render", lambda: check_renderer(spec))


def test_sampler_that_is_not_deterministic():
    class Unseeded(DDIMSampler):
        def step(self, model_output, timestep, sample, *, generator=None):
            noise = torch.Generator().manual_seed(time.perf_counter_ns())  # its own, unseeded by the caller
            out = super().step(model_output, timestep, sample, generator=generator)
            out.prev_sample = out.prev_sample + 1e-3 * torch.randn(sample.shape, generator=noise)
            return out

    spec = ComponentSpec(kind="sampler", description="x", config=EmptyConfig, build=lambda c, ctx: Unseeded())
    assert "deterministic" in fails("step-deterministic", lambda: check_sampler(spec))


def test_sampler_drawing_from_the_global_rng():
    class Global(DDIMSampler):
        def step(self, model_output, timestep, sample, *, generator=None):
            torch.rand(1)
            return super().step(model_output, timestep, sample, generator=generator)

    spec = ComponentSpec(kind="sampler", description="x", config=EmptyConfig, build=lambda c, ctx: Global())
    fails("step-leaves-global-rng", lambda: check_sampler(spec))


def test_guidance_without_gradient():
    class Detached:
        multiview = False

        def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
            return {"loss_mean": images.detach().mean()}

    spec = ComponentSpec(kind="guidance", description="x", config=EmptyConfig, build=lambda c, ctx: Detached())
    fails("guidance-gradient", lambda: check_guidance(spec))


def test_guidance_with_a_non_scalar_term():
    class PerImage:
        multiview = False

        def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
            return {"loss_mean": images.mean(dim=(1, 2, 3))}

    spec = ComponentSpec(kind="guidance", description="x", config=EmptyConfig, build=lambda c, ctx: PerImage())
    assert "scalar" in fails("guidance-output", lambda: check_guidance(spec))


def test_view_sampler_looking_away():
    class Away(OrbitViewSampler):
        def sample(self, batch, **kwargs):
            cams = super().sample(batch, **kwargs)
            flip = torch.diag(torch.tensor([-1.0, 1.0, -1.0, 1.0], dtype=cams.viewmats.dtype))
            return type(cams)(flip @ cams.viewmats, cams.Ks, cams.width, cams.height)

    spec = ComponentSpec(kind="view_sampler", description="x", config=EmptyConfig, build=lambda c, ctx: Away())
    assert "behind" in fails("sample", lambda: check_view_sampler(spec))


def test_encoder_keeping_gradients():
    class Grad(MockClipEncoder):
        def embed_images(self, images):
            return images.mean(dim=(1, 2)).repeat(1, 4)

    spec = ComponentSpec(kind="encoder", description="x", config=EmptyConfig, build=lambda c, ctx: Grad())
    assert "no_grad" in fails("embed-images", lambda: check_encoder(spec))


def test_concept_from_a_non_deterministic_build():
    def build(config, context):
        emb = torch.randn(1, 8, generator=torch.Generator().manual_seed(time.perf_counter_ns()))
        return Concept(token="<v1>", embedding=emb)

    spec = ComponentSpec(kind="concept", description="x", config=EmptyConfig, build=build)
    fails("build-deterministic", lambda: check_concept(spec))
