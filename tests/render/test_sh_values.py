"""Real SH basis values of degrees 0-3 against hand-derived closed forms, and SH3 renders against them.

The expected values are computed here, from the textbook Cartesian forms of the real spherical harmonics (the
usual table: ``Y_l^m`` with a sine factor for m < 0 and a cosine factor for m > 0, normalised to 1 over the
sphere, no Condon-Shortley phase), multiplied by ``(-1)^m``: the sign convention of the INRIA 3DGS code, whose
constants ``SH_C1``, ``SH_C2[1, 3]`` and ``SH_C3[0, 2, 4, 6]`` carry exactly the minus signs of the odd orders.
gsplat, and so gaussedit, follow it. Nothing from gaussedit produces an expected value; in particular these tests
would catch a sign flip in any single basis function, which neither the orthonormality test (blind to signs) nor
the cpu-vs-torch comparisons (both renderers share the SH code) can see.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gaussedit.cameras.camera import look_at
from gaussedit.registry import Registry
from gaussedit.render.sh import eval_sh_bases, spherical_harmonics

PI = math.pi

# Unit directions with exactly representable rational coordinates (and one irrational one), chosen so that every
# basis function is far from zero at several of them.
DIRECTIONS = [
    (1.0, 0.0, 0.0),
    (0.0, 1.0, 0.0),
    (0.0, 0.0, 1.0),
    (2 / 3, -1 / 3, 2 / 3),
    (2 / 7, 3 / 7, 6 / 7),
    (-0.48, 0.6, -0.64),
    (0.36, 0.48, -0.8),
    (-(3**-0.5), -(3**-0.5), 3**-0.5),
]
ORDERS = [(l, m) for l in range(4) for m in range(-l, l + 1)]  # index l^2 + l + m


def closed_form(l: int, m: int, x: float, y: float, z: float) -> float:
    """The 3DGS-signed real SH basis function Y_l^m at the unit direction (x, y, z), from its closed form."""
    textbook = {
        (0, 0): 0.5 * math.sqrt(1 / PI),
        (1, -1): math.sqrt(3 / (4 * PI)) * y,
        (1, 0): math.sqrt(3 / (4 * PI)) * z,
        (1, 1): math.sqrt(3 / (4 * PI)) * x,
        (2, -2): 0.5 * math.sqrt(15 / PI) * x * y,
        (2, -1): 0.5 * math.sqrt(15 / PI) * y * z,
        (2, 0): 0.25 * math.sqrt(5 / PI) * (3 * z * z - 1),
        (2, 1): 0.5 * math.sqrt(15 / PI) * x * z,
        (2, 2): 0.25 * math.sqrt(15 / PI) * (x * x - y * y),
        (3, -3): 0.25 * math.sqrt(35 / (2 * PI)) * y * (3 * x * x - y * y),
        (3, -2): 0.5 * math.sqrt(105 / PI) * x * y * z,
        (3, -1): 0.25 * math.sqrt(21 / (2 * PI)) * y * (5 * z * z - 1),
        (3, 0): 0.25 * math.sqrt(7 / PI) * (5 * z**3 - 3 * z),
        (3, 1): 0.25 * math.sqrt(21 / (2 * PI)) * x * (5 * z * z - 1),
        (3, 2): 0.25 * math.sqrt(105 / PI) * (x * x - y * y) * z,
        (3, 3): 0.25 * math.sqrt(35 / (2 * PI)) * x * (x * x - 3 * y * y),
    }[(l, m)]
    return (-1) ** abs(m) * textbook


def closed_form_colour(coeffs: np.ndarray, direction: np.ndarray, *, clamp: bool = True) -> np.ndarray:
    """``max(sum_k c_k Y_k(d) + 0.5, 0)`` per channel (float64, (3,)); coeffs (16, 3), direction (3,) any length."""
    x, y, z = direction / np.linalg.norm(direction)
    basis = np.array([closed_form(l, m, x, y, z) for l, m in ORDERS])
    colour = basis @ coeffs + 0.5
    return np.maximum(colour, 0.0) if clamp else colour


def test_the_directions_exercise_every_basis_function():
    # A sign flip is only visible where the function is not ~0: each one is large at three or more directions.
    for l, m in ORDERS:
        big = sum(abs(closed_form(l, m, *d)) > 0.1 for d in DIRECTIONS)
        assert big >= 3, (l, m)
    # The closed forms themselves: a few values worked out by hand.
    assert closed_form(0, 0, 0, 0, 1) == pytest.approx(0.28209479177387814)
    assert closed_form(1, -1, 0, 1, 0) == pytest.approx(-0.4886025119029199)  # 3DGS: -C1 y
    assert closed_form(2, 0, 0, 0, 1) == pytest.approx(2 * 0.31539156525252005)  # (1/4) sqrt(5/pi) * 2
    assert closed_form(3, 0, 0, 0, 1) == pytest.approx(0.5 * math.sqrt(7 / PI))  # (1/4) sqrt(7/pi) * 2


@pytest.mark.parametrize("index", range(16), ids=[f"l{l}m{m}" for l, m in ORDERS])
def test_each_basis_function_matches_its_closed_form(index):
    l, m = ORDERS[index]
    dirs = torch.tensor(DIRECTIONS, dtype=torch.float64)
    got = eval_sh_bases(3, dirs)[:, index]
    expected = torch.tensor([closed_form(l, m, *d) for d in DIRECTIONS], dtype=torch.float64)
    torch.testing.assert_close(got, expected, rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_lower_degrees_are_prefixes_and_float32_agrees(degree):
    k = (degree + 1) ** 2
    dirs = torch.tensor(DIRECTIONS, dtype=torch.float64)
    values = [[closed_form(l, m, *d) for l, m in ORDERS[:k]] for d in DIRECTIONS]
    expected = torch.tensor(values, dtype=torch.float64)
    assert eval_sh_bases(degree, dirs).shape == (len(DIRECTIONS), k)
    torch.testing.assert_close(eval_sh_bases(degree, dirs), expected, rtol=1e-12, atol=1e-14)
    torch.testing.assert_close(eval_sh_bases(degree, dirs.float()), expected.float(), rtol=1e-5, atol=1e-6)


def test_sh_colour_normalises_the_direction():
    coeffs = torch.randn(len(DIRECTIONS), 16, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    lengths = torch.tensor([2.5, 0.1, 7.0, 1.0, 3.0, 0.5, 9.0, 1.5], dtype=torch.float64)
    dirs = torch.tensor(DIRECTIONS, dtype=torch.float64) * lengths[:, None]
    got = spherical_harmonics(3, dirs, coeffs) + 0.5  # raw: no clamp
    expected = [closed_form_colour(c.numpy(), d.numpy(), clamp=False) for c, d in zip(coeffs, dirs)]
    torch.testing.assert_close(got, torch.tensor(np.array(expected)), rtol=1e-12, atol=1e-12)


# ---------------------------------------------------------------------------------------------- renders


def _project(means: torch.Tensor, viewmat: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(N, 2) pixel coordinates of world points (pinhole, OpenCV axes), computed here in float64."""
    cam = means.double() @ viewmat[:3, :3].double().T + viewmat[:3, 3].double()
    uv = cam[:, :2] / cam[:, 2:3]
    return uv * torch.stack([K[0, 0], K[1, 1]]).double() + torch.stack([K[0, 2], K[1, 2]]).double()


