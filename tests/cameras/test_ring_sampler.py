"""The ring view sampler (entry point 'ring'): rings of `frames` cameras evenly spaced in azimuth, one elevation,
radius and field of view per ring, seeded by the generator only."""

from __future__ import annotations

from importlib import metadata

import pytest
import torch

from gaussedit.cameras import RingConfig, RingViewSampler
from gaussedit.cameras.orbit import orbit_basis
from gaussedit.cameras.ring import SPEC
from gaussedit.errors import ConfigError
from gaussedit.protocols import ViewSampler
from gaussedit.registry import Registry
from gaussedit.registry.spec import BuildContext


def spherical(cameras, center, up_axis):
    """(C,) distance, elevation and azimuth in degrees of the camera centres around ``center``, and (C,) fov."""
    offset = cameras.centers.double() - center.double()
    up, a0, a90 = orbit_basis(up_axis)
    dist = offset.norm(dim=1)
    elevation = torch.rad2deg(torch.asin((offset @ up) / dist))
    azimuth = torch.rad2deg(torch.atan2(offset @ a90, offset @ a0))
    fov = torch.rad2deg(2 * torch.atan(cameras.width / 2 / cameras.Ks[:, 0, 0].double()))
    return dist, elevation, azimuth, fov


def sample(cfg=None, batch=8, seed=0, center=(0.5, -1.0, 2.0), scale=1.5):
    g = torch.Generator().manual_seed(seed)
    return RingViewSampler(cfg).sample(batch, center=torch.tensor(center), radius_scale=scale, generator=g)


@pytest.mark.parametrize("frames", [1, 2, 4, 6])
@pytest.mark.parametrize("up_axis", ["+z", "-y", "+x"])
def test_rings_share_elevation_radius_fov_and_are_evenly_spaced(frames, up_axis):
    cfg = RingConfig(frames=frames, up_axis=up_axis, radius_range=(2.0, 3.0), elevation_range_deg=(0.0, 30.0),
                     fov_range_deg=(40.0, 60.0), width=48, height=32)  # fmt: skip
    center = torch.tensor([0.5, -1.0, 2.0])
    cams = sample(cfg, batch=3 * frames, center=center.tolist())
    assert len(cams) == 3 * frames and (cams.width, cams.height) == (48, 32)
    dist, elevation, azimuth, fov = (t.reshape(3, frames) for t in spherical(cams, center, up_axis))
    for values in (dist, elevation, fov):
        assert torch.allclose(values, values[:, :1].expand_as(values), atol=1e-4)
    gaps = torch.remainder(azimuth.diff(dim=1), 360.0)
    assert torch.allclose(gaps, torch.full_like(gaps, 360.0 / frames), atol=1e-3)
    assert ((dist / 1.5 >= 2.0 - 1e-4) & (dist / 1.5 <= 3.0 + 1e-4)).all()
    assert ((elevation >= -1e-4) & (elevation <= 30.0 + 1e-4)).all()
    assert ((fov >= 40.0 - 1e-4) & (fov <= 60.0 + 1e-4)).all()
    # different rings draw different values
    for values in (dist[:, 0], elevation[:, 0], fov[:, 0], azimuth[:, 0]):
        assert len({round(float(v), 3) for v in values}) == 3


def test_cameras_look_at_the_centre_with_image_up_towards_world_up():
    center = torch.tensor([1.0, 2.0, -0.5], dtype=torch.float64)
    cams = RingViewSampler(RingConfig(width=80, height=60)).sample(
        16, center=center, radius_scale=0.75, generator=torch.Generator().manual_seed(3)
    )
    assert cams.viewmats.dtype == torch.float64  # follows the centre's dtype
    hom = torch.cat([center, torch.ones(1, dtype=torch.float64)])
    cam = (cams.viewmats @ hom)[:, :3]
    uvw = (cams.Ks @ cam[:, :, None])[:, :, 0]
    assert (cam[:, 2] > 0).all()
    assert torch.allclose(uvw[:, :2] / uvw[:, 2:], torch.tensor([40.0, 30.0], dtype=torch.float64), atol=1e-6)
    assert (cams.viewmats[:, 1, :3] @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) < 0).all()


def test_same_generator_same_bytes():
    a, b, c = sample(seed=7), sample(seed=7), sample(seed=8)
    assert torch.equal(a.viewmats, b.viewmats) and torch.equal(a.Ks, b.Ks)
    assert not torch.equal(a.viewmats, c.viewmats)
    g = torch.Generator().manual_seed(7)
    sampler = RingViewSampler()
    first = sampler.sample(8, center=torch.tensor([0.5, -1.0, 2.0]), radius_scale=1.5, generator=g)
    second = sampler.sample(8, center=torch.tensor([0.5, -1.0, 2.0]), radius_scale=1.5, generator=g)
    assert torch.equal(first.viewmats, a.viewmats) and not torch.equal(second.viewmats, a.viewmats)


def test_random_azimuth_off_starts_every_ring_on_plus_x():
    center = torch.tensor([0.5, -1.0, 2.0])
    fixed = spherical(sample(RingConfig(random_azimuth=False)), center, "+z")
    wrapped = torch.remainder(fixed[2] - torch.tensor([0.0, 90.0, 180.0, 270.0] * 2, dtype=torch.float64), 360.0)
    assert torch.allclose(torch.minimum(wrapped, 360.0 - wrapped), torch.zeros(8, dtype=torch.float64), atol=1e-6)
    # the draws do not depend on the flag: radius, elevation and fov are those of the random-azimuth rings
    free = spherical(sample(RingConfig()), center, "+z")
    for i in (0, 1, 3):
        assert torch.allclose(free[i], fixed[i], atol=1e-6)


def test_batch_must_be_a_multiple_of_frames():
    with pytest.raises(ConfigError, match=r"view batch size is 6 but the ring sampler draws rings of 4 cameras; set "
                                          r"edit.batch_size to a multiple of 4"):  # fmt: skip
        sample(batch=6)
    with pytest.raises(ConfigError, match="radius_scale"):
        RingViewSampler().sample(4, center=torch.zeros(3), radius_scale=0.0, generator=torch.Generator())


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"frames": 0}, "ring frames is 0"),
        ({"elevation_range_deg": (10.0, 100.0)}, r"ring elevation_range_deg is \[10.0, 100.0\]"),
        ({"radius_range": (3.0, 2.0)}, "ring radius_range"),
        ({"fov_range_deg": (0.0, 50.0)}, "ring fov_range_deg"),
        ({"width": 0}, "ring image size 0x256"),
        ({"up_axis": "z"}, "ring up_axis 'z' is not valid"),
    ],
)
def test_invalid_configs_name_the_field(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        RingViewSampler(RingConfig(**kwargs))


def test_spec_entry_point_and_protocol():
    sampler = SPEC.build(RingConfig(frames=2), BuildContext(registry=None))
    assert isinstance(sampler, ViewSampler) and sampler.frames == 2
    names = {ep.name: ep.value for ep in metadata.entry_points(group="gaussedit.view_samplers")}
    assert names["ring"] == "gaussedit.cameras.ring:SPEC"
    built = Registry().create("view_sampler", "ring", {"frames": 3, "width": 32, "height": 32})
    assert isinstance(built, RingViewSampler) and built.frames == 3 and built.config.width == 32
