"""Issue 14's render paths: frozen rows and the shared projection change no bit of a render, a gradient or an edit.

* ``frozen_rows=K`` (the first K Gaussians need no gradients) gives the renders and the other rows' gradients of
  ``frozen_rows=0`` bit for bit, with the ``cpu`` renderer (prefix projected on its own, no grad) and the
  ``torch`` reference (one projection call, prefix detached), and the frozen rows get no gradient;
* ``rasterize_with_prefix`` equals the two separate renders bit for bit, projecting the prefix once;
* a renderer whose ``rasterize`` does not know ``frozen_rows`` still works in the engine;
* the mock pipeline's ``edited.ply`` has the same bytes on the fused and on the separate (pre-issue-14) path.
"""

from __future__ import annotations

import math

import pytest
import torch

from gaussedit.cameras.camera import look_at
from gaussedit.edit import EditEngine
from gaussedit.edit.rendering import StepRenderer
from gaussedit.protocols import FROZEN_ROWS, renderer_capabilities
from gaussedit.errors import ConfigError
from gaussedit.registry import Registry
from gaussedit.run.interrupts import PhaseTimer
from gaussedit.render.errors import RenderInputError

PARAMS = ("means", "quats", "scales", "opacities", "colors")


def _scene(n: int, *, n_cams: int = 3, sh_degree: int | None = 1, per_view_opacity: bool = False, seed: int = 0):
    """Rasterize arguments of N random Gaussians in the unit cube seen by C orbiting cameras (40x32 px)."""
    g = torch.Generator().manual_seed(seed)
    means = torch.rand(n, 3, generator=g) * 2 - 1
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    scales = torch.exp(math.log(0.06) + 0.5 * (2 * torch.rand(n, 3, generator=g) - 1))
    opacities = torch.sigmoid(torch.randn(n_cams, n, generator=g) if per_view_opacity else torch.randn(n, generator=g))
    if sh_degree is None:
        colors = torch.rand(n, 3, generator=g)
    else:
        colors = torch.randn(n, (sh_degree + 1) ** 2, 3, generator=g) * 0.3
    eyes = torch.nn.functional.normalize(torch.randn(n_cams, 3, generator=g), dim=-1) * 3.0
    viewmats = look_at(eyes, torch.zeros(n_cams, 3), torch.tensor([0.0, 0.0, 1.0]))
    K = torch.tensor([[44.0, 0.0, 20.0], [0.0, 44.0, 16.0], [0.0, 0.0, 1.0]])[None].repeat(n_cams, 1, 1)
    tensors = {"means": means, "quats": quats, "scales": scales, "opacities": opacities, "colors": colors}
    bgs = torch.rand(n_cams, 3, generator=g)
    return tensors, {"viewmats": viewmats, "Ks": K, "width": 40, "height": 32, "sh_degree": sh_degree,
                     "backgrounds": bgs}  # fmt: skip


def _leaves(tensors, k: int | None = None):
    """Leaves requiring grad: one per parameter, or (with ``k``) a frozen and a live leaf per parameter, joined."""
    if k is None:
        leaves = {name: t.detach().clone().requires_grad_(True) for name, t in tensors.items()}
        return leaves, leaves
    parts = {}
    joined = {}
    for name, t in tensors.items():
        dim = 1 if (name == "opacities" and t.ndim == 2) else 0
        head = t.narrow(dim, 0, k).detach().clone().requires_grad_(True)
        tail = t.narrow(dim, k, t.shape[dim] - k).detach().clone().requires_grad_(True)
        parts[name] = (head, tail)
        joined[name] = torch.cat([head, tail], dim=dim)
    return joined, parts


def _loss(renders, alphas, seed: int = 7):
    g = torch.Generator().manual_seed(seed)
    w_renders, w_alphas = torch.randn(renders.shape, generator=g), torch.randn(alphas.shape, generator=g)
    return (renders * w_renders).sum() + (alphas * w_alphas).sum()


def _renderer(name: str):
    return Registry().create("renderer", name, {})


