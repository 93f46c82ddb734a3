"""Held-out evaluation helpers: analytic sphere silhouettes, IoU, mean colours, marker counts."""

from __future__ import annotations

import math

import torch

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.edit.heldout_figures import count_marker_views, iou, mean_object_colour, pixel_rays, sphere_silhouette


def _camera(distance: float = 4.0, size: int = 64, fov: float = 60.0) -> Cameras:
    eye = torch.tensor([[distance, 0.0, 0.0]], dtype=torch.float64)
    viewmat = look_at(eye, torch.zeros(1, 3, dtype=torch.float64))
    return Cameras(viewmat, intrinsics_from_fov(fov, size, size, dtype=torch.float64), size, size)


def test_centre_ray_points_at_the_target():
    cams = _camera(size=4)
    origins, dirs = pixel_rays(cams)
    assert torch.allclose(origins[0], torch.tensor([4.0, 0, 0], dtype=torch.float64))
    centre = dirs[0, 1:3, 1:3].mean(dim=(0, 1))
    assert torch.allclose(torch.nn.functional.normalize(centre, dim=0), torch.tensor([-1.0, 0, 0], dtype=torch.float64))


def test_sphere_silhouette_area_matches_projection():
    size, distance, radius, fov = 128, 4.0, 1.0, 60.0
    mask = sphere_silhouette(_camera(distance, size, fov), torch.zeros(3), radius)[0]
    focal = 0.5 * size / math.tan(math.radians(fov) / 2)
    # The silhouette of a sphere is a disc of angular radius asin(r / d) around the optical axis.
    disc_radius = focal * math.tan(math.asin(radius / distance))
    assert abs(float(mask.sum()) / (math.pi * disc_radius**2) - 1) < 0.03
    assert bool(mask[size // 2, size // 2]) and not bool(mask[0, 0])
    behind = sphere_silhouette(_camera(distance, size, fov), torch.tensor([8.0, 0, 0]), radius)
    assert not bool(behind.any())


def test_iou():
    a = torch.zeros(4, 4, dtype=torch.bool)
    b = a.clone()
    assert iou(a, b) == 1.0
    a[:2] = True
    b[1:3] = True
    assert iou(a, b) == 4 / 12


def test_mean_object_colour_unpremultiplies():
    alphas = torch.tensor([0.8, 0.6, 0.1]).reshape(1, 1, 3, 1)
    colour = torch.tensor([1.0, 0.2, 0.0])
    renders = alphas * colour  # over black
    got = mean_object_colour(renders, alphas)
    assert torch.allclose(got, colour.double(), atol=1e-6)
    assert torch.isnan(mean_object_colour(renders, torch.zeros_like(alphas))).all()


def test_marker_views():
    images = torch.zeros(4, 8, 8, 3)
    images[0, :4] = torch.tensor([1.0, 0.0, 1.0])  # half of view 0 shows the marker
    images[2, :1] = torch.tensor([0.95, 0.05, 0.9])  # one row of view 2
    alphas = torch.ones(4, 8, 8, 1)
    res = count_marker_views(images, alphas, [0, 90, 180, 270], marker_rgb=(1, 0, 1), tolerance=0.2, min_fraction=0.1)
    assert res.shows == [True, False, True, False] and res.count == 2
    assert res.as_dict()["marker_fraction"] == [0.5, 0.0, 0.125, 0.0]
