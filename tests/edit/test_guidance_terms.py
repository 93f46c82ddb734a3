"""Composed guidance terms in real (tiny) edits: SDS plus a weighted colour prior on the same step, weights and
schedules in the report's curves, and the build-time check that the category-guided regulariser is multi-view."""

from __future__ import annotations

import copy

import pytest
import torch

from gaussedit.config import ComponentRef
from gaussedit.edit import EditEngine, load_edit_config, run_edit
from gaussedit.errors import ConfigError

C0 = 0.28209479177387814
"""Degree-0 SH constant: colour = C0 · sh_dc + 0.5."""

PIPELINE = """
seed = 0
device = "cpu"

[renderer]
name = "cpu"

[guidance]
name = "compose"

[[guidance.terms]]
name = "sds"
model = "mock-shape"
cfg_scale = 1.0
[guidance.terms.model_params]
renderer = "cpu"
resolution = [32, 32]
num_points = 1024

[[guidance.terms]]
name = "color-prior"
weight = {weight}
color = [0.0, 1.0, 0.0]

[view_sampler]
name = "orbit"
width = 32
height = 32

[prompt]
local_template = "a OBJECT"
global_template = "a OBJECT in a scene"

[edit]
batch_size = 2
resolution = [32, 32]
log_every = 0

[edit.preview]
views = 2
width = 32
height = 32
"""
"""A tiny compose pipeline: mock SDS ("a red sphere") plus a green colour prior of weight ``{weight}``."""


@pytest.fixture
def compose_config(small_scene, tmp_path):
    """Factory: the compose pipeline with a colour-prior weight, extra overrides and an iteration count."""

    def make(weight: float = 1.0, *overrides: str, iterations: int = 6):
        path = tmp_path / f"compose-{weight}.toml"
        path.write_text(PIPELINE.replace("{weight}", repr(float(weight))), encoding="utf-8")
        return load_edit_config(path, list(overrides), roi=small_scene.roi_spec, prompt="a red sphere", seed=0,
                                iterations=iterations)  # fmt: skip

    return make


def mean_color(result) -> torch.Tensor:
    """(3,) mean RGB of the edited Gaussians' SH-DC colour."""
    return (C0 * result.edited.sh_dc.reshape(-1, 3) + 0.5).mean(dim=0)


def test_toml_arrays_of_tables_become_the_terms(compose_config):
    cfg = compose_config(0.5)
    assert cfg.guidance.name == "compose"
    terms = cfg.guidance.params["terms"]
    assert [t["name"] for t in terms] == ["sds", "color-prior"]
    assert terms[1] == {"name": "color-prior", "weight": 0.5, "color": [0.0, 1.0, 0.0]}
    assert terms[0]["model_params"]["renderer"] == "cpu"


def test_a_heavier_color_prior_pulls_the_edit_towards_its_color(small_scene, compose_config):
    """SDS wants a red sphere, the prior green: the mean colour moves monotonically to green with the weight."""
    green = torch.tensor([0.0, 1.0, 0.0])
    colors = [mean_color(run_edit(small_scene.gaussians, compose_config(w, iterations=20))) for w in (0.0, 1.0, 4.0)]
    distances = [float((c - green).norm()) for c in colors]
    assert distances[0] > distances[1] > distances[2], (distances, colors)
    g = [float(c[1]) for c in colors]
    r = [float(c[0]) for c in colors]
    assert g[0] < g[1] < g[2] and r[0] > r[1] > r[2]


