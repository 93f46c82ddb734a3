"""SDEdit refinement: denoising towards the mock's target, strength, determinism, samplers, CFG, frames, latent
models, the registry build (model shared with SDS) and config errors."""

from __future__ import annotations

import dataclasses
import itertools
import sys
from pathlib import Path

import pytest
import torch

from gaussedit.concepts.concept import Concept
from gaussedit.errors import ConfigError
from gaussedit.guidance.mock import MockShapeConfig, build_shape_model
from gaussedit.guidance.mock_concept import MockConceptConfig, build_concept_model
from gaussedit.models.tiny import TinyTextEncoder, TinyUNet, TinyVAEDecoder, TinyVAEEncoder, tiny_clip_tokenizer
from gaussedit.models.torch_modules import TorchModules, diffusion_model_from_modules
from gaussedit.protocols import DiffusionModel, Prompt, Refiner
from gaussedit.refine.sdedit import SPEC, SDEditConfig, SDEditRefiner, kept_steps
from gaussedit.registry import Registry
from gaussedit.registry.spec import BuildContext
from gaussedit.samplers import DDIMConfig, DDIMSampler, DDPMConfig, DDPMSampler

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "guidance"))
from guidance_helpers import PointSplatRenderer, ring_cameras  # the guidance tests' renderer double

SIZE = 32
PROMPT = Prompt("a red sphere")
CONTEXT = {
    "object_center": torch.zeros(3),
    "object_half_extents": torch.full((3,), 0.5),
    "object_rotation": torch.eye(3),
    "background_color": torch.zeros(3),
}


# ---------------------------------------------------------------------------------------------- helpers
class SpyDenoiser:
    """Wraps a denoiser and records (batch, timesteps, conditional flags, cameras, context) of every call."""

    def __init__(self, inner):
        self.inner, self.calls = inner, []

    def predict_noise(self, noisy, timesteps, conditioning, *, cameras=None, context=None):
        self.calls.append({
            "batch": noisy.shape[0], "timesteps": timesteps.clone(), "cond": (conditioning[:, 0] > 0.5).tolist(),
            "cameras": cameras, "context": context,
        })  # fmt: skip
        return self.inner.predict_noise(noisy, timesteps, conditioning, cameras=cameras, context=context)


@pytest.fixture(scope="module")
def mock() -> DiffusionModel:
    return build_shape_model(MockShapeConfig(num_points=2048, resolution=(SIZE, SIZE)), PointSplatRenderer())


@pytest.fixture(scope="module")
def scene(mock):
    """4 ring cameras, the mock's clean target from them, and that target with strong colour noise."""
    cams = ring_cameras([0.0, 90.0, 180.0, 270.0], size=SIZE)
    target, _ = mock.denoiser.render_target(mock.text_encoder.encode([PROMPT.text] * 4), cams, CONTEXT)
    noise = torch.randn(target.shape, generator=torch.Generator().manual_seed(123))
    noisy = (target + 0.5 * noise).clamp(0, 1)
    return cams, target, noisy


def refiner(model, sampler="ddim", **config) -> SDEditRefiner:
    sampler = DDIMSampler(DDIMConfig(eta=config.pop("eta", 0.0))) if sampler == "ddim" else DDPMSampler(DDPMConfig())
    return SDEditRefiner(model, sampler, SDEditConfig(**config))


def run(ref, images, cams, *, strength, seed=0, context=CONTEXT):
    return ref.refine(images, PROMPT, cams, strength=strength, generator=torch.Generator().manual_seed(seed),
                      context=context)  # fmt: skip


def l1(a, b) -> float:
    return float((a - b).abs().mean())


# ---------------------------------------------------------------------------------------------- behaviour
@pytest.mark.parametrize("cfg_scale", [1.0, 7.5])
@pytest.mark.parametrize("strength", [0.5, 0.8])
def test_noisy_renders_are_pulled_to_the_target(mock, scene, strength, cfg_scale):
    cams, target, noisy = scene
    out = run(refiner(mock, cfg_scale=cfg_scale), noisy, cams, strength=strength)
    assert out.shape == noisy.shape and out.dtype == noisy.dtype and not out.requires_grad
    assert 0.0 <= float(out.min()) and float(out.max()) <= 1.0
    assert l1(out, target) < 0.1 * l1(noisy, target)


