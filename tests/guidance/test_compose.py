"""The ``compose`` guidance (weighted terms, schedules, keys, shared models, frames, config errors), the
``color-prior`` term and the example plugin's non-SDS ``example-brightness`` guidance."""

from __future__ import annotations

from importlib import metadata
from pathlib import Path

import pytest
import torch
from guidance_helpers import ring_cameras

from gaussedit.contracts import ContractViolation
from gaussedit.errors import ConfigError
from gaussedit.guidance.color_prior import ColorPrior, ColorPriorConfig
from gaussedit.guidance.compose import ComposeGuidance, Term
from gaussedit.protocols import Guidance, Prompt
from gaussedit.registry import KINDS, BuildContext, Registry

REPO = Path(__file__).resolve().parents[2]
MOCK = {"renderer": "cpu", "resolution": [16, 16], "num_points": 256}
SDS = {"name": "sds", "model": "mock-shape", "cfg_scale": 1.0, "model_params": MOCK}
RANGE = (0.02, 0.98)


def images(b: int = 2, size: int = 16, seed: int = 0) -> torch.Tensor:
    return torch.rand(b, size, size, 3, generator=torch.Generator().manual_seed(seed)).requires_grad_(True)


def generator(seed: int = 5) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def call(guidance, imgs, *, iteration: int = 0, gen=None, context=None):
    cams = ring_cameras([0.0, 90.0, 180.0, 270.0][: imgs.shape[0]], size=imgs.shape[1])
    ctx = {"iteration": iteration, "background_color": torch.zeros(3)} | (context or {})
    return guidance(imgs, Prompt("a red sphere"), cams, timestep_range=RANGE, generator=gen or generator(),
                    context=ctx)  # fmt: skip


def compose(*terms: dict, where: str = "guidance", registry: Registry | None = None, context=None):
    registry = registry or Registry()
    return registry.create("guidance", "compose", {"terms": list(terms)}, context, where=where)


def test_compose_is_a_guidance_with_weighted_keyed_terms():
    g = compose(SDS, {"name": "color-prior", "weight": 0.5, "color": [0.0, 1.0, 0.0]})
    assert isinstance(g, Guidance) and not g.multiview and g.frames == 1
    assert [t.key for t in g.terms] == ["sds", "color_prior"]
    out = call(g, images())
    assert {"loss_sds", "loss_color_prior", "sds.loss_sds", "sds.grad_norm", "sds.timestep_mean", "weight.sds",
            "color_prior.loss_color", "color_prior.mean_g", "color_prior.coverage", "weight.color_prior"} <= set(out)
    assert [k for k in out if k.startswith("loss_")] == ["loss_sds", "loss_color_prior"]
    assert all(v.ndim == 0 for v in out.values())
    assert float(out["weight.color_prior"]) == 0.5
    assert torch.allclose(out["loss_color_prior"], 0.5 * out["color_prior.loss_color"])


def test_each_loss_is_the_weight_times_the_terms_own_loss_with_the_same_generator():
    g = compose({**SDS, "weight": 3.0}, {"name": "color-prior", "weight": 2.0, "color": [0.0, 1.0, 0.0]})
    imgs = images()
    alone_sds = call(g.terms[0].guidance, imgs, gen=generator())
    alone_color = call(ColorPrior(ColorPriorConfig(color=(0.0, 1.0, 0.0))), imgs)
    out = call(g, imgs, gen=generator())
    assert torch.allclose(out["loss_sds"], 3.0 * alone_sds["loss_sds"])
    assert torch.allclose(out["loss_color_prior"], 2.0 * alone_color["loss_color"])
    (out["loss_sds"] + out["loss_color_prior"]).backward()
    assert imgs.grad is not None and bool(imgs.grad.abs().sum() > 0)


def test_terms_draw_from_the_generator_in_order():
    g = compose(SDS, SDS)
    assert [t.key for t in g.terms] == ["sds", "sds_2"]
    imgs = images()
    gen = generator()
    first = call(g.terms[0].guidance, imgs, gen=gen)
    second = call(g.terms[1].guidance, imgs, gen=gen)  # continues from where the first left the generator
    out = call(g, imgs, gen=generator())
    assert torch.equal(out["sds.timestep_mean"], first["timestep_mean"])
    assert torch.equal(out["sds_2.timestep_mean"], second["timestep_mean"])
    assert torch.allclose(out["loss_sds_2"], second["loss_sds"])


