"""The ``cpu`` kernels blend backgrounds in the compositing pass (``blends_backgrounds``): the renders are those of
blending afterwards in torch bit for bit, the gradients agree, and a background that needs a gradient gets it."""

from __future__ import annotations

import pytest
import torch
from gaussedit_cpu.renderer import CpuRenderer, CpuRendererConfig, OnePassPrefixCpuRenderer
from render_helpers import PARAMS, random_scene, rel_l2, render


class BlendAfterwards(CpuRenderer):
    """The same kernels, the background left to finish_render's torch blend (the path before)."""

    def blends_backgrounds(self, splats):
        return False


def _same_bits(a: torch.Tensor, b: torch.Tensor) -> bool:
    return a.shape == b.shape and torch.equal(a.contiguous().view(torch.int32), b.contiguous().view(torch.int32))


@pytest.mark.parametrize("mode, sh_degree, n_cams", [("RGB", None, 2), ("RGB+ED", 1, 3), ("RGB+D", None, 1)])
def test_blending_in_the_kernels_is_blending_afterwards(mode, sh_degree, n_cams):
    scene = random_scene(700, seed=n_cams, width=48, height=40, n_cams=n_cams, sh_degree=sh_degree, backgrounds=True)
    config = CpuRendererConfig(num_threads=2, chunk_size=1)
    fused, after = render(CpuRenderer(config), scene, render_mode=mode), render(BlendAfterwards(config), scene,
                                                                                  render_mode=mode)  # fmt: skip
    assert _same_bits(fused[0], after[0]) and _same_bits(fused[1], after[1])
    assert (fused[1] < 0.5).any()  # some background shows
    for name in PARAMS:
        assert rel_l2(fused[3][name], after[3][name]) < 1e-5, name


def test_the_prefix_render_is_blended_over_its_own_background():
    scene = random_scene(600, seed=4, width=40, height=32, n_cams=2, backgrounds=True)
    args = [getattr(scene, k) for k in PARAMS] + [scene.viewmats, scene.Ks, scene.width, scene.height]
    kw = {"backgrounds": scene.backgrounds, "frozen_rows": 350, "prefix_backgrounds": scene.backgrounds.flip(1)}
    config = CpuRendererConfig(num_threads=2)
    one_pass = OnePassPrefixCpuRenderer(config).rasterize_with_prefix(*args, **kw)
    two = BlendAfterwards(config).rasterize_with_prefix(*args, **kw)  # two composite calls, torch blends
    for a, b in zip(one_pass, two):
        assert _same_bits(a[0].detach(), b[0].detach()) and _same_bits(a[1].detach(), b[1].detach())


def test_a_background_that_needs_a_gradient_gets_it():
    scene = random_scene(300, seed=2, width=32, height=24, n_cams=2, backgrounds=True)
    renderer = CpuRenderer(CpuRendererConfig(num_threads=1))
    bg = scene.backgrounds.clone().requires_grad_()
    args = [getattr(scene, k) for k in PARAMS] + [scene.viewmats, scene.Ks, scene.width, scene.height]
    renders, alphas, _ = renderer.rasterize(*args, backgrounds=bg)
    renders.sum().backward()
    want = (1.0 - alphas.detach()).sum(dim=(1, 2)).expand(-1, 3)  # d sum / d background per camera and channel
    assert bg.grad is not None and torch.allclose(bg.grad, want, rtol=1e-5)