def test_low_strength_changes_little_and_error_falls_with_strength(mock, scene):
    cams, target, noisy = scene
    ref = refiner(mock, cfg_scale=1.0, steps=20)
    strengths = [0.05, 0.1, 0.3, 0.6, 0.9]
    outs = [run(ref, noisy, cams, strength=s) for s in strengths]
    assert kept_steps(20, 0.05) == 1
    # One step at t = 1: an exact denoiser moves DDIM only sqrt(1 − ᾱ_0) sqrt(SNR_1) ≈ 30% of the way.
    assert l1(outs[0], noisy) < 0.4 * l1(noisy, target)
    assert l1(outs[0], noisy) < 0.4 * l1(outs[3], noisy)
    errors = [l1(o, target) for o in outs]
    assert all(b <= a + 1e-3 for a, b in itertools.pairwise(errors)), errors
    assert errors[-1] < 0.1 * errors[0]


def test_ddim_matches_the_closed_form_of_an_exact_denoiser(mock, scene):
    """With an exact clean estimate T, deterministic DDIM conserves ε̂ = sqrt(SNR_t1) (x − T) + ε, so the result
    is sqrt(ᾱ_0) T + sqrt(1 − ᾱ_0) ε̂ (the last step goes to ᾱ_0): checks the noising at t_1, the draw order and
    the steps."""
    cams, target, noisy = scene
    ref = refiner(mock, cfg_scale=1.0, steps=10)
    out = run(ref, noisy, cams, strength=0.5, seed=7)
    t1 = int(ref.timesteps(0.5)[0])
    assert t1 == 401  # leading spacing, steps_offset 1: 10 steps of 100, the last 5 kept
    ab = ref.sampler.alphas_cumprod.float()
    a1, a0 = ab[t1], ab[0]
    x, tgt = noisy.permute(0, 3, 1, 2) * 2 - 1, target.permute(0, 3, 1, 2) * 2 - 1
    eps = torch.randn(x.shape, generator=torch.Generator().manual_seed(7))
    eps_hat = (a1 / (1 - a1)).sqrt() * (x - tgt) + eps
    expected = ((a0.sqrt() * tgt + (1 - a0).sqrt() * eps_hat + 1) / 2).clamp(0, 1).permute(0, 2, 3, 1)
    assert torch.allclose(out, expected, atol=2e-4)


def test_same_seed_same_bytes_and_chunking_draws_nothing(mock, scene):
    cams, _, noisy = scene
    for ref in (refiner(mock, "ddpm"), refiner(mock, "ddim", eta=1.0), refiner(mock, "ddim")):
        a, b = run(ref, noisy, cams, strength=0.6, seed=3), run(ref, noisy, cams, strength=0.6, seed=3)
        assert torch.equal(a, b)
        assert not torch.equal(a, run(ref, noisy, cams, strength=0.6, seed=4))
    one = SDEditRefiner(mock, DDPMSampler(DDPMConfig()), SDEditConfig(batch_size=1))
    four = SDEditRefiner(mock, DDPMSampler(DDPMConfig()), SDEditConfig(batch_size=4))
    assert torch.allclose(run(one, noisy, cams, strength=0.6), run(four, noisy, cams, strength=0.6), atol=1e-6)


def test_ddpm_and_stochastic_ddim_work(mock, scene):
    cams, target, noisy = scene
    for ref in (refiner(mock, "ddpm"), refiner(mock, "ddim", eta=1.0)):
        out = run(ref, noisy, cams, strength=0.6)
        assert torch.isfinite(out).all() and l1(out, target) < 0.1 * l1(noisy, target)
    deterministic = run(refiner(mock, "ddim"), noisy, cams, strength=0.6)
    assert not torch.equal(deterministic, run(refiner(mock, "ddim", eta=1.0), noisy, cams, strength=0.6))