def _row_grad(leaf, k: int, name: str, frozen: bool):
    dim = 1 if (name == "opacities" and leaf.ndim == 2) else 0
    g = leaf.grad if leaf.grad is not None else torch.zeros_like(leaf)
    return g.narrow(dim, 0, k) if frozen else g.narrow(dim, k, leaf.shape[dim] - k)


CASES = [
    pytest.param({"sh_degree": 1}, id="sh1"),
    pytest.param({"sh_degree": 3, "n_cams": 2}, id="sh3"),
    pytest.param({"sh_degree": None}, id="rgb"),
    pytest.param({"sh_degree": 0, "per_view_opacity": True}, id="sh0-per-view-opacity"),
]


@pytest.mark.parametrize("name", ["cpu", "torch"])
@pytest.mark.parametrize("case", CASES)
@pytest.mark.parametrize("render_mode", ["RGB", "RGB+ED"])
def test_frozen_rows_change_no_bit_and_frozen_rows_get_no_gradient(name, case, render_mode):
    n, k = 260, 150
    tensors, cams = _scene(n, **case)
    renderer = _renderer(name)
    ref_leaves, _ = _leaves(tensors)
    ref = renderer.rasterize(*(ref_leaves[p] for p in PARAMS), **cams, render_mode=render_mode)
    _loss(ref[0], ref[1]).backward()
    for joined_leaves in (False, True):  # one leaf per parameter, or a frozen and a live leaf joined
        if joined_leaves:
            args, parts = _leaves(tensors, k)
        else:
            args, _ = _leaves(tensors)
        got = renderer.rasterize(*(args[p] for p in PARAMS), **cams, render_mode=render_mode, frozen_rows=k)
        assert torch.equal(got[0], ref[0]) and torch.equal(got[1], ref[1])
        _loss(got[0], got[1]).backward()
        for p in PARAMS:
            want = _row_grad(ref_leaves[p], k, p, frozen=False)
            if joined_leaves:
                head, tail = parts[p]
                assert head.grad is None or not head.grad.any(), f"frozen {p} got a gradient"
                assert torch.equal(tail.grad, want), p
            else:
                assert torch.equal(_row_grad(args[p], k, p, frozen=False), want), p
                assert not _row_grad(args[p], k, p, frozen=True).any(), f"frozen {p} got a gradient"


def test_frozen_rows_edge_values():
    tensors, cams = _scene(50)
    renderer = _renderer("cpu")
    leaves, _ = _leaves(tensors)
    full = renderer.rasterize(*(leaves[p] for p in PARAMS), **cams, frozen_rows=50)  # every row frozen
    assert not full[0].requires_grad
    with pytest.raises(RenderInputError, match="frozen_rows"):
        renderer.rasterize(*(leaves[p] for p in PARAMS), **cams, frozen_rows=51)
    with pytest.raises(RenderInputError, match="frozen_rows"):
        renderer.rasterize(*(leaves[p] for p in PARAMS), **cams, frozen_rows=-1)


class CountingMixin:
    """Records the number of rows of every ``project`` call."""

    def project(self, means, *args, **kwargs):
        self.calls.append(int(means.shape[0]))
        return super().project(means, *args, **kwargs)


