"""The scene the selection tests share (issue 25): two cubes on a ground, their views and exact object masks;
importable from every test as scene_turns is."""

from __future__ import annotations

import pytest
import torch

from gaussedit.cameras.camera import Cameras
from gaussedit.cameras.orbit import orbit_views
from gaussedit.registry import Registry
from gaussedit.render import render_gaussians
from gaussedit.scene.gaussians import Gaussians, rgb_to_sh_dc
from gaussedit.scene.procedural import cube_surface, ground_plane

SIZE = 96


def two_objects() -> tuple[Gaussians, torch.Tensor]:
    """A red cube A and a blue cube B on a grey ground; (scene, A's rows)."""
    parts, labels = [], []
    for center, rgb, label in (((-0.8, 0.0, 0.45), (0.9, 0.1, 0.1), 1), ((0.9, 0.3, 0.35), (0.1, 0.2, 0.9), 2)):
        means, colours, scales = cube_surface(center=center, size=0.7 if label == 1 else 0.5, resolution=8, rgb=rgb)
        parts.append(Gaussians.from_rgb(means.float(), colours.float(), scales=scales.float(), opacities=0.95))
        labels.append(torch.full((len(means),), label))
    means, colours, scales = ground_plane(extent=2.0, spacing=0.1)[:3]
    parts.append(Gaussians.from_rgb(means.float(), colours.float(), scales=scales.float(), opacities=0.95))
    labels.append(torch.zeros(len(means), dtype=torch.long))
    return Gaussians.concat(parts), torch.cat(labels) == 1


def views(n: int) -> Cameras:
    return orbit_views(n, center=(0.0, 0.0, 0.3), radius=4.0, elevation_deg=35.0, fov_deg=50.0, width=SIZE,
                       height=SIZE)  # fmt: skip


def object_masks(renderer, scene: Gaussians, rows: torch.Tensor, cameras: Cameras) -> torch.Tensor:
    """(C, H, W) 1 where the object's Gaussians are in front: the scene rendered with the object white, the rest
    black, thresholded at one half."""
    rgb = torch.where(rows[:, None], 1.0, 0.0).expand(len(scene), 3)
    indicator = Gaussians(scene.means, scene.log_scales, scene.quats, scene.opacity_logits, rgb_to_sh_dc(rgb),
                          scene.sh_rest)  # fmt: skip
    with torch.no_grad():
        renders, _, _ = render_gaussians(renderer, indicator, cameras)
    return (renders[..., 0] > 0.5).float()


def iou(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a & b).sum()) / float((a | b).sum())


def installed_renderer(name: str):
    """The renderer ``name``, or a skip with the reason when it is not installed."""
    registry = Registry()
    if name not in registry.names("renderer"):
        pytest.skip(f"renderer {name!r} is not installed")
    return registry.create("renderer", name)
