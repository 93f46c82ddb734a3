import numpy as np
import pytest
import torch

from gaussedit.errors import SceneValidationError
from gaussedit.scene import SH_C0, Gaussians, rgb_to_sh_dc, sh_dc_to_rgb, sh_degree_from_rest_count


def random_scene(n: int, degree: int = 1, seed: int = 0) -> Gaussians:
    g = torch.Generator().manual_seed(seed)
    k = (degree + 1) ** 2 - 1
    return Gaussians(
        means=torch.randn(n, 3, generator=g),
        log_scales=torch.randn(n, 3, generator=g),
        quats=torch.randn(n, 4, generator=g),
        opacity_logits=torch.randn(n, generator=g),
        sh_dc=torch.randn(n, 3, generator=g),
        sh_rest=torch.randn(n, k, 3, generator=g),
        extras={"nx": np.arange(n, dtype=np.float32), "label": np.arange(n, dtype=np.uint8)},
    )


def test_sh_degree_from_rest_count():
    assert [sh_degree_from_rest_count(k) for k in (0, 3, 8, 15)] == [0, 1, 2, 3]
    with pytest.raises(SceneValidationError, match="10 higher-order SH"):
        sh_degree_from_rest_count(10)


def test_rgb_sh_roundtrip():
    rgb = torch.rand(10, 3)
    assert torch.allclose(sh_dc_to_rgb(rgb_to_sh_dc(rgb)), rgb, atol=1e-6)
    assert sh_dc_to_rgb(torch.zeros(3)).tolist() == [0.5, 0.5, 0.5]
    assert SH_C0 == pytest.approx(0.5 / np.sqrt(np.pi))


def test_subset_concat_copy_keep_extras_aligned():
    g = random_scene(10)
    mask = torch.zeros(10, dtype=torch.bool)
    mask[[1, 4, 7]] = True
    part = g.subset(mask)
    assert len(part) == 3 and part.extras["label"].tolist() == [1, 4, 7]
    rest = g.subset(~mask)
    joined = Gaussians.concat([rest, part])
    assert len(joined) == 10 and joined.sh_degree == 1
    assert sorted(joined.extras["label"].tolist()) == list(range(10))
    by_index = g.subset(torch.tensor([3, 3, 0]))
    assert by_index.extras["nx"].tolist() == [3.0, 3.0, 0.0]
    clone = g.copy()
    clone.means[0, 0] = 100.0
    clone.extras["nx"][0] = -1
    assert g.means[0, 0] != 100.0 and g.extras["nx"][0] == 0
    assert g.equal(g.copy()) and not g.equal(clone)


def test_concat_fills_missing_extras_and_rejects_mixed_degrees():
    a, b = random_scene(3), random_scene(2, seed=1)
    del b.extras["label"]
    joined = Gaussians.concat([a, b])
    assert joined.extras["label"].tolist() == [0, 1, 2, 0, 0]
    with pytest.raises(SceneValidationError, match="SH degrees"):
        Gaussians.concat([random_scene(2, degree=0), random_scene(2, degree=2)])
    assert Gaussians.concat([random_scene(2, 0), random_scene(2, 2).with_sh_degree(0)]).sh_degree == 0


def test_validate_names_field_and_rows():
    g = random_scene(5)
    g.validate()
    g.opacity_logits[2] = float("nan")
    with pytest.raises(SceneValidationError, match=r"opacity_logits has non-finite values .* 1 of 5 .*row 2"):
        g.validate()
    bad = random_scene(5)
    bad.quats = bad.quats[:4]
    with pytest.raises(SceneValidationError, match=r"quats has shape \(4, 4\); expected \(5, 4\)"):
        bad.validate()
    bad = random_scene(5)
    bad.extras["x"] = np.zeros(3)
    with pytest.raises(SceneValidationError, match="extra property 'x'"):
        bad.validate()


def test_from_rgb_activations_and_empty():
    means = torch.zeros(4, 3)
    g = Gaussians.from_rgb(means, torch.full((4, 3), 0.25), scales=0.1, opacities=0.5).validate()
    assert torch.allclose(g.scales, torch.full((4, 3), 0.1))
    assert torch.allclose(g.opacities, torch.full((4,), 0.5))
    assert torch.allclose(sh_dc_to_rgb(g.sh_dc), torch.full((4, 3), 0.25))
    assert g.quats[:, 0].eq(1).all()
    empty = Gaussians.empty(sh_degree=3).validate()
    assert len(empty) == 0 and empty.sh_degree == 3
    assert g.sh_coeffs.shape == (4, 1, 3)