@pytest.mark.parametrize("name", ["cpu", "torch"])
@pytest.mark.parametrize("case", CASES[:3])
def test_shared_projection_equals_the_separate_renders(name, case):
    n, k = 240, 170
    tensors, cams = _scene(n, **case)
    base = type(_renderer(name))
    # overriding project makes a TileRasterizer count as row-wise; the torch projection is not, so say so
    rowwise = {"cpu": None, "torch": False}[name]
    renderer = type("Counting", (CountingMixin, base), {"rowwise_projection": rowwise})()
    renderer.calls = []
    bgs = cams["backgrounds"]
    ref_leaves, _ = _leaves(tensors)
    main_ref = renderer.rasterize(*(ref_leaves[p] for p in PARAMS), **cams)
    head_args = [ref_leaves[p].detach()[..., :k] if p == "opacities" else ref_leaves[p].detach()[:k] for p in PARAMS]
    with torch.no_grad():
        prefix_ref = renderer.rasterize(*head_args, **(cams | {"backgrounds": bgs}), render_mode="RGB+ED")
    _loss(main_ref[0], main_ref[1]).backward()
    renderer.calls.clear()

    leaves, _ = _leaves(tensors)
    main, prefix = renderer.rasterize_with_prefix(
        *(leaves[p] for p in PARAMS), **cams, frozen_rows=k, prefix_backgrounds=bgs, prefix_render_mode="RGB+ED"
    )
    assert torch.equal(main[0], main_ref[0]) and torch.equal(main[1], main_ref[1])
    assert torch.equal(prefix[0], prefix_ref[0]) and torch.equal(prefix[1], prefix_ref[1])
    assert not prefix[0].requires_grad and prefix[2]["seconds"] >= 0
    assert prefix[2]["radii"].shape[1] == k
    _loss(main[0], main[1]).backward()
    for p in PARAMS:
        assert torch.equal(_row_grad(leaves[p], k, p, False), _row_grad(ref_leaves[p], k, p, False)), p
    if name == "cpu":  # a row-wise projection: the prefix is projected once, for both renders
        assert renderer.calls == [k, n - k]
        for key in ("means2d", "conics", "depths", "radii"):
            assert torch.equal(prefix[2][key], main[2][key][:, :k]), key
    else:  # the torch projection is not row-wise bit for bit: one call for all rows, one for the prefix
        assert sorted(renderer.calls) == [k, n]


def test_a_renderer_may_composite_both_in_one_pass():
    """composite_with_prefix overridden (here: the prefix first) gets the same splats and must give the same bits;
    the prefix's time is then the main render's (seconds 0)."""
    from gaussedit_cpu.renderer import CpuRenderer  # the two-call composite_with_prefix of TileRasterizer

    base = CpuRenderer
    seen = []

    class OnePass(base):
        def composite_with_prefix(self, splats, prefix):
            seen.append((splats.frozen_rows, prefix.projection.means2d.shape[1], prefix.colors.shape[-1]))
            with torch.no_grad():
                pre = self.composite(prefix)
            return self.composite(splats), pre

    tensors, cams = _scene(200)
    leaves, _ = _leaves(tensors)
    args = [leaves[p] for p in PARAMS]
    kw = {"frozen_rows": 120, "prefix_backgrounds": cams["backgrounds"]}
    want = base().rasterize_with_prefix(*args, **cams, **kw)
    got = OnePass().rasterize_with_prefix(*args, **cams, **kw)
    assert seen == [(120, 120, 4)]  # RGB + expected depth
    for a, b in zip(got, want):
        assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert got[1][2]["seconds"] == 0.0 and want[1][2]["seconds"] > 0.0


