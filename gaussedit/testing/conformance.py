"""Conformance checks: one call per component tells a plugin author whether it keeps the protocol's contract.

>>> from gaussedit.testing import check_model                     # doctest: +SKIP
>>> check_model("example-flat-color")                              # an installed entry point, by name
>>> check_model(SPEC, {"color": [1.0, 0.0, 0.0]})                  # or the ComponentSpec object itself

Each ``check_*`` builds the component through its spec (``spec.build(validated_config, BuildContext(...))``),
then calls it on tiny seeded inputs and asserts the contract of its protocol (:mod:`gaussedit.protocols`):
shapes, dtypes, finite outputs, gradients where promised, same seed -> same bytes, the global RNG untouched,
strict config validation, and, for models and guidance, a 2-iteration in-memory edit of the ``mock`` pipeline with
the component swapped in. The first broken rule raises :class:`ConformanceError` (an ``AssertionError``, so
pytest shows it as a test failure) with one line: which check failed and what to fix. On success a
:class:`ConformanceReport` lists the checks that ran. See ``docs/testing-plugins.md``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.registry import ComponentSpec, Registry
from gaussedit.testing.fixtures import (
    DEFAULT_PROMPT,
    TINY_RESOLUTION,
    make_cameras,
    random_images,
    scene_context,
    tiny_edit_mapping,
)
from gaussedit.testing.stage_check import check_stage

logger = logging.getLogger(__name__)
from gaussedit.testing.checker import (
    ConformanceReport,
    _build,
    _check_config,
    _check_rebuilt,
    _check_same,
    _check_tensor,
    _check_unchanged,
    _gen,
    _multiview_edit,
    _resolve,
    _run_edit,
    _shape,
    _snapshot,
)

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------------------------------------- models
def check_model(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
    edit: bool = True,
) -> ConformanceReport:
    """Check a ``gaussedit.models`` component (a :class:`~gaussedit.protocols.DiffusionModel`).

    Args:
        spec_or_name: the ComponentSpec, or an entry-point name looked up in ``registry``.
        params: the model's config values (validated strictly, like a pipeline file's ``model_params``).
        registry: where names (and nested components, e.g. a mock's renderer) come from; default: installed.
        name: label (and entry-point name in the checks' registry) of a spec object; default its build function.
        edit: also run a 2-iteration mock edit with SDS over this model.

    Raises:
        ConformanceError: the first broken rule, in one line.
    """
    from gaussedit.guidance.sds import ScoreDistillation, SDSConfig, schedule_for
    from gaussedit.protocols import DiffusionModel, Prompt

    c, t = _resolve(None, "model", spec_or_name, params, registry, name, "check_model")
    config = _check_config(c, t)
    model = _build(c, t, config)
    if not isinstance(model, DiffusionModel):
        c.fail("model-type", f"build returned a {type(model).__name__}; a model's build must return a "
                             "gaussedit.protocols.DiffusionModel")
    c.passed("model-type")
    with c.check("model-attributes"):
        res = tuple(model.resolution)
        if len(res) != 2 or not all(isinstance(v, int) and v > 0 for v in res):
            c.fail("model-attributes", f"resolution is {model.resolution!r}; give (height, width) positive ints")
        if not (isinstance(model.num_train_timesteps, int) and model.num_train_timesteps > 1):
            c.fail("model-attributes", f"num_train_timesteps is {model.num_train_timesteps!r}; give a positive int")
        frames = int(getattr(model, "frames", 1))
        if frames < 1:
            c.fail("model-attributes", f"frames is {frames}; it must be at least 1")
        schedule_for(model)
    h, w = res
    T = model.num_train_timesteps

    # text encoder: two prompts, the empty one included; deterministic; no gradient needed
    texts = [DEFAULT_PROMPT, ""]
    with c.check("text-encoder", "encoding ['a red sphere', ''] (the empty prompt is the unconditional one)"):
        with c.global_rng("text-encoder-leaves-global-rng", "text_encoder.encode"):
            cond = model.text_encoder.encode(list(texts))
        _check_tensor(c, "text-encoder", cond, "text_encoder.encode(['a red sphere', ''])")
        if cond.ndim < 2 or cond.shape[0] != 2:
            c.fail("text-encoder", f"encode of 2 prompts returned shape {_shape(cond)}; return (B, ...) with B = 2")
        _check_same(c, "text-encoder-deterministic", cond, model.text_encoder.encode(list(texts)),
                    "encoding the same prompts twice")  # fmt: skip

    frames = int(getattr(model, "frames", 1))
    batch = 2 * frames
    g = _gen(1)
    if model.codec is not None:
        x = (torch.rand(batch, 3, h, w, generator=g) * 2 - 1).requires_grad_(True)
        with c.check("codec", "encoding (B, 3, H, W) images in [-1, 1]"):
            with c.global_rng("codec-leaves-global-rng", "codec.encode"):
                latents = model.codec.encode(x)
            _check_tensor(c, "codec", latents, "codec.encode(images)")
            if latents.ndim != 4 or latents.shape[0] != batch:
                c.fail("codec", f"codec.encode returned shape {_shape(latents)} for images {_shape(x)}; return "
                                "(B, c, h, w) latents")  # fmt: skip
        if not latents.requires_grad:
            c.fail("codec-gradient", "codec.encode returned latents without gradient; ImageCodec.encode must be "
                                     "differentiable (SDS backpropagates through it to the renders)")
        latents.float().square().sum().backward()
        if x.grad is None or not bool(torch.isfinite(x.grad).all()) or not bool(x.grad.abs().sum() > 0):
            c.fail("codec-gradient", "the gradient of the latents w.r.t. the images is missing, zero or not finite; "
                                     "make ImageCodec.encode differentiable")  # fmt: skip
        c.passed("codec-gradient")
        with c.check("codec-decode", "decoding the latents"):
            decoded = model.codec.decode(latents.detach())
            _check_tensor(c, "codec-decode", decoded, "codec.decode(latents)", (batch, 3, h, w),
                          fix="decode must return (B, 3, H, W) images at the model resolution")  # fmt: skip
        latent_shape = tuple(latents.shape[1:])
    else:
        latent_shape = (3, h, w)

    # denoiser: (B, c, h, w) in, same shape out; deterministic; global RNG untouched; inputs untouched
    noisy = torch.randn(batch, *latent_shape, generator=g)
    timesteps = torch.linspace(0, T - 1, batch).round().to(torch.int64)
    conditioning = cond[torch.arange(batch) % 2]
    cameras = make_cameras(batch, size=w).resized(w, h)
    context = scene_context(batch)
    inputs = (noisy.clone(), timesteps.clone(), conditioning.clone())
    before = _snapshot(model)

    def predict(m: DiffusionModel) -> Tensor:
        return m.denoiser.predict_noise(noisy, timesteps, conditioning, cameras=cameras, context=context)

    with c.check("denoiser", f"predict_noise on noisy {tuple(noisy.shape)}"):
        with c.global_rng("denoiser-leaves-global-rng", "denoiser.predict_noise"):
            eps = predict(model)
        if isinstance(eps, Tensor) and tuple(eps.shape) != tuple(noisy.shape):
            c.fail("denoiser-shape", f"the denoiser returned shape {_shape(eps)} for noisy {_shape(noisy)}; "
                                     "predict_noise must return the noisy input's shape (the ε-prediction)")
        _check_tensor(c, "denoiser", eps, "predict_noise(noisy, timesteps, conditioning)",
                      fix="return the (B, c, h, w) ε-prediction")  # fmt: skip
    c.passed("denoiser-shape")
    if not all(torch.equal(a, b) for a, b in zip(inputs, (noisy, timesteps, conditioning))):
        c.fail("denoiser-inputs", "predict_noise modified its inputs in place; work on copies")
    c.passed("denoiser-inputs")
    _check_same(c, "denoiser-deterministic", eps, predict(model), "calling predict_noise twice on the same inputs")
    _check_unchanged(c, "model-immutable", before, model, "calling the text encoder, codec and denoiser")
    _check_rebuilt(c, t, config, eps, predict, "building the model twice and calling each")

    # SDS over this model: the loss reaches the renders
    with c.check("sds-backward", "computing SDS (cfg_scale 7.5) over the model"):
        images = random_images(batch, TINY_RESOLUTION, seed=2, requires_grad=True)
        sds = ScoreDistillation(model, SDSConfig(cfg_scale=7.5))
        out = sds(images, Prompt(DEFAULT_PROMPT), make_cameras(batch, TINY_RESOLUTION),
                  timestep_range=(0.02, 0.98), generator=_gen(3), context=scene_context(batch))  # fmt: skip
        loss = out["loss_sds"]
        _check_tensor(c, "sds-backward", loss, "the SDS loss", ())
        loss.backward()
        if images.grad is None or not bool(torch.isfinite(images.grad).all()) or not bool(images.grad.abs().sum()):
            c.fail("sds-backward", "the SDS loss gradient does not reach the renders (missing, zero or not finite); "
                                   "the denoiser's ε-prediction must differ from the noise and the codec must be "
                                   "differentiable")  # fmt: skip

    if edit:
        mapping, _ = tiny_edit_mapping("mock")
        mapping["guidance"]["model"] = t.name
        mapping["guidance"]["model_params"] = dict(t.params)
        _multiview_edit(mapping, frames)
        _run_edit(c, t, mapping, f"SDS over model {t.name!r}")
    logger.info("%s", c.report)
    return c.report


# ---------------------------------------------------------------------------------------------- guidance
def check_guidance(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
    edit: bool = True,
) -> ConformanceReport:
    """Check a ``gaussedit.guidance`` component (:class:`~gaussedit.protocols.Guidance`): a dict of finite scalar
    loss terms, at least one ``loss_*`` whose backward reaches the (B, H, W, 3) images, seeded determinism, the
    global RNG untouched, and a short mock edit with it as the primary guidance. Arguments as :func:`check_model`.
    """
    from gaussedit.protocols import Prompt

    c, t = _resolve(None, "guidance", spec_or_name, params, registry, name, "check_guidance")
    config = _check_config(c, t)
    guidance = _build(c, t, config)
    with c.check("guidance-attributes"):
        if not callable(guidance):
            c.fail("guidance-attributes", f"build returned a {type(guidance).__name__}, which is not callable; "
                                          "implement gaussedit.protocols.Guidance.__call__")  # fmt: skip
        if not isinstance(getattr(guidance, "multiview", None), bool):
            c.fail("guidance-attributes", "the guidance has no bool attribute 'multiview'; set it (True only for "
                                          "camera-conditioned guidance)")  # fmt: skip
        frames = getattr(guidance, "frames", 1)
        if not (isinstance(frames, int) and frames >= 1):
            c.fail("guidance-attributes", f"frames is {frames!r}; it must be an int >= 1")
    batch = 2 * frames
    cameras = make_cameras(batch, TINY_RESOLUTION)

    def call(gd: Any) -> tuple[dict[str, Tensor], Tensor]:
        images = random_images(batch, TINY_RESOLUTION, seed=2, requires_grad=True)
        out = gd(images, Prompt(DEFAULT_PROMPT), cameras, timestep_range=(0.02, 0.98), generator=_gen(3),
                 context=scene_context(batch))  # fmt: skip
        if not isinstance(out, Mapping):
            c.fail("guidance-output", f"the guidance returned a {type(out).__name__}; return a dict of scalar tensors")
        for key, value in out.items():
            _check_tensor(c, "guidance-output", value, f"term {key!r}", fix="every term must be a finite tensor")
            if value.numel() != 1:
                c.fail("guidance-output", f"term {key!r} has shape {_shape(value)}; every term must be a scalar")
        losses = [v for k, v in out.items() if str(k).startswith("loss_")]
        if not losses:
            c.fail("guidance-output", f"no 'loss_*' term among {sorted(out)}; name the optimised terms loss_<name>")
        total = sum(losses)
        if not total.requires_grad:
            c.fail("guidance-gradient", "the loss terms carry no gradient w.r.t. the images; compute them from the "
                                        "images differentiably (the edit optimises the Gaussians through them)")
        total.backward()
        grad = images.grad
        if grad is None or not bool(torch.isfinite(grad).all()) or not bool(grad.abs().sum() > 0):
            c.fail("guidance-gradient", "the gradient of the loss terms w.r.t. the images is missing, zero or not "
                                        "finite; the loss must depend on the images")  # fmt: skip
        return {k: v.detach() for k, v in out.items()}, grad

    with c.check("guidance-output", f"calling the guidance on {batch} images of {TINY_RESOLUTION} px"):
        with c.global_rng("call-leaves-global-rng", "calling the guidance"):
            first = call(guidance)
    c.passed("guidance-gradient")
    _check_same(c, "call-deterministic", first, call(guidance), "calling twice with equally seeded generators")
    _check_rebuilt(c, t, config, first, call, "building twice and calling each")
    if edit:
        mapping, _ = tiny_edit_mapping("mock")
        mapping["guidance"] = {"name": t.name, **t.params}
        _multiview_edit(mapping, frames)
        _run_edit(c, t, mapping, f"guidance {t.name!r}")
    logger.info("%s", c.report)
    return c.report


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
        if not (isinstance(out, tuple) and len(out) == 3):
            c.fail("render", f"rasterize returned {type(out).__name__}; return (renders, alphas, meta)")
        rgb, alpha, meta = out
        fix = "renders are (C, H, W, 3) and alphas (C, H, W, 1), channel last like gsplat"
        _check_tensor(c, "render", rgb, "renders", (n_cams, size, size, 3), fix=fix)
        _check_tensor(c, "render", alpha, "alphas", (n_cams, size, size, 1), fix=fix)
        if not isinstance(meta, Mapping):
            c.fail("render", f"meta is a {type(meta).__name__}; return a dict (possibly empty)")
        if rgb.dtype != gs["means"].dtype:
            c.fail("render", f"renders have dtype {rgb.dtype} for float32 inputs; render in the inputs' dtype")
        if float(alpha.min()) < -1e-5 or float(alpha.max()) > 1 + 1e-5:
            lo, hi = float(alpha.min()), float(alpha.max())
            c.fail("render", f"alphas span [{lo:.4g}, {hi:.4g}]; they must be in [0, 1]")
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


# ---------------------------------------------------------------------------------------------- refiner
def check_refiner(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.refiners`` component (:class:`~gaussedit.protocols.Refiner`): (B, H, W, 3) images in
    [0, 1], same dtype, no gradient, finite; inputs untouched; seeded determinism; the global RNG untouched.
    Arguments as :func:`check_model`.
    """
    from gaussedit.protocols import Prompt

    c, t = _resolve(None, "refiner", spec_or_name, params, registry, name, "check_refiner")
    config = _check_config(c, t)
    refiner = _build(c, t, config)
    if not callable(getattr(refiner, "refine", None)):
        c.fail("refiner-type", f"build returned a {type(refiner).__name__} without refine(); implement "
                               "gaussedit.protocols.Refiner")  # fmt: skip
    c.passed("refiner-type")
    frames = int(getattr(refiner, "frames", 1) or 1)
    batch = max(2, frames)
    images = random_images(batch, TINY_RESOLUTION, seed=2)
    original = images.clone()
    cameras = make_cameras(batch, TINY_RESOLUTION)

    def call(r: Any) -> Tensor:
        return r.refine(images, Prompt(DEFAULT_PROMPT), cameras, strength=0.5, generator=_gen(3),
                        context=scene_context(batch))  # fmt: skip

    with c.check("refine", f"refining {batch} images of {TINY_RESOLUTION} px at strength 0.5"):
        with c.global_rng("call-leaves-global-rng", "refine"):
            out = call(refiner)
        _check_tensor(c, "refine", out, "the refined images", tuple(images.shape),
                      fix="return (B, H, W, 3) images of the input's size")  # fmt: skip
        if out.dtype != images.dtype or out.device != images.device:
            c.fail("refine", f"refined images are {out.dtype} on {out.device}; return the input's dtype and device")
        if float(out.min()) < -1e-6 or float(out.max()) > 1 + 1e-6:
            c.fail("refine", f"refined images span [{float(out.min()):.4g}, {float(out.max()):.4g}]; clamp to [0, 1]")
        if out.requires_grad:
            c.fail("refine", "refined images carry a gradient; refine under torch.no_grad() and return plain targets")
    if not torch.equal(images, original):
        c.fail("refine-inputs", "refine modified the input images in place; work on a copy")
    c.passed("refine-inputs")
    _check_same(c, "call-deterministic", out, call(refiner), "refining twice with equally seeded generators")
    _check_rebuilt(c, t, config, out, call, "building twice and refining")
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
        if not isinstance(cams, Cameras):
            c.fail("sample", f"sample returned a {type(cams).__name__}; return gaussedit.cameras.Cameras")
        if len(cams) != batch:
            c.fail("sample", f"sample({batch}) returned {len(cams)} cameras; return exactly batch cameras")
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


# ---------------------------------------------------------------------------------------------- encoder
def check_encoder(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.encoders`` component (:class:`~gaussedit.protocols.Encoder`): ``name``/``fingerprint``
    strings and a ``has_text`` bool; (B, D) float32 finite image embeddings without gradient, for any image size;
    text embeddings in the same D (the empty text included), or ``embed_texts`` raising when ``has_text`` is False;
    inputs untouched; determinism; the global RNG untouched. Arguments as :func:`check_model`.
    """
    c, t = _resolve(None, "encoder", spec_or_name, params, registry, name, "check_encoder")
    config = _check_config(c, t)
    encoder = _build(c, t, config)
    with c.check("encoder-attributes"):
        for attr, tp in (("name", str), ("fingerprint", str), ("has_text", bool)):
            if not isinstance(getattr(encoder, attr, None), tp):
                c.fail("encoder-attributes", f"attribute {attr!r} is {getattr(encoder, attr, None)!r}; give a "
                                             f"{tp.__name__}")  # fmt: skip
    images = random_images(2, 40, seed=2).requires_grad_(True)
    other = random_images(3, 24, seed=4)
    original = images.detach().clone()

    def embed(e: Any) -> Tensor:
        return e.embed_images(images)

    with c.check("embed-images", "embedding (2, 40, 40, 3) images"):
        with c.global_rng("call-leaves-global-rng", "embed_images"):
            emb = embed(encoder)
        _check_tensor(c, "embed-images", emb, "embed_images(images)")
        if emb.ndim != 2 or emb.shape[0] != 2 or emb.dtype != torch.float32:
            c.fail("embed-images", f"embed_images returned {emb.dtype} {_shape(emb)}; return (B, D) float32")
        if emb.requires_grad:
            c.fail("embed-images", "embeddings carry a gradient; embed under torch.no_grad()")
        emb_other = encoder.embed_images(other)
        if tuple(emb_other.shape) != (3, emb.shape[1]):
            c.fail("embed-images", f"images of another size gave {_shape(emb_other)}; resize inside the encoder so "
                                   f"any (B, H, W, 3) gives (B, {emb.shape[1]})")  # fmt: skip
    if not torch.equal(images.detach(), original):
        c.fail("embed-inputs", "embed_images modified its input in place; work on a copy")
    c.passed("embed-inputs")
    texts = [DEFAULT_PROMPT, ""]
    if encoder.has_text:
        with c.check("embed-texts", "embedding ['a red sphere', '']"):
            tx = encoder.embed_texts(list(texts))
            _check_tensor(c, "embed-texts", tx, "embed_texts(texts)", (2, emb.shape[1]),
                          fix="return (B, D) float32 in the image embedding space")  # fmt: skip
            if tx.dtype != torch.float32 or tx.requires_grad:
                c.fail("embed-texts", f"text embeddings are {tx.dtype} (requires_grad={tx.requires_grad}); return "
                                      "float32 without gradient")  # fmt: skip
    else:
        try:
            encoder.embed_texts(list(texts))
        except Exception:  # noqa: BLE001 - any refusal will do
            c.passed("embed-texts-refused")
        else:
            c.fail("embed-texts-refused", "has_text is False but embed_texts returned; raise (ConfigError) instead")
    _check_same(c, "call-deterministic", emb, embed(encoder), "embedding the same images twice")
    _check_rebuilt(c, t, config, emb, embed, "building twice and embedding")
    logger.info("%s", c.report)
    return c.report


# ---------------------------------------------------------------------------------------------- concept
def check_concept(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a ``gaussedit.concepts`` component: it builds a :class:`~gaussedit.concepts.concept.Concept` with a
    one-word token and finite float32 (n, D) embedding rows; building twice gives the same bytes; the build leaves
    the global RNG alone. Arguments as :func:`check_model` (``params`` usually ``{"path": ...}``).
    """
    from gaussedit.concepts.concept import Concept

    c, t = _resolve(None, "concept", spec_or_name, params, registry, name, "check_concept")
    config = _check_config(c, t)
    concept = _build(c, t, config)
    with c.check("concept"):
        if not isinstance(concept, Concept):
            c.fail("concept", f"build returned a {type(concept).__name__}; return gaussedit.concepts.Concept")
        if not concept.token or any(ch.isspace() for ch in concept.token):
            c.fail("concept", f"token {concept.token!r} must be one word without spaces")
        emb = _check_tensor(c, "concept", concept.embedding, "the embedding")
        if emb.ndim != 2 or emb.dtype != torch.float32:
            c.fail("concept", f"embedding is {emb.dtype} {_shape(emb)}; give (n, D) float32 rows")
        for path, weight in concept.attention.items():
            _check_tensor(c, "concept", weight, f"attention weight {path!r}")
    again = _build(c, t, config, "build-twice")

    def parts(x: Any) -> tuple[Any, ...]:
        return (x.token, x.embedding, dict(x.attention), x.category, x.base_model)

    _check_same(c, "build-deterministic", parts(concept), parts(again), "building the concept twice")
    logger.info("%s", c.report)
    return c.report


CHECKS: dict[str, Callable[..., ConformanceReport]] = {
    "model": check_model,
    "guidance": check_guidance,
    "renderer": check_renderer,
    "sampler": check_sampler,
    "refiner": check_refiner,
    "view_sampler": check_view_sampler,
    "encoder": check_encoder,
    "concept": check_concept,
    "stage": check_stage,
}
"""Component kind -> its check."""


def check_component(kind: str, spec_or_name: ComponentSpec | str, params: Mapping[str, Any] | None = None,
                    **kwargs: Any) -> ConformanceReport:  # fmt: skip
    """The check of ``kind`` (one of :data:`CHECKS`)."""
    if kind not in CHECKS:
        raise ValueError(f"unknown component kind {kind!r}; expected one of {', '.join(sorted(CHECKS))}")
    return CHECKS[kind](spec_or_name, params, **kwargs)