def _isolated_sh3_scene(coeffs: torch.Tensor):
    """Gaussians with the given SH3 coefficients (N, 16, 3), spread over a wide-angle view, far apart in the image.

    Returns the rasterize() arguments, the camera centre and the nearest pixel (column, row) of every centre.
    """
    n = coeffs.shape[0]
    eye = torch.tensor([0.4, -0.3, -2.5])
    viewmat = look_at(eye[None], torch.zeros(1, 3), torch.tensor([0.0, 0.0, 1.0]))[0]
    width, height, f = 96, 80, 30.0
    K = torch.tensor([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])
    # world points on a 3 x 3 grid of viewing directions up to ~50 degrees off axis, at depths 2 to 3.2
    cam_to_world = torch.linalg.inv(viewmat)
    grid = [(u, v) for v in (-0.9, 0.0, 0.9) for u in (-1.2, 0.0, 1.2)][:n]
    depth = torch.linspace(2.0, 3.2, n)
    cam_pts = torch.tensor([[u, v, 1.0] for u, v in grid]) * depth[:, None]
    means = cam_pts @ cam_to_world[:3, :3].T + cam_to_world[:3, 3]
    scales = torch.full((n, 3), 0.05) * depth[:, None]  # about 1.5 px standard deviation in the image
    quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]]).repeat(n, 1)
    opacities = torch.full((n,), 0.9)
    pix = _project(means, viewmat, K).floor().long()
    args = (means, quats, scales, opacities, coeffs.float(), viewmat[None], K[None], width, height)
    return args, eye, pix