def test_weight_schedule_switches_at_the_milestone():
    term = {"name": "color-prior", "weight_schedule": {"milestones": [3], "values": [0.5, 4.0]}}
    g = compose(term)
    imgs = images()
    weights = [float(call(g, imgs, iteration=i)["weight.color_prior"]) for i in range(5)]
    assert weights == [0.5, 0.5, 0.5, 4.0, 4.0]
    a, b = call(g, imgs, iteration=2), call(g, imgs, iteration=3)
    assert torch.allclose(b["loss_color_prior"], 8.0 * a["loss_color_prior"])


def test_explicit_keys_and_deduplication():
    g = compose({**SDS, "key": "main"}, SDS, {"name": "color-prior", "key": "sds"})
    assert [t.key for t in g.terms] == ["main", "sds_2", "sds"]
    with pytest.raises(ConfigError, match=r"^guidance.terms.1.key: 'a' is already used by another term"):
        compose({**SDS, "key": "a"}, {"name": "color-prior", "key": "a"})
    with pytest.raises(ConfigError, match=r"^guidance.terms.0.key: expected letters, digits and '_'"):
        compose({"name": "color-prior", "key": "a.b"})


def test_the_model_is_shared_with_a_separate_sds_of_the_same_params():
    registry = Registry()
    ctx = BuildContext(registry=registry)
    g = compose(SDS, {"name": "color-prior"}, registry=registry, context=ctx)
    alone = registry.create("guidance", "sds", {k: v for k, v in SDS.items() if k != "name"}, ctx, where="regularizer")
    assert g.terms[0].guidance is not alone
    assert g.terms[0].guidance.model is alone.model
    assert g.model is alone.model


def test_frames_are_the_largest_and_must_be_divisible():
    four = {**SDS, "model": "mock-multiview", "model_params": {**MOCK, "frames": 4}}
    two = {**SDS, "model_params": {**MOCK, "frames": 2}}
    g = compose(four, two, {"name": "color-prior"})
    assert g.frames == 4 and g.multiview
    three = {**SDS, "model_params": {**MOCK, "frames": 3}}
    with pytest.raises(ConfigError, match=r"^guidance.terms: the terms take \[4, 3\] views per sample \(frames\); "
                                          r"every term's frames must divide the largest \(4\)"):  # fmt: skip
        compose(four, three)


@pytest.mark.parametrize(
    ("terms", "where", "message"),
    [
        ([SDS, {**SDS, "cfg_scale": "high"}], "guidance", r"^guidance.terms.1.cfg_scale: "),
        ([SDS, {**SDS, "cfg_scal": 2.0}], "guidance",
         r"^guidance.terms.1.cfg_scal: unknown key; did you mean 'cfg_scale'"),
        ([{"name": "color-prior", "color": "red"}], "regularizer", r"^regularizer.terms.0.color: "),
        ([{"name": "color-prior", "weight": "x"}], "guidance", r"^guidance.terms.0.weight: expected a finite number"),
        ([{"name": "color-prior", "weight_schedule": {"milestones": [2], "values": [1.0]}}], "guidance",
         r"^guidance.terms.0.weight_schedule: 1 milestones need 2 values, got 1$"),
        ([{"name": "color-prior", "weight_schedule": {"milestone": [2]}}], "guidance",
         r"^guidance.terms.0.weight_schedule.milestone: unknown key"),
        ([{"weight": 1.0}], "guidance", r"^guidance.terms.0.name: missing required key"),
        (["sds"], "guidance", r"^guidance.terms.0: input should be an object"),
        ([], "guidance", r"^guidance.terms: compose needs at least one term"),
    ],
)
def test_config_errors_quote_the_path(terms, where, message):
    with pytest.raises(ConfigError, match=message) as info:
        compose(*terms, where=where)
    assert "\n" not in str(info.value)


def test_unknown_term_name_is_a_plugin_error():
    from gaussedit.errors import PluginError

    with pytest.raises(PluginError, match=r"unknown guidance 'colour-prior'.*did you mean 'color-prior'"):
        compose({"name": "colour-prior"})


class _Plain:
    multiview = False

    def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
        return {"loss_x": images.mean()}


class _Conceptual(_Plain):
    def __init__(self, concept=None) -> None:
        self.concept = concept

    def with_concept(self, concept):
        return _Conceptual(concept)


def test_with_concept_applies_to_the_terms_that_take_one():
    g = ComposeGuidance([Term("a", "plain", _Plain()), Term("b", "c", _Conceptual(), weight=2.0)])
    h = g.with_concept("V*")
    assert h.terms[0].guidance is g.terms[0].guidance
    assert h.terms[1].guidance.concept == "V*" and h.terms[1].weight == 2.0
    with pytest.raises(ConfigError, match=r"^guidance: no term of the compose guidance takes concept tokens"):
        ComposeGuidance([Term("a", "plain", _Plain())]).with_concept("V*")


