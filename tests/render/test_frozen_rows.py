"""Frozen rows in the ``cpu`` renderer (issue 14): the first K Gaussians need no gradients, and nothing else moves.

``frozen_rows=K`` reaches the kernels in two ways: through ``rasterize`` (the core projects the prefix without
autograd and tells ``composite`` through ``Splats.frozen_rows``), and directly (``RasterizeToPixels`` and the
fused projection with every row differentiable, the kernels' own skipping). Either way the renders and the
gradients of the rows >= K are those of ``frozen_rows=0`` bit for bit, the frozen rows get zeros, and the
renders still agree with the ``torch`` reference.
"""

from __future__ import annotations

import pytest
import torch
from gaussedit_cpu import kernels
from gaussedit_cpu.projection import project_gaussians_fused
from gaussedit_cpu.renderer import CpuRenderer, CpuRendererConfig, RasterizeToPixels
from render_helpers import PARAMS, assert_match, random_scene, render

from gaussedit.render.core import make_splats
from gaussedit.render.reference import TorchRenderer

CPU = CpuRenderer(CpuRendererConfig(num_threads=2, chunk_size=1))


def _frozen_scene(n_cams: int, sh_degree: int | None, seed: int):
    scene = random_scene(900, seed=seed, width=56, height=44, n_cams=n_cams, sh_degree=sh_degree, backgrounds=True)
    scene.scales[::7] *= 4  # some large ones: long tile lists, frozen and live Gaussians interleaved in depth
    return scene


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.shape == b.shape and torch.equal(a.contiguous().view(torch.int32), b.contiguous().view(torch.int32))


@pytest.mark.parametrize(
    "n_cams, sh_degree, k, mode",
    [(1, None, 600, "RGB"), (2, 1, 300, "RGB"), (3, 3, 899, "RGB"), (2, None, 450, "RGB+ED"), (2, 0, 1, "D")],
)
def test_rasterize_frozen_rows_change_no_other_bit(n_cams, sh_degree, k, mode):
    scene = _frozen_scene(n_cams, sh_degree, seed=n_cams + k)
    free = render(CPU, scene, render_mode=mode)
    scene.kwargs = {"frozen_rows": k}
    frozen = render(CPU, scene, render_mode=mode)
    assert _same_bits(frozen[0], free[0]) and _same_bits(frozen[1], free[1])
    for name in PARAMS:
        g_free, g_frozen = free[3][name], frozen[3][name]
        assert g_free[k:].abs().sum() > 0 or (name == "colors" and mode == "D"), name  # D: no colour
        assert _same_bits(g_frozen[k:], g_free[k:]), f"{name}: rows >= K differ"
        assert (g_frozen[:k] == 0).all(), f"{name}: frozen rows got a gradient"


@pytest.mark.parametrize("n_cams, d, k", [(1, 3, 500), (2, 3, 250), (2, 5, 700), (3, 1, 1)])
def test_compositing_backward_skips_frozen_rows(n_cams, d, k):
    """The kernels' own skipping: every row differentiable, ``frozen`` only tells the backward what to skip."""
    scene = _frozen_scene(n_cams, None, seed=10 + k)
    proj = project_gaussians_fused(
        scene.means, scene.quats, scene.scales, scene.opacities, scene.viewmats, scene.Ks, scene.width,
        scene.height, eps2d=0.3, near_plane=0.01, far_plane=1e10,
    )  # fmt: skip
    g = torch.Generator().manual_seed(k)
    colors = torch.rand(n_cams, 900, d, generator=g)
    splats = make_splats(
        proj, scene.means, scene.opacities, colors, scene.viewmats, scene.width, scene.height,
        tile_size=kernels.TILE, sh_degree=None, backgrounds=None, render_mode="RGB",
    )  # fmt: skip
    c, n = splats.opacities.shape
    bins = kernels.bin_tiles(
        proj.means2d.detach().numpy(), proj.radii.numpy(), proj.depths.detach().numpy(),
        proj.conics.detach().numpy().reshape(c * n, 3), splats.opacities.detach().numpy().reshape(c * n),
        splats.tiles_x, splats.tiles_y,
    )  # fmt: skip
    grid = (splats.width, splats.height, splats.tile_size, splats.tiles_x, splats.tiles_y)
    w_c = torch.randn(c, scene.height, scene.width, d, generator=g)
    w_a = torch.randn(c, scene.height, scene.width, 1, generator=g)
    results = []
    for frozen in (0, k):
        leaves = [t.detach().clone().requires_grad_(True) for t in (proj.means2d, proj.conics, colors, splats.opacities)]
        img, alpha = RasterizeToPixels.apply(*leaves, bins, grid, (2, 1), frozen)
        ((img * w_c).sum() + (alpha * w_a).sum()).backward()
        results.append((img.detach(), alpha.detach(), [t.grad for t in leaves]))
    (img0, alpha0, grads0), (img1, alpha1, grads1) = results
    assert _same_bits(img0, img1) and _same_bits(alpha0, alpha1)
    for name, g0, g1 in zip(("means2d", "conics", "colors", "opacities"), grads0, grads1):
        assert g0[:, k:].abs().sum() > 0, name
        assert _same_bits(g1[:, k:], g0[:, k:]), f"{name}: rows >= K differ"
        assert (g1[:, :k] == 0).all(), f"{name}: frozen rows got a gradient"


