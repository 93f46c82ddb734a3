"""The paper's formulas that no other test pins on values worked out by hand (issue 28; the full list, with the
test that pins each, is docs/formulas.md). Every expected value below is computed here from the formula, in
float64 numpy, never by calling the code under test."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.guidance.sds import ScoreDistillation, SDSConfig, sample_timesteps
from gaussedit.protocols import DiffusionModel, Prompt


def stable_diffusion_alphas_cumprod() -> np.ndarray:
    """ᾱ_t of Stable Diffusion's "scaled_linear" schedule: β_t = (linspace(√0.00085, √0.012, 1000)_t)²,
    ᾱ_t = Π_{s≤t} (1 − β_s)."""
    betas = np.linspace(0.00085**0.5, 0.012**0.5, 1000, dtype=np.float64) ** 2
    return np.cumprod(1.0 - betas)


class ConstantDenoiser:
    """ε̂ = ``value`` everywhere, whatever the input (records the noisy latents it was given)."""

    def __init__(self, value: float) -> None:
        self.value = value
        self.noisy: list[torch.Tensor] = []

    def predict_noise(self, noisy, timesteps, conditioning, *, cameras=None, context=None):
        self.noisy.append(noisy.detach().clone())
        return torch.full_like(noisy, self.value)


class PromptConstantDenoiser:
    """ε̂ = 1 for the unconditional rows and 3 for the conditional ones (told apart by the conditioning)."""

    def predict_noise(self, noisy, timesteps, conditioning, *, cameras=None, context=None):
        return torch.where(conditioning.reshape(-1, 1, 1, 1) > 0, 3.0, 1.0).expand_as(noisy).clone()


class SignEncoder:
    """Conditioning 1 for a non-empty prompt, 0 for the empty (unconditional) one."""

    def encode(self, texts):
        return torch.tensor([[1.0 if t else 0.0] for t in texts])


def _cameras(n: int, size: int) -> Cameras:
    eyes = torch.tensor([[2.0 * np.cos(a), 2.0 * np.sin(a), 0.5] for a in np.linspace(0, 6, n)], dtype=torch.float64)
    viewmats = look_at(eyes, torch.zeros(n, 3, dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    K = intrinsics_from_fov(50.0, size, size).to(torch.float64).expand(n, 3, 3).clone()
    return Cameras(viewmats=viewmats, Ks=K, width=size, height=size)


def _sds(denoiser, encoder=None, **config) -> ScoreDistillation:
    model = DiffusionModel(denoiser=denoiser, text_encoder=encoder or SignEncoder(), resolution=(8, 8),
                           schedule={"beta_schedule": "scaled_linear"})  # fmt: skip
    return ScoreDistillation(model, SDSConfig(**config))


# ---------------------------------------------------------------------------------------------- SDS
def test_sds_noising_weight_and_gradient_follow_the_closed_form() -> None:
    """x_t = √ᾱ_t x + √(1 − ᾱ_t) ε; w(t) = 1 − ᾱ_t; grad = w(t) (ε̂ − ε); ∂loss/∂x = λ_SDS grad / B, and with
    x = 2·image − 1 (renders in [0, 1] to the model's [−1, 1]) ∂loss/∂image = 2 λ_SDS grad / B."""
    alphas = stable_diffusion_alphas_cumprod()
    denoiser = ConstantDenoiser(0.25)
    sds = _sds(denoiser, cfg_scale=1.0, loss_weight=3.0)
    images = torch.rand(4, 8, 8, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float32)
    images.requires_grad_(True)
    out = sds.compute(images, Prompt("a horse"), _cameras(4, 8), timestep_range=(0.02, 0.98),
                      generator=torch.Generator().manual_seed(5))  # fmt: skip
    t = out.timesteps.numpy()
    ab = alphas[t].reshape(-1, 1, 1, 1)
    x = 2.0 * images.detach().double().permute(0, 3, 1, 2).numpy() - 1.0
    eps = out.noise.double().numpy()
    np.testing.assert_allclose(denoiser.noisy[0].double().numpy(), np.sqrt(ab) * x + np.sqrt(1 - ab) * eps,
                               rtol=0, atol=1e-5)  # fmt: skip
    np.testing.assert_allclose(out.weights.double().numpy(), 1.0 - alphas[t], rtol=1e-6)
    grad = (1.0 - ab) * (0.25 - eps)
    np.testing.assert_allclose(out.grad.double().numpy(), grad, rtol=0, atol=1e-6)
    out.loss.backward()
    expected = 2.0 * 3.0 * grad / 4  # (B, c, h, w), channel first
    np.testing.assert_allclose(images.grad.double().permute(0, 3, 1, 2).numpy(), expected, rtol=0, atol=1e-6)


def test_classifier_free_guidance_is_uncond_plus_scale_times_the_difference() -> None:
    """ε̂ = ε_u + s (ε_c − ε_u): ε_u = 1 and ε_c = 3 give 1 + 2s."""
    for scale in (1.0, 7.5, 100.0):
        out = _sds(PromptConstantDenoiser(), cfg_scale=scale).compute(
            torch.rand(2, 8, 8, 3), Prompt("a horse"), _cameras(2, 8), timestep_range=(0.02, 0.98),
            generator=torch.Generator().manual_seed(0),
        )  # fmt: skip
        assert torch.all(out.noise_pred == 1.0 + 2.0 * scale)


@pytest.mark.parametrize(("fractions", "bounds"), [((0.02, 0.98), (20, 980)), ((0.02, 0.55), (20, 550))])
def test_timesteps_are_uniform_integers_on_the_floored_fraction_bounds(fractions, bounds) -> None:
    """t ~ U{⌊lo·T⌋, …, ⌊hi·T⌋} with T = 1000: every integer of the range drawn, none outside, each about
    equally often (counts of 200,000 draws within 5σ of the binomial mean)."""
    lo, hi = bounds
    t = sample_timesteps(200_000, fractions, 1000, torch.Generator().manual_seed(1)).numpy()
    assert t.min() == lo and t.max() == hi
    counts = np.bincount(t - lo, minlength=hi - lo + 1)
    assert len(counts) == hi - lo + 1 and counts.min() > 0
    p = 1.0 / (hi - lo + 1)
    sigma = np.sqrt(200_000 * p * (1 - p))
    assert np.abs(counts - 200_000 * p).max() < 5 * sigma


# ---------------------------------------------------------------------------------------------- learning rates
def test_the_default_learning_rates_are_the_papers() -> None:
    from gaussedit.edit import load_edit_config
    from gaussedit.edit.config import LearningRates

    paper = {"means": 1e-3, "scales": 5e-3, "rotations": 1e-3, "opacity": 5e-2, "sh_dc": 5e-2, "sh_rest": 2.5e-3}
    assert vars(LearningRates()) == paper
    for pipeline in ("mock", "sd-mvdream"):
        assert vars(load_edit_config(pipeline, [], roi="box:-1,-1,-1,1,1,1", prompt="a horse").edit.lr) == paper


def test_each_attribute_moves_by_its_own_learning_rate_in_the_first_adam_step() -> None:
    """Adam's first step moves every parameter with a non-zero gradient by exactly lr (m̂ = g, v̂ = g²,
    Δ = −lr g / (|g| + ε), ε = 1e-15), so one iteration of the real loop shows which rate reached which
    attribute. Rates chosen distinct; the edited Gaussians made anisotropic so that rotations get gradients."""
    from gaussedit.edit import load_edit_config
    from gaussedit.edit.engine import EditEngine
    from gaussedit.scene.procedural import cube_on_ground

    small = cube_on_ground(face_resolution=6, ground_spacing=0.25)
    rates = {"means": 0.0011, "scales": 0.0023, "rotations": 0.0037, "opacity": 0.041, "sh_dc": 0.053}
    overrides = [
        "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
        "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
        "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
        "edit.log_every=0", *(f"edit.lr.{k}={v}" for k, v in rates.items()),
    ]  # fmt: skip
    config = load_edit_config("mock", overrides, roi=small.roi_spec, prompt="a red sphere", seed=0, iterations=2)
    engine = EditEngine(small.gaussians, config)
    with torch.no_grad():
        engine.ctx.params["log_scales"][:, 0] += 0.7  # anisotropic: the rotation matters
    before = {name: p.detach().clone() for name, p in engine.ctx.params.items()}
    engine.optimize.iteration(0)
    field_rate = {"means": "means", "log_scales": "scales", "quats": "rotations", "opacity_logits": "opacity",
                  "sh_dc": "sh_dc"}  # fmt: skip
    for field, key in field_rate.items():
        moved = (engine.ctx.params[field].detach() - before[field]).abs().double()
        # entries got gradients (of the quaternions at identity, y and z: w and a turn about the stretched x
        # axis change nothing)
        assert (moved > 0).float().mean() >= 0.5, field
        np.testing.assert_allclose(moved[moved > 0].numpy(), rates[key], rtol=2e-4, err_msg=field)
