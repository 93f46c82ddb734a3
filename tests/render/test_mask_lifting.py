"""Lifting 2D masks to Gaussians (gaussedit/render/mask_lifting.py) on a scene with two objects on a ground."""

from __future__ import annotations

import pytest
import torch

from two_objects import SIZE, installed_renderer, iou, object_masks, two_objects, views

from gaussedit.errors import ConfigError
from gaussedit.registry import Registry
from gaussedit.render import render_gaussians
from gaussedit.render.mask_lifting import check_masks, lift_masks, mask_weights


@pytest.fixture(scope="module", params=["torch", "cpu"])
def renderer(request):
    return installed_renderer(request.param)


@pytest.mark.parametrize("n_views, least", [(4, 0.95), (8, 0.98)])
def test_masks_of_one_object_select_its_gaussians_and_none_of_the_other(renderer, n_views, least):
    scene, a = two_objects()
    b = ~a & (scene.means[:, 2] > 0.05)  # B: the other cube (the ground is at z = 0)
    cameras = views(n_views)
    weights = mask_weights(renderer, scene, cameras, object_masks(renderer, scene, a, cameras))
    seen = weights.seen()  # what the views show: a mask can only select those (the cubes' bottoms are hidden)
    selected = weights.selected()
    truth = a & seen
    assert iou(selected, truth) >= least, (iou(selected, truth), int(selected.sum()), int(truth.sum()))
    assert not bool((selected & b).any())  # none of the other object's
    assert int(seen[a].sum()) >= 0.8 * int(a.sum())  # most of A is seen, so the test is not vacuous


def test_the_weights_are_the_renders_own(renderer):
    """Σ over Gaussians of the weights at a pixel is that pixel's alpha: the weights sum to the rendered alpha."""
    scene, a = two_objects()
    cameras = views(1)
    ones = torch.ones(1, SIZE, SIZE)
    weights = mask_weights(renderer, scene, cameras, ones)
    with torch.no_grad():
        _, alphas, _ = render_gaussians(renderer, scene, cameras)
    assert float(weights.outside.abs().max()) < 1e-6
    torch.testing.assert_close(weights.inside.sum(), alphas.sum().double(), rtol=1e-4, atol=1e-3)


def test_the_cpu_kernels_and_the_torch_reference_agree():
    registry = Registry()
    if "cpu" not in registry.names("renderer"):
        pytest.skip("the cpu renderer is not installed")
    scene, a = two_objects()
    cameras = views(2)
    cpu, ref = registry.create("renderer", "cpu"), registry.create("renderer", "torch")
    masks = object_masks(ref, scene, a, cameras)
    w_cpu, w_ref = mask_weights(cpu, scene, cameras, masks), mask_weights(ref, scene, cameras, masks)
    torch.testing.assert_close(w_cpu.inside, w_ref.inside, rtol=1e-3, atol=1e-4)
    torch.testing.assert_close(w_cpu.outside, w_ref.outside, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("masks, message", [
    (torch.ones(2, SIZE, SIZE // 2), r"expected one 96x96 mask per view"),
    (torch.ones(3, SIZE, SIZE), r"expected one 96x96 mask per view"),
    (torch.full((2, SIZE, SIZE), 2.0), r"must lie in \[0, 1\]"),
])  # fmt: skip
def test_masks_of_the_wrong_size_or_values_are_one_line(masks, message):
    with pytest.raises(ConfigError, match=message):
        check_masks(masks, views(2))


def test_a_threshold_outside_its_range_is_refused():
    scene, a = two_objects()
    with pytest.raises(ConfigError, match="threshold"):
        lift_masks(Registry().create("renderer", "torch"), scene, views(1), torch.zeros(1, SIZE, SIZE), threshold=1.5)


class _RasterizeOnly:
    """A renderer with ``rasterize`` alone (no ``mask_weights`` capability): the weights come by autograd."""

    def __init__(self, base) -> None:
        self.base = base

    def rasterize(self, *args, **kwargs):
        return self.base.rasterize(*args, **kwargs)


def test_the_renderers_own_weights_equal_the_colour_gradients(renderer):
    """The ``mask_weights`` capability (cpu: a forward-only kernel; torch: the composite's gradient) gives what
    the autograd path through ``rasterize`` gives, on masks with soft values."""
    from gaussedit.protocols import MASK_WEIGHTS, renderer_capabilities

    assert MASK_WEIGHTS in renderer_capabilities(renderer)
    assert MASK_WEIGHTS not in renderer_capabilities(_RasterizeOnly(renderer))
    scene, a = two_objects()
    cameras = views(3)
    masks = object_masks(renderer, scene, a, cameras)
    masks = 0.8 * masks + 0.1 * torch.rand(masks.shape, generator=torch.Generator().manual_seed(0))
    direct, by_gradient = mask_weights(renderer, scene, cameras, masks), mask_weights(_RasterizeOnly(renderer), scene,
                                                                                    cameras, masks)  # fmt: skip
    assert float(direct.inside.sum()) > 10 and float(direct.outside.sum()) > 10
    torch.testing.assert_close(direct.inside, by_gradient.inside, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(direct.outside, by_gradient.outside, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(direct.footprint, by_gradient.footprint, rtol=1e-6, atol=1e-9)


def test_the_mask_weights_method_checks_the_masks_shape(renderer):
    from gaussedit.render.errors import RenderInputError

    scene, _ = two_objects()
    cameras = views(2)
    with pytest.raises(RenderInputError, match=r"expected \(2, 96, 96\)"):
        renderer.mask_weights(scene.means, scene.quats, scene.scales, scene.opacities, cameras.viewmats, cameras.Ks,
                              SIZE, SIZE, torch.ones(1, SIZE, SIZE))  # fmt: skip


class _NoMeta:
    """A renderer that reports no projection in its meta (the footprint falls back to gaussedit's own)."""

    def __init__(self, base) -> None:
        self.base = base

    def rasterize(self, *args, **kwargs):
        renders, alphas, _ = self.base.rasterize(*args, **kwargs)
        return renders, alphas, {}


def test_the_footprint_is_the_renders_own_projection_or_gaussedits(renderer):
    from gaussedit.render.mask_lifting import unoccluded_footprint

    scene, a = two_objects()
    cameras = views(3)
    masks = torch.ones(3, SIZE, SIZE)
    expected = unoccluded_footprint(scene, cameras)
    from_meta = mask_weights(renderer, scene, cameras, masks).footprint
    fallback = mask_weights(_NoMeta(renderer), scene, cameras, masks).footprint
    assert float(expected.sum()) > 0
    torch.testing.assert_close(from_meta, expected, rtol=1e-5, atol=1e-9)
    torch.testing.assert_close(fallback, expected, rtol=1e-12, atol=1e-12)