def test_cfg_calls_chunks_timesteps_and_cameras(mock, scene):
    cams, _, noisy = scene
    big = torch.nn.functional.interpolate(noisy.permute(0, 3, 1, 2), size=(48, 40)).permute(0, 2, 3, 1)
    big_cams = cams.resized(40, 48)
    backgrounds = torch.rand(4, 48, 40, 3)
    context = {**CONTEXT, "background_images": backgrounds}
    for scale, per_call in ((1.0, [3, 1]), (7.5, [6, 2])):
        spy = SpyDenoiser(mock.denoiser)
        ref = SDEditRefiner(dataclasses.replace(mock, denoiser=spy), DDIMSampler(), SDEditConfig(
            cfg_scale=scale, steps=10, batch_size=3))  # fmt: skip
        out = run(ref, big, big_cams, strength=0.3, context=context)
        assert out.shape == (4, 48, 40, 3)
        assert [c["batch"] for c in spy.calls] == per_call * 3  # 3 kept steps x 2 chunks
        for c in spy.calls:
            n = c["batch"] // (1 if scale == 1.0 else 2)
            assert c["cond"] == ([True] * n if scale == 1.0 else [False] * n + [True] * n)
            assert c["timesteps"].dtype == torch.int64 and c["timesteps"].shape == (c["batch"],)
            assert (c["cameras"].width, c["cameras"].height) == (SIZE, SIZE) and len(c["cameras"]) == c["batch"]
            assert c["context"]["background_images"].shape[0] == n  # per-sample context follows the chunk
            assert c["context"]["object_center"] is CONTEXT["object_center"]
        assert [int(c["timesteps"][0]) for c in spy.calls[::2]] == [201, 101, 1]
    assert isinstance(ref, Refiner)


def test_frames_keep_whole_samples_per_chunk():
    model = build_shape_model(MockShapeConfig(num_points=512, resolution=(16, 16), frames=2), PointSplatRenderer())
    spy = SpyDenoiser(model.denoiser)
    model = dataclasses.replace(model, denoiser=spy)
    cams = ring_cameras([0.0, 90.0, 180.0, 270.0], size=16)
    ref = SDEditRefiner(model, DDIMSampler(), SDEditConfig(cfg_scale=1.0, batch_size=3, steps=10))
    assert ref.frames == 2 and ref.chunk == 2
    out = run(ref, torch.rand(4, 16, 16, 3), cams, strength=0.2)
    assert out.shape == (4, 16, 16, 3) and {c["batch"] for c in spy.calls} == {2}
    with pytest.raises(ConfigError, match="multiple of 2"):
        run(ref, torch.rand(3, 16, 16, 3), cams[:3], strength=0.2)
    assert SDEditRefiner(model, DDIMSampler(), SDEditConfig(batch_size=1)).chunk == 2


def _tiny_model(**overrides) -> DiffusionModel:
    tok = tiny_clip_tokenizer()
    values = {
        "unet": TinyUNet(), "text_encoder": TinyTextEncoder(tok.vocab_size), "tokenizer": tok,
        "vae_encoder": TinyVAEEncoder(), "vae_decoder": TinyVAEDecoder(), "resolution": (64, 64), "name": "tiny",
    }  # fmt: skip
    values.update(overrides)
    return diffusion_model_from_modules(TorchModules(**values))