def test_a_term_without_a_loss_is_refused():
    class NoLoss(_Plain):
        def __call__(self, images, prompt, cameras, **kwargs):
            return {"brightness": images.mean()}

    with pytest.raises(ContractViolation, match=r"no 'loss_\*' term among \['brightness'\]") as caught:
        call(ComposeGuidance([Term("n", "noloss", NoLoss())]), images())
    assert caught.value.component == ("guidance", "noloss")  # the term's own guidance is blamed


def test_a_term_with_a_vector_loss_is_blamed_on_its_guidance():
    class VectorLoss(_Plain):
        def __call__(self, images, prompt, cameras, **kwargs):
            return {"loss_hue": images.mean(dim=(1, 2, 3))}

    with pytest.raises(ContractViolation, match=r"term 'loss_hue' has shape \(2,\); every term must be a scalar") as caught:
        call(ComposeGuidance([Term("h", "hue-pull", VectorLoss())]), images(2))
    assert caught.value.component == ("guidance", "hue-pull") and caught.value.check == "guidance-output"


# ---------------------------------------------------------------------------------------------- color-prior
def test_color_prior_counts_only_object_pixels_and_is_differentiable():
    imgs = torch.zeros(1, 4, 4, 3)
    imgs[0, :2] = torch.tensor([1.0, 0.0, 0.0])  # the object: the top half, red; the rest is the black background
    imgs.requires_grad_(True)
    prior = ColorPrior(ColorPriorConfig(color=(0.0, 1.0, 0.0)))
    out = call(prior, imgs)
    assert torch.allclose(out["loss_color"], torch.tensor(2.0))  # ||red − green||² on the object pixels
    assert [round(float(out[k]), 6) for k in ("mean_r", "mean_g", "mean_b", "coverage")] == [1.0, 0.0, 0.0, 0.5]
    out["loss_color"].backward()
    assert bool(imgs.grad[0, 2:].eq(0).all()) and bool(imgs.grad[0, :2, :, 1].lt(0).all())
    # without a background every pixel counts; a per-pixel background (global steps) is used when given
    assert float(call(prior, imgs, context={"background_color": None})["coverage"]) == 1.0
    bg = imgs.detach().clone()
    assert float(call(prior, imgs, context={"background_images": bg})["coverage"]) == 0.0


def test_color_prior_config_is_checked():
    with pytest.raises(ConfigError, match=r"^guidance.terms.0.color"):
        compose({"name": "color-prior", "color": [1.0, 2.0]})
    with pytest.raises(ConfigError, match=r"^guidance.terms.0: color is \[2.0, 0.0, 0.0\]; use RGB values in "
                                          r"\[0, 1\]$"):  # fmt: skip
        compose({"name": "color-prior", "color": [2.0, 0.0, 0.0]})
    with pytest.raises(ConfigError, match=r"^softness is 0.0; it must be a positive RGB distance"):
        ColorPriorConfig(softness=0.0)


# ---------------------------------------------------------------------------------------------- example plugin
def test_example_plugin_brightness_guidance_alone_and_as_a_compose_term(monkeypatch):
    monkeypatch.syspath_prepend(str(REPO / "examples" / "gaussedit-example-plugin" / "src"))
    core = [ep for group in KINDS.values() for ep in metadata.entry_points(group=group)]
    ep = metadata.EntryPoint("example-brightness", "gaussedit_example_plugin.guidance:SPEC", "gaussedit.guidance")
    registry = Registry([*core, ep])
    alone = registry.create("guidance", "example-brightness", {"target": 0.8}, where="guidance")
    imgs = images()
    out = call(alone, imgs)
    assert torch.allclose(out["loss_brightness"], (imgs.mean() - 0.8) ** 2)
    g = compose(SDS, {"name": "example-brightness", "weight": 0.5, "target": 0.8}, registry=registry)
    out = call(g, imgs)
    assert torch.allclose(out["loss_example_brightness"], 0.5 * (imgs.mean() - 0.8) ** 2)
    assert torch.allclose(out["example_brightness.brightness"], imgs.mean())
    with pytest.raises(ConfigError, match=r"^guidance.terms.1.target: "):
        compose(SDS, {"name": "example-brightness", "target": "bright"}, registry=registry)
