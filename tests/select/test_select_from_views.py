"""Selections from views (issue 25): one click lifted through every view, masks from elsewhere, the 3D finish."""

from __future__ import annotations

import pytest
import torch
from two_objects import installed_renderer, iou, object_masks, two_objects, views

from gaussedit.errors import ConfigError
from gaussedit.registry import Registry
from gaussedit.scene.gaussians import Gaussians
from gaussedit.segment.protocol import SegmentPrompt
from gaussedit.segment.region_grow import RegionGrowSegmenter
from gaussedit.select.cleanup import complete_hidden, drop_floaters
from gaussedit.select.lifting import LiftConfig, render_views, select_from_masks, select_from_prompt


@pytest.fixture(scope="module", params=["cpu", "torch"])
def renderer(request):
    return installed_renderer(request.param)


@pytest.fixture(scope="module")
def scene():
    return two_objects()


def pixel_of(mask: torch.Tensor) -> tuple[float, float]:
    """The centre of the most interior pixel of a 2D mask (a click a user would make on it)."""
    from scipy import ndimage

    inside = ndimage.distance_transform_edt(mask.numpy() > 0.5)
    y, x = divmod(int(inside.argmax()), mask.shape[1])
    return x + 0.5, y + 0.5


def click(x: float, y: float, *more: tuple[float, float, bool]) -> SegmentPrompt:
    points = [(x, y), *((a, b) for a, b, _ in more)]
    return SegmentPrompt(torch.tensor(points), torch.tensor([True, *(p for _, _, p in more)]))


def test_one_click_lifted_with_four_views_selects_the_object_and_none_of_the_other(renderer, scene):
    gaussians, a = scene
    b = ~a & (gaussians.means[:, 2] > 0.05)
    cameras = views(4)
    truth = object_masks(renderer, gaussians, a, cameras)
    lifted = select_from_prompt(renderer, RegionGrowSegmenter(), gaussians, cameras, 0, click(*pixel_of(truth[0])))
    assert iou(lifted.mask, a) >= 0.95, (iou(lifted.mask, a), int(lifted.mask.sum()), int(a.sum()))
    assert not bool((lifted.mask & b).any())
    assert int((~lifted.seen & a).sum()) > 0.1 * int(a.sum())  # the cube's bottom is hidden: completed in 3D
    for v in range(4):  # the click was carried to every view: each view's mask is the cube as seen there
        assert iou(lifted.masks[v] > 0.5, truth[v] > 0.5) >= 0.9, v


def test_masks_on_eight_views_select_the_object(renderer, scene):
    gaussians, a = scene
    b = ~a & (gaussians.means[:, 2] > 0.05)
    cameras = views(8)
    lifted = select_from_masks(renderer, gaussians, cameras, object_masks(renderer, gaussians, a, cameras))
    assert iou(lifted.mask, a) >= 0.98 and not bool((lifted.mask & b).any())
    without = select_from_masks(renderer, gaussians, cameras, lifted.masks, LiftConfig(complete_hidden=False))
    assert torch.equal(without.mask, lifted.mask & lifted.seen)  # only the seen part without the 3D completion
    assert iou(without.mask, a) < 0.9


def test_a_negative_click_and_a_box_choose_between_the_objects(renderer, scene):
    gaussians, a = scene
    cameras = views(4)
    truth_a = object_masks(renderer, gaussians, a, cameras)[0]
    b_rows = ~a & (gaussians.means[:, 2] > 0.05)
    truth_b = object_masks(renderer, gaussians, b_rows, cameras)[0]
    (xa, ya), (xb, yb) = pixel_of(truth_a), pixel_of(truth_b)
    segmenter = RegionGrowSegmenter()
    box_b = SegmentPrompt(torch.zeros(0, 2), torch.zeros(0, dtype=torch.bool),
                          torch.tensor([xb - 12, yb - 12, xb + 12, yb + 12]))  # fmt: skip
    lifted = select_from_prompt(renderer, segmenter, gaussians, cameras, 0, box_b)
    assert iou(lifted.mask, b_rows) >= 0.95 and not bool((lifted.mask & a).any())
    both = select_from_prompt(renderer, segmenter, gaussians, cameras, 0, click(xa, ya, (xb, yb, False)))
    assert iou(both.mask, a) >= 0.95 and not bool((both.mask & b_rows).any())


def test_a_click_on_the_background_or_outside_the_view_is_refused(renderer, scene):
    gaussians, _ = scene
    cameras = views(2)
    segmenter = RegionGrowSegmenter()
    with pytest.raises(ConfigError, match="selects nothing"):
        select_from_prompt(renderer, segmenter, gaussians, cameras, 0, click(1.5, 1.5))  # white sky
    with pytest.raises(ConfigError, match=r"outside view 0 \(96x96"):
        select_from_prompt(renderer, segmenter, gaussians, cameras, 0, click(96.0, 10.0))
    with pytest.raises(ConfigError, match="view 2 does not exist"):
        select_from_prompt(renderer, segmenter, gaussians, cameras, 2, click(10.0, 10.0))