@pytest.mark.parametrize("prediction_type", ["epsilon", "v_prediction"])
def test_latent_model_end_to_end(prediction_type):
    model = _tiny_model(prediction_type=prediction_type)
    images = torch.rand(3, 40, 48, 3, requires_grad=True)
    cams = ring_cameras([0.0, 120.0, 240.0], size=48)
    ref = SDEditRefiner(model, DDIMSampler(), SDEditConfig(steps=8, batch_size=2))
    assert ref.encode_images(images).shape == (3, 4, 8, 8)
    out = ref.refine(images, Prompt("a red horse", "blurry"), cams, strength=0.5,
                     generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert out.shape == images.shape and out.dtype == torch.float32 and not out.requires_grad
    assert torch.isfinite(out).all() and 0.0 <= float(out.min()) and float(out.max()) <= 1.0
    again = ref.refine(images, Prompt("a red horse", "blurry"), cams, strength=0.5,
                       generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert torch.equal(out, again)
    assert set(ref._text_cache) == {"a red horse", "blurry"}


# ---------------------------------------------------------------------------------------------- registry
def test_registry_builds_sdedit_sharing_the_model_with_sds():
    reg = Registry()
    ctx = BuildContext(registry=reg)
    params = {"model": "mock-shape", "model_params": {"resolution": [SIZE, SIZE], "num_points": 512}}
    sds = reg.create("guidance", "sds", params, ctx)
    ref = reg.create("refiner", "sdedit", {**params, "steps": 10, "strength": 0.4}, ctx)
    assert isinstance(ref, SDEditRefiner) and ref.model is sds.model
    assert isinstance(ref.sampler, DDIMSampler) and ref.sampler.config.prediction_type == "epsilon"
    assert torch.equal(ref.sampler.alphas_cumprod, sds.schedule.alphas_cumprod)
    assert ref.config.strength == 0.4 and SPEC.kind == "refiner" and SPEC.config is SDEditConfig
    other = reg.create("refiner", "sdedit", {"model_params": {"resolution": [16, 16], "num_points": 512}}, ctx)
    assert other.model is not sds.model
    ddpm = reg.create("refiner", "sdedit", {**params, "sampler": "ddpm", "sampler_params": {
        "variance_type": "fixed_large", "timestep_spacing": "trailing"}}, ctx)  # fmt: skip
    assert isinstance(ddpm.sampler, DDPMSampler) and ddpm.model is sds.model
    assert ddpm.sampler.config.variance_type == "fixed_large"


def test_registry_latent_mock_runs():
    reg = Registry()
    ref = reg.create("refiner", "sdedit", {"model": "mock-random", "model_params": {
        "latent": True, "channels": 8, "resolution": [32, 32]}, "steps": 6, "cfg_scale": 3.0})  # fmt: skip
    images = torch.rand(2, 24, 24, 3)
    out = ref.refine(images, Prompt("a cube"), ring_cameras([0.0, 90.0], size=24), strength=1.0,
                     generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert out.shape == images.shape and torch.isfinite(out).all()
    assert 0.0 <= float(out.min()) and float(out.max()) <= 1.0


def test_with_concept_uses_the_concept_model():
    base = build_concept_model(MockConceptConfig(resolution=(8, 8)))
    concept = Concept(token="<v1>", embedding=torch.randn(1, 16, generator=torch.Generator().manual_seed(0)) * 3,
                      category="horse", base_model=base.fingerprint)  # fmt: skip
    ref = SDEditRefiner(base, DDIMSampler(), SDEditConfig(cfg_scale=1.0, steps=4))
    personal = ref.with_concept(concept)
    assert personal.model.concept is concept and personal.sampler is ref.sampler and personal.config is ref.config
    images, cams = torch.full((1, 8, 8, 3), 0.5), ring_cameras([0.0], size=8)
    prompt = Prompt("a <v1> horse")
    a = ref.refine(images, prompt, cams, strength=1.0, generator=torch.Generator().manual_seed(0))
    b = personal.refine(images, prompt, cams, strength=1.0, generator=torch.Generator().manual_seed(0))
    assert not torch.equal(a, b)


# ---------------------------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "params, match",
    [
        ({"strength": 0.0}, "strength"),
        ({"strength": 1.5}, "strength"),
        ({"strength": 0.01}, "keeps no denoising step"),
        ({"steps": 0}, "steps"),
        ({"cfg_scale": -1.0}, "cfg_scale"),
        ({"batch_size": 0}, "batch_size"),
        ({"sampler": "euler"}, "euler"),
        ({"sampler_params": {"prediction_type": "v_prediction"}}, "epsilon"),
        ({"sampler_params": {"beta_end": 0.02}}, "schedule"),
        ({"sampler_params": {"eta": -1.0}}, "eta"),
    ],
)
def test_bad_configs_are_one_line_config_errors(params, match):
    reg = Registry()
    full = {"model_params": {"resolution": [16, 16], "num_points": 64}, **params}
    with pytest.raises(ConfigError, match=match) as info:
        reg.create("refiner", "sdedit", full, BuildContext(registry=reg))
    assert "\n" not in str(info.value)


def test_bad_call_strength_and_shapes(mock, scene):
    cams, _, noisy = scene
    ref = refiner(mock)
    for strength in (0.0, 1.2, 0.01):
        with pytest.raises(ConfigError, match="strength") as info:
            run(ref, noisy, cams, strength=strength)
        assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="cameras"):
        run(ref, noisy, cams[:2], strength=0.5)
    with pytest.raises(ValueError, match="B, H, W, 3"):
        run(ref, noisy[..., :2], cams, strength=0.5)
    default = ref.refine(noisy, PROMPT, cams, generator=torch.Generator().manual_seed(0), context=CONTEXT)
    assert torch.equal(default, run(ref, noisy, cams, strength=SDEditConfig().strength))
