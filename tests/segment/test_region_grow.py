"""The built-in segmenter ``region-grow`` and the segmenter conformance check (issue 25)."""

from __future__ import annotations

import pytest
import torch

from gaussedit.errors import ConfigError
from gaussedit.registry import ComponentSpec, EmptyConfig, Registry
from gaussedit.segment.protocol import SegmentPrompt
from gaussedit.segment.region_grow import RegionGrowConfig, RegionGrowSegmenter
from gaussedit.testing import ConformanceError, check_segmenter
from gaussedit.testing.segment_check import two_shapes_view


def prompt(*points: tuple[float, float, bool], box=None) -> SegmentPrompt:
    return SegmentPrompt(torch.tensor([(x, y) for x, y, _ in points]).reshape(-1, 2),
                         torch.tensor([p for *_, p in points], dtype=torch.bool), box)  # fmt: skip


def test_region_grow_passes_the_kit_with_its_semantic_checks():
    report = check_segmenter("region-grow", semantic=True)
    assert "segment-semantic" in report.checks and "call-deterministic" in report.checks
    assert "region-grow" in Registry().names("segmenter")


def test_a_click_masks_the_shape_it_is_on_with_its_blended_edge():
    image, depth, alpha, disc, square = two_shapes_view()
    mask = RegionGrowSegmenter().segment(image, prompt((19.5, 24.5, True)), depth=depth, alpha=alpha)
    assert mask.dtype == torch.float32 and mask.shape == disc.shape
    assert torch.equal(mask > 0.5, disc)
    soft = image.clone()  # a one-pixel ring 70 % red, 30 % white round the disc: more than half covered
    ring = torch.nn.functional.max_pool2d(disc[None, None].float(), 3, 1, 1)[0, 0].bool() & ~disc
    soft[ring] = 0.7 * torch.tensor([0.85, 0.15, 0.1]) + 0.3
    grown = RegionGrowSegmenter().segment(soft, prompt((19.5, 24.5, True)))
    assert torch.equal(grown > 0.5, disc | ring)


def test_a_depth_edge_separates_two_objects_of_one_colour():
    image, depth, alpha, disc, square = two_shapes_view()
    image[square] = image[disc][0]  # the square red too, and touching the disc
    bridge = torch.zeros_like(disc)
    bridge[22:27, 25:40] = True  # a red bar from the disc to the square, at the disc's depth
    image[bridge] = image[disc][0]
    depth = torch.where(bridge | disc, 2.0, torch.where(square, 3.0, 0.0))
    alpha = (disc | square | bridge).float()
    segmenter = RegionGrowSegmenter()
    with_depth = segmenter.segment(image, prompt((19.5, 24.5, True)), depth=depth, alpha=alpha) > 0.5
    without = segmenter.segment(image, prompt((19.5, 24.5, True)), alpha=alpha) > 0.5
    assert bool(without[square].all())  # one red blob without depth
    assert not bool(with_depth[square].any()) and bool(with_depth[disc].all())


def test_a_negative_point_splits_a_region_and_a_box_bounds_it():
    image = torch.ones(20, 40, 3)
    image[5:15, 5:35] = torch.tensor([0.2, 0.6, 0.2])  # one green bar
    segmenter = RegionGrowSegmenter()
    whole = segmenter.segment(image, prompt((8.5, 10.5, True))) > 0.5
    assert int(whole.sum()) == 300
    left = segmenter.segment(image, prompt((8.5, 10.5, True), (31.5, 10.5, False))) > 0.5
    assert bool(left[10, 5:12].all()) and not bool(left[10, 28:35].any())
    boxed = segmenter.segment(image, prompt(box=torch.tensor([2.0, 2.0, 20.0, 18.0]))) > 0.5
    assert bool(boxed[5:15, 5:20].all()) and not bool(boxed[:, 20:].any())
    alpha = (image[..., 0] < 1).float()
    assert not bool((segmenter.segment(image, prompt((1.5, 1.5, True)), alpha=alpha) > 0.5).any())  # background


