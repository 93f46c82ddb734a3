"""The preview orbit frames the ROI and what stands in its footprint (issue 23: the top of a plant whose pot the
ROI held was cut off in before.png and after.png)."""

from __future__ import annotations

import torch

from gaussedit.cameras.orbit import orbit_views
from gaussedit.edit.preview import FRAME_REACH, preview_frame
from gaussedit.scene import Gaussians
from gaussedit.scene.roi import parse_roi


def column(z_top: float, n: int = 400, opacity: float = 0.9) -> Gaussians:
    """A pot-and-stem column of Gaussians at x = y = 0 from z = 0 to ``z_top``, on a ground plane at z = 0."""
    g = torch.Generator().manual_seed(0)
    stem = torch.stack([torch.rand(n, generator=g) * 0.2 - 0.1, torch.rand(n, generator=g) * 0.2 - 0.1,
                        torch.linspace(0.0, z_top, n)], dim=1)  # fmt: skip
    gx, gy = torch.meshgrid(torch.linspace(-2, 2, 20), torch.linspace(-2, 2, 20), indexing="ij")
    ground = torch.stack([gx.flatten(), gy.flatten(), torch.zeros(400)], dim=1)
    means = torch.cat([stem, ground])
    return Gaussians.from_rgb(means, torch.full_like(means, 0.5), scales=0.05, opacities=opacity)


def projects_inside(point: torch.Tensor, center: torch.Tensor, scale: float) -> bool:
    cams = orbit_views(8, center=center, radius=3.2 * scale, elevation_deg=20.0, fov_deg=50.0, width=128, height=128)
    p = cams.viewmats[:, :3, :3] @ point.to(cams.viewmats) + cams.viewmats[:, :3, 3]
    uv = (cams.Ks @ p[..., None])[..., 0]
    u, v = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    return bool(((p[:, 2] > 0) & (u >= 0) & (u < 128) & (v >= 0) & (v < 128)).all())


def test_the_frame_reaches_the_top_of_what_stands_in_the_roi() -> None:
    roi = parse_roi("box:-0.3,-0.3,0,0.3,0.3,0.6")  # the pot; the stem rises to z = 1.5
    scene = column(1.5)
    top = torch.tensor([0.0, 0.0, 1.5])
    assert not projects_inside(top, roi.center, roi.radius_scale)  # framed on the ROI alone: cut off
    center, scale = preview_frame(roi, scene, "+z")
    assert projects_inside(top, center, scale) and projects_inside(torch.tensor([0.0, 0.0, 0.0]), center, scale)
    assert abs(float(center[0])) < 1e-6 and abs(float(center[1])) < 1e-6  # stretched along the up axis only


def test_nothing_standing_there_keeps_the_roi_and_the_reach_is_capped() -> None:
    roi = parse_roi("box:-0.3,-0.3,0,0.3,0.3,0.6")
    empty = column(0.5, opacity=0.05)  # all too transparent to count; the ground is outside the footprint too
    empty = empty.subset(torch.arange(400, empty.means.shape[0]))  # the ground alone
    center, scale = preview_frame(roi, empty, "+z")
    assert torch.allclose(center, roi.center) and scale == roi.radius_scale
    tower = column(50.0)  # a tower: the frame stops FRAME_REACH ROI heights above the ROI
    center, scale = preview_frame(roi, tower, "+z")
    assert float(center[2]) <= 0.3 + (0.3 * (1 + FRAME_REACH)) / 2 + 1e-6
