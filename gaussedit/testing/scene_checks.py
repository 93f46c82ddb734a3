"""Conformance checks of renderers, samplers and view samplers (:mod:`gaussedit.testing.conformance` lists every check)."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.contracts import RENDER_FIX, check_alpha_range, check_render_output, check_sampled_cameras
from gaussedit.registry import ComponentSpec, Registry
from gaussedit.testing.checker import (
    ConformanceReport,
    _build,
    _check_config,
    _check_rebuilt,
    _check_same,
    _check_tensor,
    _gen,
    _resolve,
    _shape,
)
from gaussedit.testing.fixtures import (
    make_cameras,
)

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------- renderer
def _gaussians(n: int = 48, seed: int = 0) -> dict[str, Tensor]:
    g = _gen(seed)
    quats = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1)
    return {
        "means": (torch.rand(n, 3, generator=g) - 0.5) * 1.2,
        "quats": quats,
        "scales": 0.08 + 0.1 * torch.rand(n, 3, generator=g),
        "opacities": 0.5 + 0.4 * torch.rand(n, generator=g),
        "colors": torch.rand(n, 3, generator=g),
    }


def check_renderer(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
    size: int = 16,
) -> ConformanceReport:
    """Check a ``gaussedit.renderers`` component (:class:`~gaussedit.protocols.Renderer`): (C, H, W, 3) renders and
    (C, H, W, 1) alphas in [0, 1], finite; backgrounds composited as ``render + (1 - alpha) * background``; the
    "D" / "RGB+ED" modes and SH colours; gradients w.r.t. means, colours and opacities; determinism; the global RNG
    untouched. Arguments as :func:`check_model`; ``size`` is the image side in pixels.
    """
    c, t = _resolve(None, "renderer", spec_or_name, params, registry, name, "check_renderer")
    config = _check_config(c, t)
    renderer = _build(c, t, config)
    if not callable(getattr(renderer, "rasterize", None)):
        c.fail("renderer-type", f"build returned a {type(renderer).__name__} without rasterize(); implement "
                                "gaussedit.protocols.Renderer")  # fmt: skip
    c.passed("renderer-type")
    cams = make_cameras(2, size)
    n_cams = len(cams)

    def render(r: Any, gs: dict[str, Tensor], **kwargs: Any) -> tuple[Tensor, Tensor, Any]:
        return r.rasterize(gs["means"], gs["quats"], gs["scales"], gs["opacities"], gs["colors"], cams.viewmats,
                           cams.Ks, size, size, **kwargs)  # fmt: skip

    gs = _gaussians()
    with c.check("render", f"rasterizing 48 Gaussians into 2 cameras of {size} px"):
        with c.global_rng("call-leaves-global-rng", "rasterize"):
            out = render(renderer, gs)
        rgb, alpha, _ = c.holds(check_render_output, out, n_cams, size, size, 3, gs["means"].dtype)
        _check_tensor(c, "render", rgb, "renders", fix=RENDER_FIX)  # finite
        _check_tensor(c, "render", alpha, "alphas", fix=RENDER_FIX)
        c.holds(check_alpha_range, alpha)
        if float(alpha.max()) < 0.05:
            c.fail("render", "nothing was drawn (max alpha < 0.05) for Gaussians at the origin in front of every "
                             "camera; check the projection (OpenCV world-to-camera viewmats, pinhole Ks)")
    with c.check("render-background", "rendering with backgrounds"):
        bg = torch.ones(n_cams, 3)
        rgb_bg, _, _ = render(renderer, gs, backgrounds=bg)
        _check_tensor(c, "render-background", rgb_bg, "renders with backgrounds", (n_cams, size, size, 3))
        if float((rgb_bg - (rgb + (1 - alpha))).abs().max()) > 1e-3:
            c.fail("render-background", "renders with backgrounds differ from render + (1 - alpha) * background; "
                                        "composite the background behind the Gaussians like gsplat")
    with c.check("render-modes", "rendering 'D' and 'RGB+ED'"):
        depth, _, _ = render(renderer, gs, render_mode="D")
        _check_tensor(c, "render-modes", depth, "the 'D' render", (n_cams, size, size, 1))
        both, _, _ = render(renderer, gs, render_mode="RGB+ED")
        _check_tensor(c, "render-modes", both, "the 'RGB+ED' render", (n_cams, size, size, 4))
        if float((both[..., :3] - rgb).abs().max()) > 1e-4:
            c.fail("render-modes", "the colour channels of 'RGB+ED' differ from the 'RGB' render")
    with c.check("render-sh", "rendering degree-1 SH colours (N, 4, 3)"):
        sh = {**gs, "colors": torch.rand(len(gs["means"]), 4, 3, generator=_gen(5)) - 0.5}
        rgb_sh, _, _ = render(renderer, sh, sh_degree=1)
        _check_tensor(c, "render-sh", rgb_sh, "the SH render", (n_cams, size, size, 3))

    leaves = {k: v.clone().requires_grad_(k in ("means", "colors", "opacities", "scales")) for k, v in gs.items()}
    weights = torch.rand(n_cams, size, size, 3, generator=_gen(6))
    with c.check("gradients", "backpropagating through the renders"):
        rgb_g, alpha_g, _ = render(renderer, leaves)
        if not rgb_g.requires_grad:
            c.fail("gradients", "the renders carry no gradient; rasterize must be differentiable in means, colors "
                                "and opacities (the edit optimises them)")
        ((rgb_g * weights).sum() + alpha_g.sum()).backward()
        for key in ("means", "colors", "opacities"):
            grad = leaves[key].grad
            if grad is None or not bool(torch.isfinite(grad).all()) or not bool(grad.abs().sum() > 0):
                c.fail("gradients", f"the gradient w.r.t. {key} is missing, zero or not finite; rasterize must be "
                                    f"differentiable in {key}")  # fmt: skip
    with c.check("deterministic"):
        _check_same(c, "deterministic", rgb, render(renderer, gs)[0], "rendering the same Gaussians twice")
    _check_rebuilt(c, t, config, rgb, lambda built: render(built, gs)[0], "building twice and rendering")
    logger.info("%s", c.report)
    return c.report


# ---------------------------------------------------------------------------------------------- sampler
def check_sampler(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.samplers`` component (:class:`~gaussedit.protocols.Sampler`): a (T,) ᾱ schedule in
    (0, 1], non-increasing; ``add_noise`` is sqrt(ᾱ) x0 + sqrt(1 − ᾱ) ε; ``set_timesteps`` returns descending
    int64 timesteps in [0, T) and ``strength`` keeps their tail; ``step`` returns finite same-shape ``prev_sample`` and
    ``pred_original_sample``; seeded determinism; the global RNG untouched. Arguments as :func:`check_model`.
    """
    c, t = _resolve(None, "sampler", spec_or_name, params, registry, name, "check_sampler")
    config = _check_config(c, t)
    sampler = _build(c, t, config)
    with c.check("schedule"):
        T = sampler.num_train_timesteps
        if not (isinstance(T, int) and T > 1):
            c.fail("schedule", f"num_train_timesteps is {T!r}; give a positive int")
        ab = sampler.alphas_cumprod
        _check_tensor(c, "schedule", ab, "alphas_cumprod", (T,), fix="give the (T,) float64 ᾱ_t")
        if ab.dtype != torch.float64:
            c.fail("schedule", f"alphas_cumprod has dtype {ab.dtype}; keep the schedule in float64")
        if float(ab.min()) <= 0 or float(ab.max()) > 1 or bool((ab[1:] > ab[:-1]).any()):
            c.fail("schedule", "alphas_cumprod must lie in (0, 1] and never increase with t")
    g = _gen(1)
    x0, noise = torch.randn(2, 4, 8, 8, generator=g), torch.randn(2, 4, 8, 8, generator=g)
    ts = torch.tensor([10, T - 1], dtype=torch.int64)
    with c.check("add-noise"):
        noisy = sampler.add_noise(x0, noise, ts)
        _check_tensor(c, "add-noise", noisy, "add_noise(x0, noise, t)", tuple(x0.shape))
        a = ab[ts].to(torch.float32).reshape(-1, 1, 1, 1)
        expected = a.sqrt() * x0 + (1 - a).sqrt() * noise
        if float((noisy - expected).abs().max()) > 1e-4:
            c.fail("add-noise", "add_noise is not sqrt(ᾱ_t) x0 + sqrt(1 − ᾱ_t) ε with the sampler's own "
                                "alphas_cumprod")
    with c.check("set-timesteps", "set_timesteps(10) and set_timesteps(10, strength=0.5)"):
        full = sampler.set_timesteps(10)
        _check_tensor(c, "set-timesteps", full, "set_timesteps(10)", floating=False)
        if full.dtype != torch.int64 or full.ndim != 1 or not 1 <= len(full) <= 10:
            c.fail("set-timesteps", f"set_timesteps(10) returned {full.dtype} {_shape(full)}; return 1 to 10 int64 "
                                    "timesteps")  # fmt: skip
        if bool((full[1:] >= full[:-1]).any()) or int(full.min()) < 0 or int(full.max()) >= T:
            c.fail("set-timesteps", f"timesteps {full.tolist()} must be strictly descending within [0, {T})")
        half = sampler.set_timesteps(10, strength=0.5)
        if len(half) > len(full) or not torch.equal(half, full[len(full) - len(half):]):
            c.fail("set-timesteps", f"strength 0.5 returned {half.tolist()}, not a tail of {full.tolist()}; keep the "
                                    "last int(S · strength) steps")  # fmt: skip

    def steps(s: Any) -> list[Any]:
        out = []
        timesteps = s.set_timesteps(4)
        sample, gen = noise.clone(), _gen(7)
        for step_t in timesteps.tolist():
            model_output = torch.randn(sample.shape, generator=gen)
            res = s.step(model_output, int(step_t), sample, generator=gen)
            for attr in ("prev_sample", "pred_original_sample"):
                _check_tensor(c, "step", getattr(res, attr, None), f"step(...).{attr}", tuple(sample.shape),
                              fix="return a SamplerOutput(prev_sample, pred_original_sample) of the sample's shape")
            sample = res.prev_sample
            out.append((res.prev_sample, res.pred_original_sample))
        return out

    with c.check("step", "stepping through set_timesteps(4)"):
        with c.global_rng("step-leaves-global-rng", "step with a generator"):
            first = steps(sampler)
    _check_same(c, "step-deterministic", first, steps(sampler), "stepping twice with equally seeded generators")
    _check_rebuilt(c, t, config, first, steps, "building twice and stepping")
    logger.info("%s", c.report)
    return c.report