def test_the_engine_optimises_the_sum_and_records_every_term(small_scene, compose_config):
    result = run_edit(small_scene.gaussians, compose_config(2.0, iterations=3))
    curve = result.report["loss_curve"]
    assert len(curve["terms"]) == 3
    for loss, terms in zip(curve["loss"], curve["terms"]):
        assert {"loss_sds", "loss_color_prior", "sds.grad_norm", "sds.timestep_mean", "color_prior.loss_color",
                "color_prior.mean_r", "color_prior.mean_g", "color_prior.mean_b", "color_prior.coverage",
                "weight.sds", "weight.color_prior"} <= set(terms)
        assert terms["weight.color_prior"] == 2.0 and terms["weight.sds"] == 1.0
        assert loss == pytest.approx(terms["loss_sds"] + terms["loss_color_prior"], rel=1e-5)
        assert terms["loss_color_prior"] == pytest.approx(2.0 * terms["color_prior.loss_color"], rel=1e-5)


def test_a_weight_schedule_switches_at_its_milestone_in_the_loop(small_scene, compose_config):
    cfg = compose_config(1.0, iterations=4)
    cfg.guidance.params["terms"][1]["weight_schedule"] = {"milestones": [2], "values": [0.0, 3.0]}
    result = run_edit(small_scene.gaussians, cfg)
    terms = result.report["loss_curve"]["terms"]
    assert [t["weight.color_prior"] for t in terms] == [0.0, 0.0, 3.0, 3.0]
    assert [t["loss_color_prior"] == 0.0 for t in terms] == [True, True, False, False]


def test_weight_zero_changes_no_random_draw(small_scene, compose_config):
    """A zero-weight prior is still evaluated (it draws nothing): the SDS curve is the plain SDS edit's."""
    composed = run_edit(small_scene.gaussians, compose_config(0.0, iterations=3))
    plain_cfg = compose_config(0.0, iterations=3)
    sds = plain_cfg.guidance.params["terms"][0]
    plain_cfg.guidance = ComponentRef("sds", {k: v for k, v in sds.items() if k != "name"})
    plain = run_edit(small_scene.gaussians, plain_cfg)
    assert composed.edited.equal(plain.edited)
    assert [t["loss_sds"] for t in composed.report["loss_curve"]["terms"]] == [
        t["loss_sds"] for t in plain.report["loss_curve"]["terms"]
    ]


# ---------------------------------------------------------------------------------------------- multiview check
def test_a_single_view_regularizer_is_refused_at_construction(small_scene, tiny_config):
    cfg = tiny_config()
    cfg.regularizer = ComponentRef(cfg.guidance.name, copy.deepcopy(cfg.guidance.params))
    with pytest.raises(ConfigError, match=r"^regularizer: guidance 'sds' with model 'mock-shape' is single-view "
                                          r"\(multiview = False\); category-guided regularization needs a multi-view "
                                          r"model such as mock-multiview or mvdream-onnx; set regularizer = false to "
                                          r"disable it$"):  # fmt: skip
        EditEngine(small_scene.gaussians, cfg)
    cfg.regularizer = ComponentRef("color-prior", {})
    with pytest.raises(ConfigError, match=r"^regularizer: guidance 'color-prior' is single-view"):
        EditEngine(small_scene.gaussians, cfg)


def test_a_multiview_regularizer_and_a_compose_one_with_a_multiview_term_are_accepted(small_scene, tiny_config):
    cfg = tiny_config()
    params = copy.deepcopy(cfg.guidance.params) | {"model": "mock-multiview"}
    cfg.regularizer = ComponentRef("sds", params)
    assert EditEngine(small_scene.gaussians, cfg).ctx.regularizer.multiview
    cfg.regularizer = ComponentRef("compose", {"terms": [{"name": "sds", **params}, {"name": "color-prior"}]})
    engine = EditEngine(small_scene.gaussians, cfg)
    assert engine.ctx.regularizer.multiview and [t.key for t in engine.ctx.regularizer.terms] == ["sds", "color_prior"]


def test_the_builtin_janus_pipeline_passes_the_check(small_scene, tiny_config):
    cfg = tiny_config("regularizer.model_params.resolution=[32, 32]", "regularizer.model_params.num_points=1024",
                      prompt="a V* sphere", pipeline="mock-janus")  # fmt: skip
    assert EditEngine(small_scene.gaussians, cfg).ctx.regularizer.multiview