# ---------------------------------------------------------------------------------------------- in the engine
class NoFrozenRows:
    """A third-party renderer that knows only gsplat's arguments (no ``frozen_rows``, no shared projection)."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, 0

    def rasterize(self, means, quats, scales, opacities, colors, viewmats, Ks, width, height, *, sh_degree=None,
                  backgrounds=None, render_mode="RGB", near_plane=0.01, far_plane=1e10, eps2d=0.3):  # fmt: skip
        self.calls += 1
        return self.inner.rasterize(means, quats, scales, opacities, colors, viewmats, Ks, width, height,
                                    sh_degree=sh_degree, backgrounds=backgrounds, render_mode=render_mode,
                                    near_plane=near_plane, far_plane=far_plane, eps2d=eps2d)  # fmt: skip


class Forwarding:
    """A wrapper that forwards ``**kwargs``: it declares no capabilities, so it is not given ``frozen_rows``."""

    def __init__(self, inner) -> None:
        self.inner, self.kwargs = inner, []

    def rasterize(self, *args, **kwargs):
        self.kwargs.append(set(kwargs))
        return self.inner.rasterize(*args, **kwargs)


def _params_bytes(engine) -> list[bytes]:
    return [engine.ctx.params[k].detach().numpy().tobytes() for k in sorted(engine.ctx.params)]


def test_renderers_without_frozen_rows_work_in_the_engine(small_scene, tiny_config):
    config = tiny_config("edit.p_local=0.3", iterations=4)
    reference = EditEngine(small_scene.gaussians, config)
    for i in range(4):
        reference.optimize.iteration(i)
    assert FROZEN_ROWS in renderer_capabilities(reference.ctx.renderer)
    for wrapper in (NoFrozenRows, Forwarding):
        engine = EditEngine(small_scene.gaussians, config)
        engine.ctx.renderer = wrapped = wrapper(engine.ctx.renderer)
        assert engine.ctx.renders.capabilities() == (False, False)
        for i in range(4):
            engine.optimize.iteration(i)
        assert _params_bytes(engine) == _params_bytes(reference), wrapper.__name__
    assert all("frozen_rows" not in kw for kw in wrapped.kwargs)
    assert "global" in reference.ctx.loss_curve["mode"]


class Spy:
    """Wraps the engine's renderer and records the calls of the fused path (it declares the inner renderer's
    capabilities, as a wrapper that wants them must)."""

    def __init__(self, inner) -> None:
        self.inner, self.frozen, self.prefix = inner, [], 0
        self.capabilities = inner.capabilities

    def rasterize(self, *args, frozen_rows: int = 0, **kwargs):
        self.frozen.append(frozen_rows)
        return self.inner.rasterize(*args, frozen_rows=frozen_rows, **kwargs)

    def rasterize_with_prefix(self, *args, **kwargs):
        self.prefix += 1
        self.frozen.append(kwargs["frozen_rows"])
        return self.inner.rasterize_with_prefix(*args, **kwargs)


@pytest.mark.slow
def test_mock_edit_has_the_same_bytes_on_both_render_paths(small_scene, tiny_config, tmp_path):
    outputs = {}
    for path in ("separate", "fused"):
        config = tiny_config("edit.p_local=0.3", "edit.checkpoint_every=0", iterations=8)
        engine = EditEngine(small_scene.gaussians, config, out_dir=tmp_path / path)
        engine.ctx.renders.path = path
        engine.ctx.renderer = spy = Spy(engine.ctx.renderer)
        engine.run()
        outputs[path] = (tmp_path / path / "edited.ply").read_bytes()
        n_untouched = len(engine.ctx.untouched)
        modes = engine.ctx.loss_curve["mode"]
        if path == "fused":  # every global step shares G_n's projection with its main render
            assert spy.prefix == modes.count("global") > 0
            assert n_untouched in spy.frozen
        else:
            assert spy.prefix == 0 and set(spy.frozen) == {0}
    assert outputs["fused"] == outputs["separate"]


def test_render_path_is_checked(small_scene, tiny_config):
    engine = EditEngine(small_scene.gaussians, tiny_config())
    assert isinstance(engine.ctx.renders, StepRenderer) and engine.ctx.renders.path == "fused"
    with pytest.raises(ConfigError, match="render path"):
        engine.ctx.renders.path = "fast"


def test_capabilities_are_declared_not_guessed():
    """A renderer gets ``frozen_rows`` and the shared projection only when it declares them; a declared
    ``prefix_render`` without the method and unknown names do not count, and a ``rasterize`` that merely names the
    keyword is not enough."""
    from gaussedit.protocols import PREFIX_RENDER

    class KeywordOnly:
        def rasterize(self, *args, frozen_rows: int = 0, **kwargs): ...

    class Declared(KeywordOnly):
        capabilities = frozenset({FROZEN_ROWS, PREFIX_RENDER, "teleport"})

    assert renderer_capabilities(KeywordOnly()) == frozenset()
    assert renderer_capabilities(Declared()) == {FROZEN_ROWS}  # no rasterize_with_prefix: the flag is void
    Declared.rasterize_with_prefix = lambda self, *a, **k: None
    assert renderer_capabilities(Declared()) == {FROZEN_ROWS, PREFIX_RENDER}
    timer = PhaseTimer()
    assert StepRenderer(KeywordOnly(), torch.zeros(3), None, timer).capabilities() == (False, False)
    assert StepRenderer(Declared(), torch.zeros(3), None, timer).capabilities() == (True, True)