@pytest.mark.parametrize("n_cams, k", [(1, 400), (3, 899)])
def test_fused_projection_backward_skips_frozen_rows(n_cams, k):
    scene = _frozen_scene(n_cams, None, seed=20 + k)
    results = []
    for frozen in (0, k):
        leaves = [getattr(scene, name).clone().requires_grad_(True) for name in ("means", "quats", "scales")]
        proj = project_gaussians_fused(
            *leaves, scene.opacities, scene.viewmats, scene.Ks, scene.width, scene.height,
            eps2d=0.3, near_plane=0.01, far_plane=1e10, frozen_rows=frozen,
        )  # fmt: skip
        g = torch.Generator().manual_seed(5)
        loss = sum((t * torch.randn(t.shape, generator=g)).sum() for t in (proj.means2d, proj.conics, proj.depths))
        loss.backward()
        results.append([t.grad for t in leaves])
    for name, g0, g1 in zip(("means", "quats", "scales"), *results):
        assert _same_bits(g1[k:], g0[k:]), f"{name}: rows >= K differ"
        assert (g1[:k] == 0).all(), f"{name}: frozen rows got a gradient"


@pytest.mark.parametrize("sh_degree", [None, 2])
def test_frozen_rows_agree_with_the_torch_reference(sh_degree):
    scene = random_scene(500, seed=30, width=40, height=36, n_cams=2, sh_degree=sh_degree, backgrounds=True)
    scene.kwargs = {"frozen_rows": 320}
    got, ref = render(CPU, scene), render(TorchRenderer(), scene)
    assert (got[3]["means"][:320] == 0).all() and (ref[3]["means"][:320] == 0).all()
    assert_match(got, ref, what="frozen rows, cpu vs torch")


def test_all_rows_frozen_and_none():
    scene = random_scene(200, seed=40, width=24, height=20)
    scene.kwargs = {"frozen_rows": 200}
    _, alphas, _, grads = render(CPU, scene)
    assert alphas.max() > 0
    assert all((grads[name] == 0).all() for name in PARAMS)


@pytest.mark.parametrize("n_cams, sh_degree, k", [(2, 1, 500), (3, None, 899), (1, 0, 1)])
def test_one_pass_prefix_render_is_the_separate_render(n_cams, sh_degree, k):
    """rasterize_with_prefix with the prefix composited in the main pass: the bits of two rasterize calls."""
    from gaussedit_cpu.renderer import build_renderer

    scene = _frozen_scene(n_cams, sh_degree, seed=50 + k)
    one_pass = build_renderer(CpuRendererConfig(num_threads=2, chunk_size=1, one_pass_prefix=True))
    two_calls = CpuRenderer(CpuRendererConfig(num_threads=2, chunk_size=1))
    results = []
    for renderer in (one_pass, two_calls):
        leaves = {name: getattr(scene, name).detach().clone().requires_grad_(True) for name in PARAMS}
        main, prefix = renderer.rasterize_with_prefix(
            *(leaves[name] for name in PARAMS), scene.viewmats, scene.Ks, scene.width, scene.height,
            sh_degree=sh_degree, backgrounds=scene.backgrounds, frozen_rows=k,
            prefix_backgrounds=scene.backgrounds, prefix_render_mode="RGB+ED",
        )  # fmt: skip
        (main[0].square().sum() + main[1].sum()).backward()
        results.append((main, prefix, {name: leaves[name].grad for name in PARAMS}))
    (m1, p1, g1), (m2, p2, g2) = results
    assert p1[0].shape[-1] == 4 and not p1[0].requires_grad
    for a, b in ((m1[0], m2[0]), (m1[1], m2[1]), (p1[0], p2[0]), (p1[1], p2[1])):
        assert _same_bits(a, b)
    assert p1[2]["seconds"] == 0.0 and p2[2]["seconds"] > 0.0
    for name in PARAMS:
        assert _same_bits(g1[name], g2[name]), name
