"""The procedural demo scene: counts, the ROI selects exactly the cube, determinism, file round trip."""

from __future__ import annotations

import torch

from gaussedit.scene.roi import parse_roi
from gaussedit.scene.procedural import DEFAULT_CUBE_RGB, cube_on_ground
from gaussedit.scene.gaussians import sh_dc_to_rgb


def test_counts_and_layout():
    s = cube_on_ground()
    assert s.n_object == 6 * 16 * 16 and s.n_ground == 50 * 50
    assert len(s.gaussians) == s.n_object + s.n_ground and s.gaussians.sh_degree == 0
    ground, cube = s.gaussians.means[: s.n_ground], s.gaussians.means[s.n_ground :]
    assert torch.all(ground[:, 2] == 0)
    assert torch.all(cube >= s.object_min - 1e-6) and torch.all(cube <= s.object_max + 1e-6)
    rgb = sh_dc_to_rgb(s.gaussians.sh_dc[s.n_ground :])
    assert torch.allclose(rgb, torch.tensor(DEFAULT_CUBE_RGB).expand_as(rgb), atol=1e-6)


def test_roi_spec_selects_exactly_the_cube():
    for kwargs in ({}, {"cube_size": 0.5, "gap": 0.2, "face_resolution": 4}):
        s = cube_on_ground(**kwargs)
        inside = parse_roi(s.roi_spec).contains(s.gaussians.means)
        assert inside.tolist() == [False] * s.n_ground + [True] * s.n_object


def test_deterministic_and_round_trips(tmp_path):
    from gaussedit.io import load_scene, save_scene

    a, b = cube_on_ground(), cube_on_ground()
    assert a.gaussians.equal(b.gaussians)
    save_scene(a.gaussians, tmp_path / "demo.ply")
    assert load_scene(tmp_path / "demo.ply").equal(a.gaussians)
    assert cube_on_ground(sh_degree=2).gaussians.sh_rest.shape == (len(a.gaussians), 8, 3)