def test_rendered_views_are_what_gaussedit_render_writes(renderer, scene):
    from gaussedit.render import render_gaussians

    gaussians, _ = scene
    cameras = views(2)
    rendered = render_views(renderer, gaussians, cameras)
    with torch.no_grad():
        images, alphas, _ = render_gaussians(renderer, gaussians, cameras, backgrounds=torch.ones(2, 3))
    torch.testing.assert_close(rendered.images, images.clamp(0, 1))
    torch.testing.assert_close(rendered.alphas, alphas[..., 0])
    assert float(rendered.depths[rendered.alphas < 1e-3].abs().max()) == 0.0
    assert 3.0 < float(rendered.depths[rendered.alphas > 0.9].median()) < 5.0  # the cameras are 4 away


def flat_layers(gap: float) -> Gaussians:
    """Two flat 9 x 9 layers of splats 0.1 apart in their plane and ``gap`` apart in z."""
    xs = torch.arange(9) * 0.1
    grid = torch.stack(torch.meshgrid(xs, xs, indexing="ij"), -1).reshape(-1, 2)
    means = torch.cat([torch.cat([grid, torch.full((81, 1), z)], 1) for z in (0.0, gap)])
    scales = torch.tensor([0.06, 0.06, 0.003]).expand(162, 3)
    return Gaussians.from_rgb(means, torch.full((162, 3), 0.5), scales=scales, opacities=0.9)


def test_hidden_gaussians_take_the_label_of_the_layer_they_continue():
    layers = flat_layers(gap=0.08)  # nearer than the neighbours within a layer
    top = torch.arange(162) >= 81
    decided = torch.zeros(162, dtype=torch.bool)
    decided[[0, 81]] = True  # one seen splat per layer, at a corner: the rest is hidden
    selected = complete_hidden(layers, top, decided)
    assert torch.equal(selected, top)  # each layer follows its own seen splat, not the one just above or below
    assert torch.equal(complete_hidden(layers, top, torch.ones(162, dtype=torch.bool)), top)


def test_floaters_far_from_the_selection_are_dropped():
    layers = flat_layers(gap=0.08)
    stray = Gaussians.from_rgb(torch.tensor([[5.0, 5.0, 5.0]]), torch.full((1, 3), 0.5),
                               scales=torch.full((1, 3), 0.01), opacities=0.9)  # fmt: skip
    scene = Gaussians.concat([layers, stray])
    selected = torch.ones(len(scene), dtype=torch.bool)
    kept = drop_floaters(scene, selected)
    assert torch.equal(kept, torch.arange(len(scene)) < 162)
    assert torch.equal(drop_floaters(scene, selected, min_share=0.0), selected)


def test_a_click_on_the_plants_pot_selects_the_pot_and_not_the_leaves(shared_data):
    from gaussedit.cameras import orbit_views
    from gaussedit.io import load_scene
    from gaussedit.scene.gaussians import sh_dc_to_rgb
    from gaussedit.scene.stats import robust_bounds

    path = shared_data / "splat" / "plant.splat"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    plant = load_scene(path)
    center, extent = robust_bounds(plant)
    cameras = orbit_views(8, center=center, radius=float(extent.norm()) * 1.1, elevation_deg=20.0, fov_deg=50.0,
                          width=128, height=128, up_axis="-y")  # what gaussedit render writes at --size 128
    renderer = Registry().create("renderer", "cpu" if "cpu" in Registry().names("renderer") else "torch")
    lifted = select_from_prompt(renderer, RegionGrowSegmenter(), plant, cameras, 0, click(65.0, 105.0))
    rgb = sh_dc_to_rgb(plant.sh_dc).clamp(0, 1)
    green = (rgb[:, 1] > rgb[:, 0] + 0.04) & (rgb[:, 1] > rgb[:, 2])  # leaves and stems
    dark = rgb.max(dim=1).values < 0.3  # the soil
    pot, seen = lifted.mask, lifted.mask & lifted.seen
    assert int(seen.sum()) > 3000
    assert float(green[pot].float().mean()) < 0.03  # no leaf, seen or hidden
    assert float(dark[seen].float().mean()) < 0.02  # none of the soil's surface (splats buried in it go with the pot)
    assert float(rgb[seen].mean()) > 0.6  # a white pot
    height = plant.means[:, 1]  # -y is up: the pot is the bottom part of the scene
    assert float(height[pot].quantile(0.02)) > float(height[green].median())