def _check_render(renderer_name: str, coeffs: torch.Tensor) -> None:
    renderer = Registry().create("renderer", renderer_name)
    args, eye, pix = _isolated_sh3_scene(coeffs)
    means = args[0]
    with torch.no_grad():
        img, alpha, _ = renderer.rasterize(*args, sh_degree=3)
    for i, (u, v) in enumerate(pix.tolist()):
        a = float(alpha[0, v, u, 0])
        assert a > 0.5, (renderer_name, i, a)  # the centre pixel is well covered, by this Gaussian only
        # one Gaussian: colour = alpha * T * c with T = 1, and the alpha returned is that Gaussian's alpha
        got = img[0, v, u].double().numpy() / a
        expected = closed_form_colour(coeffs[i].double().numpy(), (means[i] - eye).double().numpy())
        np.testing.assert_allclose(got, expected, rtol=0, atol=2e-5, err_msg=f"{renderer_name}, Gaussian {i}")


@pytest.mark.parametrize("renderer_name", ["cpu", "torch"])
def test_sh3_render_matches_the_closed_forms(renderer_name):
    g = torch.Generator().manual_seed(11)
    coeffs = torch.randn(9, 16, 3, generator=g) * 0.3
    coeffs[:, 0] += 0.4  # mostly unclamped colours, so every coefficient shows
    _check_render(renderer_name, coeffs)


@pytest.mark.parametrize("renderer_name", ["cpu", "torch"])
def test_real_sh3_coefficients_render_as_the_closed_forms(shared_data, renderer_name):
    """SH3 coefficients from a real INRIA file, read here straight from its f_dc_* / f_rest_* properties."""
    from plyfile import PlyData

    from gaussedit.io import load_scene

    path = shared_data / "scenes" / "fruit_drops_sh3.ply"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    vertex = PlyData.read(str(path))["vertex"]
    strength = np.max([np.abs(vertex[f"f_rest_{i}"]) for i in range(45)], axis=0)
    rows = np.sort(np.argsort(-strength, kind="stable")[:9])  # the most view-dependent Gaussians
    dc = np.stack([vertex[f"f_dc_{c}"][rows] for c in range(3)], axis=-1)  # (9, 3)
    # INRIA layout: f_rest_{c * 15 + k} is coefficient k + 1 of channel c
    rest = np.stack([np.stack([vertex[f"f_rest_{c * 15 + k}"][rows] for c in range(3)], -1) for k in range(15)], 1)
    coeffs = torch.from_numpy(np.concatenate([dc[:, None, :], rest], axis=1).astype(np.float32))
    assert coeffs[:, 1:].abs().max() > 0.01  # real view-dependent colour, not a zero block
    loaded = load_scene(path).sh_coeffs[torch.from_numpy(rows)]
    torch.testing.assert_close(loaded, coeffs, rtol=0, atol=0)  # the loader's (K, 3) layout
    _check_render(renderer_name, coeffs)


@pytest.mark.parametrize("per_view", [False, True])
def test_degree_0_colours_are_the_general_evaluation_bit_for_bit(per_view):
    """sh_colors skips the view directions at degree 0 (Y_00 is a constant): the same bits and gradients as
    clamp_min(sum_k Y_k c_k + 0.5, 0) evaluated through the basis functions, for (N, K, D) and (C, N, K, D)."""
    from gaussedit.render.sh import sh_colors

    g = torch.Generator().manual_seed(3)
    c, n = 3, 257
    means = torch.randn(n, 3, generator=g)
    shape = (c, n, 4, 3) if per_view else (n, 4, 3)  # more coefficients than degree 0 uses
    coeffs = (torch.randn(shape, generator=g) * 2.0).requires_grad_()
    viewmats = look_at(torch.tensor([[3.0 * i - 2.0, 1.0, 4.0] for i in range(c)]), torch.zeros(c, 3))
    fast = sh_colors(0, means, coeffs, viewmats)
    (grad_fast,) = torch.autograd.grad((fast * torch.arange(fast.numel()).reshape(fast.shape)).sum(), coeffs)
    campos = torch.linalg.inv(viewmats)[:, :3, 3]
    full = coeffs if per_view else coeffs[None].expand(c, -1, -1, -1)
    slow = torch.clamp_min(spherical_harmonics(0, means[None] - campos[:, None], full) + 0.5, 0.0)
    (grad_slow,) = torch.autograd.grad((slow * torch.arange(slow.numel()).reshape(slow.shape)).sum(), coeffs)
    assert fast.shape == (c, n, 3) and (fast == 0).any() and (fast > 0).any()  # the clamp is exercised
    assert torch.equal(fast, slow) and torch.equal(grad_fast, grad_slow)
