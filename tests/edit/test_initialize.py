"""FPS, nearest-neighbour spacing, and GaussEdit's reset of the edited Gaussians."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from gaussedit.edit.initialize import (
    InitConfig,
    farthest_point_sample,
    initialize_edit,
    knn_distances,
    nn_spacing,
)
from gaussedit.scene.roi import parse_roi, split_scene
from gaussedit.errors import ConfigError
from gaussedit.scene import LOGIT_0_1, Gaussians, sh_dc_to_rgb


def scene(n: int = 3000, seed: int = 0, sh_degree: int = 2) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * 4 - 2
    gs = Gaussians.from_rgb(means, torch.rand(n, 3, generator=g), scales=torch.rand(n, 3, generator=g) * 0.1 + 0.01,
                            opacities=torch.rand(n, generator=g) * 0.8 + 0.1, sh_degree=sh_degree)  # fmt: skip
    gs.quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=1)
    gs.sh_rest.normal_(generator=g)
    gs.extras["nx"] = np.arange(n, dtype=np.float32)
    gs.extras["label"] = (np.arange(n) % 7).astype(np.int32)
    return gs


def brute_knn(p: torch.Tensor, k: int) -> torch.Tensor:
    d = torch.cdist(p.double(), p.double(), compute_mode="donot_use_mm_for_euclid_dist")
    d.fill_diagonal_(math.inf)
    return d.topk(k, dim=1, largest=False).values


def min_pairwise(p: torch.Tensor) -> float:
    d = torch.cdist(p.double(), p.double())
    d.fill_diagonal_(math.inf)
    return float(d.min())


# ---------------------------------------------------------------------------------------------- FPS
def test_fps_deterministic_and_distinct():
    g = torch.Generator().manual_seed(0)
    pts = torch.rand(20000, 3, generator=g)
    a = farthest_point_sample(pts, 500, start_index=11)
    b = farthest_point_sample(pts, 500, start_index=11)
    assert a.dtype == torch.int64 and a.shape == (500,) and torch.equal(a, b)
    assert len(torch.unique(a)) == 500
    c = farthest_point_sample(pts, 500, generator=torch.Generator().manual_seed(3))
    d = farthest_point_sample(pts, 500, generator=torch.Generator().manual_seed(3))
    assert torch.equal(c, d)
    assert not torch.equal(farthest_point_sample(pts, 500, start_index=12), a)


def test_fps_is_farthest_point_order():
    pts = torch.rand(3000, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    idx = farthest_point_sample(pts, 64, start_index=0)
    p32 = pts.float().double()  # fpsample works in float32
    dist = (p32 - p32[idx[0]]).norm(dim=1)
    for i in idx[1:]:
        assert dist[i] == pytest.approx(float(dist.max()), rel=1e-5)  # each pick is the farthest so far
        dist = torch.minimum(dist, (p32 - p32[i]).norm(dim=1))


def test_fps_spreads_much_better_than_random():
    g = torch.Generator().manual_seed(2)
    pts = torch.rand(20000, 3, generator=g)
    fps = pts[farthest_point_sample(pts, 1000, start_index=0)]
    rand = pts[torch.randperm(20000, generator=g)[:1000]]
    assert min_pairwise(fps) > 5 * min_pairwise(rand)


def test_fps_edge_cases():
    pts = torch.rand(10, 3, generator=torch.Generator().manual_seed(0))
    assert torch.equal(farthest_point_sample(pts, 10), torch.arange(10))
    assert torch.equal(farthest_point_sample(pts, 50), torch.arange(10))
    assert farthest_point_sample(pts, 0).shape == (0,)
    assert farthest_point_sample(pts, 3).shape == (3,)
    with pytest.raises(ValueError):
        farthest_point_sample(pts, 3, start_index=0, generator=torch.Generator())
    with pytest.raises(ValueError):
        farthest_point_sample(pts, 3, start_index=10)


# ---------------------------------------------------------------------------------------------- kNN
@pytest.mark.parametrize("kind", ["cube", "plane", "clusters", "duplicates", "outliers"])
def test_knn_matches_brute_force(kind):
    g = torch.Generator().manual_seed(4)
    n = 6000
    pts = {
        "cube": lambda: torch.rand(n, 3, generator=g),
        "plane": lambda: torch.cat([torch.rand(n, 2, generator=g), torch.full((n, 1), 0.5)], dim=1),
        "clusters": lambda: torch.randn(n, 3, generator=g) * 0.01 + torch.randint(0, 4, (n, 1), generator=g),
        "duplicates": lambda: torch.cat([torch.zeros(500, 3), torch.rand(n - 500, 3, generator=g)]),
        "outliers": lambda: torch.cat([torch.rand(n - 20, 3, generator=g), 50 * torch.randn(20, 3, generator=g)]),
    }[kind]()
    got = knn_distances(pts, 3)
    assert got.shape == (n, 3)
    assert torch.allclose(got.double(), brute_knn(pts, 3), atol=1e-5)


def test_knn_small_inputs():
    assert knn_distances(torch.zeros(1, 3)).isinf().all()
    two = knn_distances(torch.tensor([[0.0, 0, 0], [3.0, 4.0, 0]]))
    assert two[:, 0].tolist() == [5.0, 5.0] and two[:, 1:].isinf().all()
    assert nn_spacing(torch.tensor([[0.0, 0, 0], [3.0, 4.0, 0]])).tolist() == [5.0, 5.0]


def test_nn_spacing_of_a_grid():
    axis = torch.arange(20, dtype=torch.float32) * 0.1
    grid = torch.cartesian_prod(axis, axis, axis)  # 8000 points, spacing 0.1
    spacing = nn_spacing(grid)
    interior = ((grid > 0.05) & (grid < 1.85)).all(dim=1)
    assert torch.allclose(spacing[interior], torch.full_like(spacing[interior], 0.1), atol=1e-5)


# ---------------------------------------------------------------------------------------------- init
def test_reset_values_and_layout():
    gs = scene(4000)
    split = split_scene(gs, parse_roi("box:-1,-1,-1,1,1,1"))
    init = initialize_edit(split, InitConfig(num_points=200), torch.Generator().manual_seed(0))
    e = init.edited
    assert init.n_edit == 200 == len(e)
    assert torch.equal(init.source_indices, split.inside_indices[farthest_point_sample(
        split.inside.means, 200, generator=torch.Generator().manual_seed(0))])  # fmt: skip
    assert torch.equal(e.means, gs.means[init.source_indices])  # centres kept
    assert torch.equal(e.quats, torch.tensor([1.0, 0, 0, 0]).expand(200, 4))
    assert torch.equal(e.opacity_logits, torch.full((200,), LOGIT_0_1))
    assert torch.allclose(e.opacities, torch.full((200,), 0.1))
    rgb = sh_dc_to_rgb(e.sh_dc)
    assert rgb.min() >= -1e-6 and rgb.max() <= 1 + 1e-6 and rgb.std() > 0.2  # random colours
    assert e.sh_degree == gs.sh_degree and not e.sh_rest.any()
    # "spacing" mode: one isotropic scale equal to the mean 3-NN spacing of the sampled points.
    assert torch.equal(e.log_scales, e.log_scales[:1, :1].expand(200, 3))
    expected = nn_spacing(e.means).double().mean()
    assert float(e.scales[0, 0]) == pytest.approx(float(expected), rel=1e-5)
    # Extras copied from the source rows.
    assert e.extras["nx"].tolist() == init.source_indices.tolist()
    assert e.extras["label"].dtype == np.int32
    # G_all = G_n ⊕ G_e.
    assert init.untouched.equal(gs.subset(~split.inside_mask))
    assert len(init.combined) == split.n_outside + 200
    assert init.combined.subset(torch.arange(split.n_outside)).equal(gs.subset(~split.inside_mask))
    assert init.combined.subset(torch.arange(split.n_outside, len(init.combined))).equal(e)
    assert init.edit_mask.sum() == 200 and init.edit_mask[init.edit_slice].all()
    init.combined.validate()


def test_init_is_seeded():
    gs = scene(2000)
    split = split_scene(gs, parse_roi("sphere:0,0,0,1.5"))
    a = initialize_edit(split, InitConfig(num_points=300), torch.Generator().manual_seed(9))
    b = initialize_edit(split, InitConfig(num_points=300), torch.Generator().manual_seed(9))
    c = initialize_edit(split, InitConfig(num_points=300), torch.Generator().manual_seed(10))
    assert a.combined.equal(b.combined) and torch.equal(a.source_indices, b.source_indices)
    assert not torch.equal(a.edited.sh_dc, c.edited.sh_dc)


def test_fewer_gaussians_than_num_points_keeps_all():
    gs = scene(1000)
    split = split_scene(gs, parse_roi("box:-1,-1,-1,1,1,1"))
    init = initialize_edit(split, InitConfig(), torch.Generator().manual_seed(0))  # default 50k > n_inside
    assert init.n_edit == split.n_inside
    assert torch.equal(init.source_indices, split.inside_indices)


@pytest.mark.parametrize(
    "mode, scale, check",
    [
        ("absolute", 0.02, lambda s, e, roi: torch.allclose(s, torch.full_like(s, 0.02))),
        ("roi", 0.1, lambda s, e, roi: torch.allclose(s, torch.full_like(s, 0.1 * roi.radius_scale))),
        ("nn", 1.0, lambda s, e, roi: torch.allclose(s[:, 0], nn_spacing(e.means), rtol=1e-5)),
        ("spacing", 0.5,
         lambda s, e, roi: torch.allclose(s, torch.full_like(s, 0.5 * float(nn_spacing(e.means).mean())), rtol=1e-5)),
    ],
)  # fmt: skip
def test_scale_modes(mode, scale, check):
    gs = scene(3000)
    split = split_scene(gs, parse_roi("box:-1,-1,-1,1,1,1"))
    init = initialize_edit(split, InitConfig(num_points=150, scale_mode=mode, scale=scale),
                           torch.Generator().manual_seed(0))  # fmt: skip
    s = init.edited.scales
    assert torch.equal(s[:, 0], s[:, 1]) and torch.equal(s[:, 0], s[:, 2])  # isotropic
    assert check(s, init.edited, split.roi)


def test_spacing_scale_tracks_roi_size():
    # The default scale is relative: a 10x larger scene and box give 10x larger Gaussians.
    gs = scene(3000)
    big = Gaussians(gs.means * 10, gs.log_scales, gs.quats, gs.opacity_logits, gs.sh_dc, gs.sh_rest)
    small_init = initialize_edit(split_scene(gs, parse_roi("box:-1,-1,-1,1,1,1")), InitConfig(num_points=100),
                                 torch.Generator().manual_seed(0))  # fmt: skip
    big_init = initialize_edit(split_scene(big, parse_roi("box:-10,-10,-10,10,10,10")), InitConfig(num_points=100),
                               torch.Generator().manual_seed(0))  # fmt: skip
    ratio = big_init.edited.scales.mean() / small_init.edited.scales.mean()
    assert float(ratio) == pytest.approx(10.0, rel=1e-4)


def test_disabled_initialization_is_the_ablation():
    gs = scene(2000)
    split = split_scene(gs, parse_roi("box:-1,-1,-1,1,1,1"))
    init = initialize_edit(split, InitConfig(enabled=False, num_points=10), torch.Generator().manual_seed(0))
    assert init.edited.equal(split.inside)  # G_e = G_in unchanged, all of it
    assert init.n_edit == split.n_inside
    assert torch.equal(init.source_indices, split.inside_indices)
    assert init.untouched.equal(gs.subset(~split.inside_mask))
    assert init.combined.equal(Gaussians.concat([gs.subset(~split.inside_mask), gs.subset(split.inside_mask)]))


def test_untouched_bit_identical_including_nan_payloads():
    gs = scene(1500)
    roi = parse_roi("obb:0,0,0,1,1,1,0.9,0.1,0.2,0.3")
    gs.sh_rest[0, 0, 0] = -0.0
    out = split_scene(gs, roi).outside_indices[:4]  # NaNs outside the box (the split looks at means only)
    nans = np.array([0x7FC00001, 0x7FC00002, 0xFFC00003, 0x7F800001], dtype=np.uint32)  # payloads, -NaN, sNaN
    nan_t = torch.from_numpy(nans.view(np.float32))
    gs.opacity_logits[out] = nan_t
    gs.sh_rest[out, 1, 2] = nan_t.flip(0)
    gs.log_scales[out[0], 1] = nan_t[1]
    gs.extras["nx"][out.numpy()] = nans.view(np.float32)
    split = split_scene(gs, roi)
    init = initialize_edit(split, InitConfig(num_points=50), torch.Generator().manual_seed(0))
    rows = split.outside_indices
    assert int(torch.isnan(init.untouched.opacity_logits).sum()) == 4
    assert init.untouched.equal(gs.subset(rows))
    assert init.combined.subset(torch.arange(len(rows))).equal(gs.subset(rows))
    for name, t in gs.tensors():  # original scene untouched too, bit for bit (torch.equal says NaN != NaN)
        got = getattr(init.combined, name)[: len(rows)].contiguous().view(torch.int32)
        assert torch.equal(got, t[rows].contiguous().view(torch.int32)), name


@pytest.mark.parametrize(
    "cfg, match",
    [
        (InitConfig(num_points=0), "num_points"),
        (InitConfig(scale_mode="unit"), "scale_mode"),
        (InitConfig(scale=-1.0), "scale"),
        (InitConfig(scale_mode="absolute", scale=0.0), "scale"),
    ],
)
def test_bad_init_config(cfg, match):
    split = split_scene(scene(200), parse_roi("box:-1,-1,-1,1,1,1"))
    with pytest.raises(ConfigError, match=match) as info:
        initialize_edit(split, cfg, torch.Generator().manual_seed(0))
    assert "\n" not in str(info.value)


@pytest.mark.slow
def test_fps_50k_of_500k_completes():
    # Scale check (no timing threshold): the workload runs and picks 50k distinct, well spread points.
    pts = torch.rand(500_000, 3, generator=torch.Generator().manual_seed(0))
    idx = farthest_point_sample(pts, 50_000, start_index=0)
    assert idx.shape == (50_000,) and len(torch.unique(idx)) == 50_000
    spacing = nn_spacing(pts[idx])
    # 50k well-spread points in the unit cube sit about (1/50k)^(1/3) = 0.027 apart.
    assert 0.02 < float(spacing.mean()) < 0.04 and float(spacing.min()) > 0.01


def test_knn_memory_bound_splits_dense_cells():
    # 1500 coincident points make one 2.25M-pair cell; a small max_pairs must split it and stay exact.
    g = torch.Generator().manual_seed(6)
    pts = torch.cat([torch.full((1500, 3), 0.25), torch.rand(3000, 3, generator=g)])
    got = knn_distances(pts, 3, max_pairs=200_000)
    assert torch.allclose(got.double(), brute_knn(pts, 3), atol=1e-6)
    assert (got[:1500] == 0).all()