def nan_with_payload(payload: int, *, negative: bool = False) -> float:
    """A float32 quiet NaN whose 22 low mantissa bits are ``payload`` (as a Python float, exact in float64)."""
    bits = np.array([(0xFFC00000 if negative else 0x7FC00000) | payload], dtype=np.uint32)
    return float(bits.view(np.float32)[0])


def float32_bits(t: torch.Tensor) -> list[int]:
    return t.detach().contiguous().view(torch.int32).flatten().tolist()


def test_nan_payload_helper_makes_distinct_nans():
    a, b = torch.tensor([nan_with_payload(1), nan_with_payload(2)])
    assert torch.isnan(a) and torch.isnan(b)
    assert float32_bits(a) == [0x7FC00001] and float32_bits(b) == [0x7FC00002]


def test_equal_is_bitwise():
    g = random_scene(3)
    h = g.copy()
    h.means[0, 0] = torch.nextafter(h.means[0, 0], torch.tensor(1e9))
    assert not g.equal(h)


@pytest.mark.parametrize("name", ["means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest"])
def test_equal_sees_every_tensor_field(name):
    g = random_scene(4, degree=2)
    assert g.equal(g.copy()) and g.copy().equal(g)
    last = (3,) + (1,) * (getattr(g, name).ndim - 1)  # not the first row or column
    changes = {
        "one ulp": lambda x: torch.nextafter(x, torch.tensor(float("inf"))),
        "-0.0 for 0.0": lambda x: torch.tensor(-0.0),
        "NaN": lambda x: torch.tensor(float("nan")),
    }
    for what, change in changes.items():
        h = g.copy()
        if what == "-0.0 for 0.0":  # +0.0 in both, then -0.0 in one
            getattr(g, name)[last] = 0.0
            h = g.copy()
            assert g.equal(h)
        getattr(h, name)[last] = change(getattr(h, name)[last])
        assert not g.equal(h), (name, what)
        assert not h.equal(g), (name, what)


@pytest.mark.parametrize("name", ["means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest"])
def test_equal_tells_nan_payloads_apart(name):
    g = random_scene(4, degree=1)
    t = getattr(g, name)
    t.view(-1)[1] = nan_with_payload(1)
    t.view(-1)[-1] = nan_with_payload(7, negative=True)
    same = g.copy()
    assert float32_bits(getattr(same, name)) == float32_bits(t)  # copy keeps the payloads
    assert g.equal(same)  # NaN == NaN when the bits agree (torch.equal would say False)
    other = g.copy()
    getattr(other, name).view(-1)[1] = nan_with_payload(2)
    assert not g.equal(other)
    signed = g.copy()
    getattr(signed, name).view(-1)[-1] = nan_with_payload(7)  # the same payload, positive sign
    assert not g.equal(signed)


def test_equal_sees_every_extra():
    g = random_scene(4)
    g.extras["f"] = np.array([0.0, 1.0, 0.0, 2.0], dtype=np.float32)
    g.extras["f"].view(np.uint32)[2] = 0x7FC00003  # a NaN with a payload
    assert g.equal(g.copy())
    for key in g.extras:
        h = g.copy()
        h.extras[key] = h.extras[key].copy()
        h.extras[key][0] = h.extras[key][0] + 1
        assert not g.equal(h) and not h.equal(g), key
        dropped = g.copy()
        del dropped.extras[key]
        assert not g.equal(dropped) and not dropped.equal(g), key
        retyped = g.copy()
        retyped.extras[key] = retyped.extras[key].astype(np.float64)  # same values, another dtype
        assert not g.equal(retyped), key
    signed = g.copy()
    signed.extras["f"][0] = -0.0
    assert not g.equal(signed)
    payload = g.copy()
    payload.extras["f"].view(np.uint32)[2] = 0x7FC00004
    assert np.isnan(payload.extras["f"][2]) and not g.equal(payload)
    renamed = g.copy()
    renamed.extras["g"] = renamed.extras.pop("f")
    assert not g.equal(renamed)
    reshaped = g.copy()
    reshaped.extras["nx"] = reshaped.extras["nx"].reshape(2, 2)  # the same bytes
    assert not g.equal(reshaped)


def test_equal_sees_shape_dtype_and_length():
    g = random_scene(4, degree=1)
    assert not g.equal(g.with_sh_degree(2))  # the same values, zero-padded
    assert g.with_sh_degree(2).with_sh_degree(1).equal(g)
    assert not g.equal(g.to(dtype=torch.float64))
    assert not g.equal(g.subset(torch.arange(3)))
    assert Gaussians.empty(2).equal(Gaussians.empty(2)) and not Gaussians.empty(2).equal(Gaussians.empty(1))