# ---------------------------------------------------------------------------------------------- view sampler
def check_view_sampler(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.view_samplers`` component (:class:`~gaussedit.protocols.ViewSampler`): ``batch``
    :class:`Cameras` with finite rigid world-to-camera matrices, positive focal lengths, the centre in front of
    every camera; seeded determinism; the global RNG untouched. Arguments as :func:`check_model`.
    """
    c, t = _resolve(None, "view_sampler", spec_or_name, params, registry, name, "check_view_sampler")
    config = _check_config(c, t)
    sampler = _build(c, t, config)
    if not callable(getattr(sampler, "sample", None)):
        c.fail("view-sampler-type", f"build returned a {type(sampler).__name__} without sample(); implement "
                                    "gaussedit.protocols.ViewSampler")  # fmt: skip
    c.passed("view-sampler-type")
    frames = int(getattr(sampler, "frames", getattr(getattr(sampler, "config", None), "frames", 1)) or 1)
    batch = 2 * frames if frames > 1 else 4
    center = torch.tensor([0.1, -0.2, 0.3])

    def sample(s: Any) -> Cameras:
        return s.sample(batch, center=center, radius_scale=1.5, generator=_gen(3))

    with c.check("sample", f"sampling {batch} cameras"):
        with c.global_rng("call-leaves-global-rng", "sample"):
            cams = sample(sampler)
        c.holds(check_sampled_cameras, cams, batch)
        vm = _check_tensor(c, "sample", cams.viewmats, "viewmats", (batch, 4, 4)).to(torch.float64)
        Ks = _check_tensor(c, "sample", cams.Ks, "Ks", (batch, 3, 3)).to(torch.float64)
        R = vm[:, :3, :3]
        eye = torch.eye(3, dtype=torch.float64).expand_as(R)
        if float((R @ R.transpose(1, 2) - eye).abs().max()) > 1e-4 or bool((torch.linalg.det(R) < 0).any()):
            c.fail("sample", "the viewmats' rotations are not orthonormal with determinant +1; return rigid "
                             "world-to-camera transforms (OpenCV axes)")  # fmt: skip
        if not torch.allclose(vm[:, 3], torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=torch.float64).expand(batch, 4)):
            c.fail("sample", "the viewmats' last row is not [0, 0, 0, 1]")
        if bool((Ks[:, 0, 0] <= 0).any()) or bool((Ks[:, 1, 1] <= 0).any()):
            c.fail("sample", "the intrinsics have non-positive focal lengths")
        z = (vm[:, :3, :3] @ center.to(torch.float64) + vm[:, :3, 3])[:, 2]
        if bool((z <= 0).any()):
            c.fail("sample", "the centre is behind some cameras (camera-space z <= 0); the cameras must look at "
                             "center (OpenCV: +z forward)")  # fmt: skip
    _check_same(c, "call-deterministic", cams, sample(sampler), "sampling twice with equally seeded generators")
    _check_rebuilt(c, t, config, cams, sample, "building twice and sampling")
    logger.info("%s", c.report)
    return c.report