def test_same_inputs_same_mask_and_the_fingerprint_follows_the_settings():
    image, depth, alpha, *_ = two_shapes_view()
    a = RegionGrowSegmenter().segment(image, prompt((19.5, 24.5, True)), depth=depth, alpha=alpha)
    b = RegionGrowSegmenter().segment(image, prompt((19.5, 24.5, True)), depth=depth, alpha=alpha)
    assert torch.equal(a, b)
    assert RegionGrowSegmenter().fingerprint != RegionGrowSegmenter(RegionGrowConfig(colour_tolerance=5.0)).fingerprint


@pytest.mark.parametrize("params, message", [
    ({"colour_tolerance": 0}, "colour_tolerance"),
    ({"min_alpha": 2.0}, "min_alpha"),
    ({"seed_radius": -1}, "seed_radius"),
])  # fmt: skip
def test_bad_settings_are_one_line(params, message):
    with pytest.raises(ConfigError, match=message):
        Registry().create("segmenter", "region-grow", params)


@pytest.mark.parametrize("kwargs, message", [
    ({"points": [[1.0, 2.0]], "labels": [True, False]}, "one label each"),
    ({"points": [[1.0, 2.0]], "labels": [False]}, "needs a positive point"),
    ({"points": [[float("nan"), 2.0]], "labels": [True]}, "finite"),
    ({"points": [], "labels": [], "box": [5.0, 5.0, 5.0, 9.0]}, "is empty"),
])  # fmt: skip
def test_bad_prompts_are_one_line(kwargs, message):
    with pytest.raises(ConfigError, match=message):
        SegmentPrompt(torch.tensor(kwargs["points"]).reshape(-1, 2), torch.tensor(kwargs["labels"], dtype=torch.bool),
                      kwargs.get("box"))  # fmt: skip


def test_a_prompt_outside_the_image_names_the_image_range():
    with pytest.raises(ConfigError, match=r"outside view 3 \(64x48: x in \[0, 64\)"):
        prompt((64.0, 3.0, True)).check_inside(64, 48, "view 3")
    with pytest.raises(ConfigError, match="reaches outside"):
        prompt(box=torch.tensor([0.0, 0.0, 65.0, 10.0])).check_inside(64, 48)


class _Broken:
    name, fingerprint = "broken", "0"

    def __init__(self, mode: str) -> None:
        self.mode = mode

    def segment(self, image, prompt, *, depth=None, alpha=None):
        h, w = image.shape[:2]
        if self.mode == "size":
            return torch.zeros(h // 2, w)
        if self.mode == "range":
            return torch.full((h, w), 2.0)
        if self.mode == "rng":
            return torch.rand(h, w)
        if self.mode == "inplace":
            image[0, 0] = 0.0
        return torch.zeros(h, w)


@pytest.mark.parametrize("mode, check", [("size", "segment"), ("range", "segment"), ("rng", "call-leaves-global-rng"),
                                         ("inplace", "segment-inputs")])  # fmt: skip
def test_the_kit_names_what_a_broken_segmenter_breaks(mode, check):
    spec = ComponentSpec(kind="segmenter", description="x", config=EmptyConfig,
                         build=lambda c, ctx, m=mode: _Broken(m))  # fmt: skip
    with pytest.raises(ConformanceError, match=rf"\[{check}\]"):
        check_segmenter(spec)


def test_a_segmenter_without_semantics_fails_only_the_semantic_check():
    spec = ComponentSpec(kind="segmenter", description="x", config=EmptyConfig,
                         build=lambda c, ctx: _Broken("ok"))  # fmt: skip
    assert "segment" in check_segmenter(spec).checks  # all zeros is a valid mask
    with pytest.raises(ConformanceError, match=r"\[segment-semantic\].*0% of the disc"):
        check_segmenter(spec, semantic=True)
