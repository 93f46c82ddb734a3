"""Stage 3's reconstruction loss pinned by values worked out here, not by the code under test (issue 28):
L_rec = (1 − λ)·L1 + λ·(1 − SSIM) with λ = 0.2, SSIM over an 11 x 11 Gaussian window of σ = 1.5,
C1 = (0.01 L)², C2 = (0.03 L)², L = 1."""

from __future__ import annotations

import math

import pytest
import torch

from gaussedit.refine.losses import d_ssim, reconstruction_loss

C1, C2 = 0.01**2, 0.03**2


def constant(value: float, size: int = 16) -> torch.Tensor:
    return torch.full((1, size, size, 3), value, dtype=torch.float64)


def test_constant_images_give_the_luminance_term_alone() -> None:
    a, b = 0.3, 0.5
    ssim = (2 * a * b + C1) / (a * a + b * b + C1)  # σ = 0 for both: the contrast-structure term is C2 / C2
    assert float(d_ssim(constant(a), constant(b))) == pytest.approx(1 - ssim, abs=1e-6)


@pytest.mark.parametrize("weight", [0.2, 0.5, 0.9])
def test_l_rec_weights_l1_by_one_minus_lambda_and_d_ssim_by_lambda(weight: float) -> None:
    a, b = 0.3, 0.5
    l1 = abs(a - b)
    dssim = 1 - (2 * a * b + C1) / (a * a + b * b + C1)
    expected = (1 - weight) * l1 + weight * dssim
    swapped = weight * l1 + (1 - weight) * dssim
    got = float(reconstruction_loss(constant(a), constant(b), ssim_weight=weight))
    assert got == pytest.approx(expected, abs=1e-6)
    if weight != 0.5:
        assert abs(got - swapped) > 1e-3
    assert float(reconstruction_loss(constant(a), constant(b))) == pytest.approx(0.8 * l1 + 0.2 * dssim, abs=1e-6)


def test_one_bright_pixel_pins_the_window_size_and_sigma() -> None:
    """y = x + δ at one pixel p (x constant a): at each pixel q within 5 px of p, with w = g(dx)·g(dy) the
    normalised Gaussian weight of p in q's window, μ_y = a + wδ, σ_y² = w(1 − w)δ², σ_xy = 0; every other
    pixel has SSIM 1."""
    a, delta, size, p = 0.4, 0.5, 32, 16
    taps = [math.exp(-(i * i) / (2 * 1.5**2)) for i in range(-5, 6)]
    g = [t / sum(taps) for t in taps]
    x = constant(a, size)
    y = x.clone()
    y[0, p, p, :] += delta
    total = 0.0
    for dy in range(-5, 6):
        for dx in range(-5, 6):
            w = g[dy + 5] * g[dx + 5]
            mu_y = a + w * delta
            var_y = w * (1 - w) * delta * delta
            total += (2 * a * mu_y + C1) / (a * a + mu_y * mu_y + C1) * C2 / (var_y + C2) - 1.0
    ssim = 1.0 + total / (size * size)
    assert float(d_ssim(x, y)) == pytest.approx(1 - ssim, rel=1e-5)
    # another window or σ gives another value (what this test pins)
    taps_wide = [math.exp(-(i * i) / (2 * 2.5**2)) for i in range(-5, 6)]
    assert abs(taps_wide[5] / sum(taps_wide) - g[5]) > 0.05
