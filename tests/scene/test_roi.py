"""ROI shapes, spec parsing, and the G_in / G_n split."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gaussedit.scene.roi import AxisAlignedBox, OrientedBox, Sphere, parse_roi, roi_from_mapping, split_scene
from gaussedit.errors import ConfigError
from gaussedit.scene import Gaussians

EPS = 1e-6


def scene(n: int = 1000, seed: int = 0, sh_degree: int = 1) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * 4 - 2  # in [-2, 2)^3
    gs = Gaussians.from_rgb(means, torch.rand(n, 3, generator=g), scales=0.05, sh_degree=sh_degree)
    gs.sh_rest.normal_(generator=g)
    gs.extras["nx"] = np.arange(n, dtype=np.float32)
    return gs


# ---------------------------------------------------------------------------------------------- containment
def test_axis_aligned_box_contains():
    box = AxisAlignedBox([-1.0, 0.0, 2.0], [1.0, 0.5, 3.0])
    pts = torch.tensor([
        [0.0, 0.25, 2.5],      # centre
        [1.0, 0.5, 3.0],       # corner (closed)
        [-1.0, 0.0, 2.0],      # other corner
        [1.0 + EPS, 0.25, 2.5], [0.0, -EPS, 2.5], [0.0, 0.25, 3.0 + EPS], [0.0, 0.25, 2.0 - EPS],
        [1.0 - EPS, 0.5 - EPS, 3.0 - EPS],
    ], dtype=torch.float64)  # fmt: skip
    assert box.contains(pts).tolist() == [True, True, True, False, False, False, False, True]
    assert torch.equal(box.center, torch.tensor([0.0, 0.25, 2.5], dtype=torch.float64))
    assert torch.equal(box.half_extents, torch.tensor([1.0, 0.25, 0.5], dtype=torch.float64))
    assert torch.equal(box.rotation, torch.eye(3, dtype=torch.float64))
    assert box.radius_scale == pytest.approx(math.sqrt(1 + 0.0625 + 0.25))
    assert box.contains(pts.float()).dtype == torch.bool


def test_sphere_contains():
    sphere = Sphere([1.0, 1.0, 1.0], 0.5)
    d = torch.nn.functional.normalize(torch.randn(50, 3, generator=torch.Generator().manual_seed(0),
                                                  dtype=torch.float64), dim=1)  # fmt: skip
    center = torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)
    assert sphere.contains(center + d * (0.5 - EPS)).all()
    assert not sphere.contains(center + d * (0.5 + EPS)).any()
    assert sphere.radius_scale == 0.5 and torch.equal(sphere.half_extents, torch.full((3,), 0.5, dtype=torch.float64))


def test_rotated_box_contains():
    # 45° about z: the local x axis points along world (1, 1, 0) / sqrt(2).
    q = [math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)]
    obb = OrientedBox([0.0, 0.0, 0.0], [2.0, 0.5, 1.0], q)
    diag = torch.tensor([1.0, 1.0, 0.0], dtype=torch.float64) / math.sqrt(2)
    side = torch.tensor([-1.0, 1.0, 0.0], dtype=torch.float64) / math.sqrt(2)
    pts = torch.stack([
        diag * (2.0 - EPS), diag * (2.0 + EPS), side * (0.5 - EPS), side * (0.5 + EPS),
        torch.tensor([0.0, 0.0, 1.0 - EPS], dtype=torch.float64),
        torch.tensor([0.0, 0.0, 1.0 + EPS], dtype=torch.float64),
        torch.tensor([1.2, 0.0, 0.0], dtype=torch.float64),  # inside the unrotated box, outside the rotated one
    ])  # fmt: skip
    assert obb.contains(pts).tolist() == [True, False, True, False, True, False, False]
    assert AxisAlignedBox([-2, -0.5, -1], [2, 0.5, 1]).contains(pts[-1:]).item()
    assert torch.allclose(obb.rotation[:, 0], diag)
    # The same box from its 3x3 matrix.
    same = OrientedBox([0.0, 0.0, 0.0], [2.0, 0.5, 1.0], obb.rotation)
    assert torch.equal(same.contains(pts), obb.contains(pts))
    assert torch.allclose(same.quaternion, obb.quaternion, atol=1e-12)
    lo, hi = obb.world_bounds()
    extent = 2.0 / math.sqrt(2) + 0.5 / math.sqrt(2)
    assert torch.allclose(hi, torch.tensor([extent, extent, 1.0], dtype=torch.float64))
    assert torch.allclose(lo, -hi)


@pytest.mark.parametrize(
    "roi",
    [
        AxisAlignedBox([-1, 0, 0], [1, 2, 0.5]),
        Sphere([0.5, -0.5, 1.0], 0.7),
        OrientedBox([1, 2, 3], [0.5, 1.0, 0.25], [0.9, 0.1, -0.3, 0.2]),
    ],
)
def test_sample_uniform_inside_and_seeded(roi):
    a = roi.sample_uniform(4000, torch.Generator().manual_seed(5))
    b = roi.sample_uniform(4000, torch.Generator().manual_seed(5))
    assert a.shape == (4000, 3) and a.dtype == torch.float32 and torch.equal(a, b)
    assert roi.contains(roi.sample_uniform(4000, torch.Generator().manual_seed(5), dtype=torch.float64)).all()
    # Uniform by volume: the mean is the centre, and points spread over the whole region.
    assert torch.allclose(a.double().mean(0), roi.center, atol=0.05 * roi.radius_scale)
    local = (a.double() - roi.center) @ roi.rotation
    assert (local.abs().max(0).values > 0.9 * roi.half_extents).all()


# ---------------------------------------------------------------------------------------------- parsing
def test_parse_good_specs_round_trip():
    box = parse_roi("box:-1,-2,-3,1,2,3")
    assert isinstance(box, AxisAlignedBox) and torch.equal(box.max, torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
    assert parse_roi(" AABB: -1, -2, -3, 1, 2, 3 ") == box
    sphere = parse_roi("sphere:0.5,0,1e-1,2")
    assert isinstance(sphere, Sphere) and sphere.radius == 2.0
    obb = parse_roi("obb:0,0,0,1,2,3,2,0,0,0")  # quaternion normalised
    assert isinstance(obb, OrientedBox)
    assert torch.equal(obb.quaternion, torch.tensor([1.0, 0, 0, 0], dtype=torch.float64))
    tricky = OrientedBox([0.1, 0.2, 0.3], [1 / 3, 0.7, 2.0], [0.3, -0.4, 0.5, 0.6])
    for roi in (box, sphere, obb, tricky, AxisAlignedBox([0.1, 0.2, 0.3], [1 / 3, 0.7, 2.0])):
        again = parse_roi(roi.to_spec())
        assert again == roi and again.to_spec() == roi.to_spec()
        assert torch.equal(again.center, roi.center) and torch.equal(again.rotation, roi.rotation)


@pytest.mark.parametrize(
    "spec, match",
    [
        ("box:1,2,3,4,5", r"has 5 numbers; expected 6: box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX"),
        ("sphere:0,0,0", r"has 3 numbers; expected 4: sphere:CX,CY,CZ,R"),
        ("obb:0,0,0,1,1,1,1,0,0", r"expected 10: obb:CX,CY,CZ,HX,HY,HZ,QW,QX,QY,QZ"),
        ("box:0,0,zero,1,1,1", r"'zero' is not a number; expected box:"),
        ("box:0,0,0,1,1,inf", r"not a finite number"),
        ("box:0,2,0,1,1,1", r"min 2.0 > max 1.0 on the y axis; expected box:XMIN"),
        ("sphere:0,0,0,-1", r"radius -1.0 must be a positive number; expected sphere:CX,CY,CZ,R"),
        ("sphere:0,0,0,0", r"must be a positive number"),
        ("obb:0,0,0,1,1,1,0,0,0,0", r"quaternion is zero; expected obb:"),
        ("obb:0,0,0,1,-1,1,1,0,0,0", r"must not be negative"),
        ("box:1,1,1,1,1,1", r"no size"),
        ("cube:0,0,0,1", r"expected box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX or sphere:CX,CY,CZ,R or obb:"),
        ("0,0,0,1,1,1", r"is not valid"),
        ("box:", r"has 0 numbers"),
    ],
)
def test_parse_bad_specs(spec, match):
    with pytest.raises(ConfigError, match=match) as info:
        parse_roi(spec)
    msg = str(info.value)
    assert "\n" not in msg
    assert repr(spec) in msg


def test_roi_from_mapping():
    assert roi_from_mapping({"type": "box", "min": [0, 0, 0], "max": [1, 1, 1]}) == parse_roi("box:0,0,0,1,1,1")
    assert roi_from_mapping({"type": "sphere", "center": [1, 2, 3], "radius": 0.5}) == parse_roi("sphere:1,2,3,0.5")
    assert roi_from_mapping({"type": "obb", "center": [0, 0, 0], "half_extents": [1, 2, 3]}) == parse_roi(
        "obb:0,0,0,1,2,3,1,0,0,0"
    )
    rot = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]  # 90° about z
    obb = roi_from_mapping({"type": "obb", "center": [0, 0, 0], "half_extents": [1, 2, 3], "rotation": rot})
    assert torch.allclose(obb.quaternion, torch.tensor([math.sqrt(0.5), 0, 0, math.sqrt(0.5)], dtype=torch.float64))
    assert roi_from_mapping({"spec": "sphere:0,0,0,1"}) == Sphere([0, 0, 0], 1)
    assert roi_from_mapping("sphere:0,0,0,1") == Sphere([0, 0, 0], 1)
    for bad, match in [
        ({"type": "cone"}, "expected 'box', 'sphere' or 'obb'"),
        ({"type": "box", "min": [0, 0, 0]}, "missing max"),
        ({"type": "box", "min": [0, 0, 0], "max": [1, 1, 1], "radius": 2}, "unknown keys radius"),
        ({"type": "box", "min": [0, 0], "max": [1, 1, 1]}, "three finite numbers"),
        ({"type": "sphere", "center": [0, 0, 0], "radius": "big"}, "positive number"),
        ({"type": "obb", "center": [0, 0, 0], "half_extents": [1, 1, 1], "rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]},
         "not a rotation"),
        ({"spec": "box:0,0,0,1,1,1", "type": "box"}, "takes no other keys"),
        (42, "expected a table"),
    ]:  # fmt: skip
        with pytest.raises(ConfigError, match=match) as info:
            roi_from_mapping(bad)
        assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------------------- split
def test_split_counts_and_bits():
    gs = scene(2000)
    roi = parse_roi("box:-1,-1,-1,1,1,1")
    split = split_scene(gs, roi)
    inside = ((gs.means >= -1) & (gs.means <= 1)).all(dim=1)
    assert torch.equal(split.inside_mask, inside)
    assert split.n_inside == int(inside.sum()) and split.n_outside == 2000 - split.n_inside
    assert 0 < split.n_inside < 2000
    assert split.inside.equal(gs.subset(inside)) and split.outside.equal(gs.subset(~inside))
    assert torch.equal(split.inside_indices, torch.nonzero(inside)[:, 0])
    assert torch.equal(split.outside_indices, torch.nonzero(~inside)[:, 0])
    assert split.outside.extras["nx"].tolist() == torch.nonzero(~inside)[:, 0].tolist()  # scene order kept
    assert split.roi is roi


def test_split_whole_scene_and_sphere():
    gs = scene(300)
    everything = split_scene(gs, parse_roi("box:-3,-3,-3,3,3,3"))
    assert everything.n_inside == 300 and everything.n_outside == 0 and len(everything.outside) == 0
    ball = split_scene(gs, Sphere([0, 0, 0], 1.0))
    assert ball.n_inside == int((gs.means.double().norm(dim=1) <= 1).sum())


def test_empty_roi_is_a_clear_error():
    gs = scene(500)
    with pytest.raises(ConfigError) as info:
        split_scene(gs, parse_roi("sphere:10,10,10,1"))
    msg = str(info.value)
    assert "\n" not in msg
    assert "none of the scene's 500 Gaussians" in msg and "sphere:10.0,10.0,10.0,1.0" in msg
    lo, hi = gs.bounding_box()
    assert f"box:{lo[0].item():.4g}," in msg and f",{hi[2].item():.4g};" in msg
    with pytest.raises(ConfigError, match="no Gaussians"):
        split_scene(Gaussians.empty(), parse_roi("sphere:0,0,0,1"))
