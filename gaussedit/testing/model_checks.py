"""Conformance checks of diffusion models and guidance (:mod:`gaussedit.testing.conformance` lists every check)."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import torch
from torch import Tensor

from gaussedit.contracts import check_guidance_output, check_noise_prediction
from gaussedit.registry import ComponentSpec, Registry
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
from gaussedit.testing.fixtures import (
    DEFAULT_PROMPT,
    TINY_RESOLUTION,
    make_cameras,
    random_images,
    scene_context,
    tiny_edit_mapping,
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
    context = scene_context(batch, size=(h, w))  # every key a global step can give, backgrounds included
    inputs = (noisy.clone(), timesteps.clone(), conditioning.clone())
    before = _snapshot(model)

    def predict(m: DiffusionModel) -> Tensor:
        return m.denoiser.predict_noise(noisy, timesteps, conditioning, cameras=cameras, context=context)

    with c.check("denoiser", f"predict_noise on noisy {tuple(noisy.shape)}"):
        with c.global_rng("denoiser-leaves-global-rng", "denoiser.predict_noise"):
            eps = predict(model)
        c.holds(check_noise_prediction, eps, noisy)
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
                  timestep_range=(0.02, 0.98), generator=_gen(3), context=scene_context(batch, size=TINY_RESOLUTION))  # fmt: skip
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
                 context=scene_context(batch, size=TINY_RESOLUTION))  # fmt: skip
        c.holds(check_guidance_output, out)  # what a run checks too: a dict of scalars, a loss_* term, a gradient
        for key, value in out.items():
            _check_tensor(c, "guidance-output", value, f"term {key!r}", fix="every term must be a finite tensor")
        total = sum(v for k, v in out.items() if str(k).startswith("loss_"))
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
