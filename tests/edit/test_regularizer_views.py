"""The regulariser's own cameras ([regularizer_views], edit.regularizer.resolution), build-time checks of the
view batches against the models' ``frames``, the shared model cache, and resuming checkpoints written before
these keys existed."""

from __future__ import annotations

import copy
import logging

import pytest
import torch

from gaussedit.cameras.orbit import orbit_basis
from gaussedit.config import ComponentRef
from gaussedit.edit import EditEngine, run_edit
from gaussedit.run import checkpoint as ckpt
from gaussedit.errors import ConfigError

REG_TINY = ["regularizer.model_params.resolution=[24, 24]", "regularizer.model_params.num_points=1024"]
RING = [
    *REG_TINY,
    "regularizer.model_params.frames=4",
    "edit.batch_size=4",
    "regularizer_views.name=ring",
    "regularizer_views.frames=4",
    "edit.regularizer.resolution=[24, 24]",
]
"""``mock-janus`` overrides: a 4-view regulariser fed 24x24 renders of one ring per step."""


class Spy:
    """Wraps a ScoreDistillation and records, per call, the images' shape, the cameras and the timesteps."""

    def __init__(self, inner) -> None:
        self.inner, self.multiview, self.frames, self.seen = inner, inner.multiview, inner.frames, []

    def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
        out = self.inner.compute(images, prompt, cameras, timestep_range=timestep_range, generator=generator,
                                 context=context)  # fmt: skip
        self.seen.append({"images": tuple(images.shape), "cameras": cameras, "t": out.timesteps, "context": context})
        return {"loss_sds": out.loss}


def spherical(cameras, center):
    """(C,) distance, elevation and azimuth (degrees) of the camera centres around ``center``, up +z."""
    offset = cameras.centers.double() - center.double()
    up, a0, a90 = orbit_basis("+z")
    dist = offset.norm(dim=1)
    return dist, torch.rad2deg(torch.asin((offset @ up) / dist)), torch.rad2deg(torch.atan2(offset @ a90, offset @ a0))


def test_regularizer_steps_use_the_ring_sampler_at_the_regularizer_resolution(small_scene, tiny_config):
    cfg = tiny_config(*RING, iterations=4, prompt="a V* sphere", pipeline="mock-janus")
    engine = EditEngine(small_scene.gaussians, cfg)
    assert type(engine.ctx.regularizer_views).__name__ == "RingViewSampler"
    assert engine.ctx.regularizer.model.frames == 4 and engine.ctx.guidance.frames == 1
    engine.ctx.guidance, engine.ctx.regularizer = primary, reg = Spy(engine.ctx.guidance), Spy(engine.ctx.regularizer)
    result = engine.run()
    assert len(primary.seen) == 2 and len(reg.seen) == 2
    center = engine.ctx.roi.center
    for call in reg.seen:
        cams = call["cameras"]
        assert call["images"] == (4, 24, 24, 3) and (cams.width, cams.height) == (24, 24)
        dist, elevation, azimuth = spherical(cams, center)
        assert torch.allclose(dist, dist[:1].expand(4), atol=1e-4)
        assert torch.allclose(elevation, elevation[:1].expand(4), atol=1e-3)
        gaps = torch.remainder(azimuth.diff(), 360.0)
        assert torch.allclose(gaps, torch.full_like(gaps, 90.0), atol=1e-3)
        assert torch.equal(call["t"], call["t"][:1].expand(4))  # one timestep for the ring
        assert call["context"]["up_axis"] == "+z"
    for call in primary.seen:  # primary steps: the orbit sampler at edit.resolution
        assert call["images"] == (4, 32, 32, 3) and call["cameras"].width == 32
        gaps = torch.remainder(spherical(call["cameras"], center)[2].diff(), 360.0)
        assert not torch.allclose(gaps, torch.full_like(gaps, 90.0), atol=1.0)
    assert result.report["versions"]["components"]["regularizer_views"]["name"] == "ring"
    assert result.report["config"]["regularizer_views"]["name"] == "ring"
    assert result.report["config"]["edit"]["regularizer"]["resolution"] == [24, 24]


def test_ring_runs_are_deterministic(small_scene, tiny_config):
    cfg = tiny_config(*RING, iterations=3, prompt="a V* sphere", pipeline="mock-janus")
    assert run_edit(small_scene.gaussians, cfg).edited.equal(run_edit(small_scene.gaussians, cfg).edited)


def test_without_regularizer_views_the_main_sampler_is_used(small_scene, tiny_config):
    """Naming the main sampler again (same parameters) and the edit resolution changes no byte of the output."""
    base = tiny_config(*REG_TINY, iterations=4, prompt="a V* sphere", pipeline="mock-janus")
    same = copy.deepcopy(base)
    same.regularizer_views = ComponentRef(base.view_sampler.name, copy.deepcopy(base.view_sampler.params))
    same.edit.regularizer.resolution = base.edit.resolution
    assert base.regularizer_views is None and base.edit.regularizer.resolution is None
    assert run_edit(small_scene.gaussians, base).edited.equal(run_edit(small_scene.gaussians, same).edited)


def test_batch_not_a_multiple_of_the_regularizer_frames_fails_at_construction(small_scene, tiny_config):
    cfg = tiny_config(*REG_TINY, "regularizer.model_params.frames=4", prompt="a V* sphere", pipeline="mock-janus")
    assert cfg.edit.batch_size == 2
    with pytest.raises(ConfigError, match=r"^regularizer: model 'mock-multiview' takes 4 views per sample "
                                          r"\(frames = 4\) but edit.batch_size is 2; set edit.batch_size to a "
                                          r"multiple of 4$"):  # fmt: skip
        EditEngine(small_scene.gaussians, cfg)


def test_batch_not_a_multiple_of_a_ring_fails_at_construction(small_scene, tiny_config):
    with pytest.raises(ConfigError, match=r"^view_sampler: view sampler 'ring' draws groups of 4 cameras "
                                          r"\(frames = 4\) but edit.batch_size is 2"):  # fmt: skip
        EditEngine(small_scene.gaussians, tiny_config("view_sampler=ring"))
    cfg = tiny_config(*REG_TINY, "regularizer_views=ring", prompt="a V* sphere", pipeline="mock-janus")
    with pytest.raises(ConfigError, match=r"^regularizer_views: view sampler 'ring' draws groups of 4 cameras"):
        EditEngine(small_scene.gaussians, cfg)


def test_regularizer_views_must_share_the_up_axis(small_scene, tiny_config):
    cfg = tiny_config(*RING, "regularizer_views.up_axis=-y", prompt="a V* sphere", pipeline="mock-janus")
    with pytest.raises(ConfigError, match=r"regularizer_views.up_axis is '-y' but view_sampler.up_axis is '\+z'"):
        EditEngine(small_scene.gaussians, cfg)


def test_a_multiview_model_fed_single_views_is_warned_about(small_scene, tiny_config, caplog):
    cfg = tiny_config(*REG_TINY, "regularizer.model_params.frames=4", "edit.batch_size=4", prompt="a V* sphere",
                      pipeline="mock-janus")  # fmt: skip
    with caplog.at_level(logging.WARNING, logger="gaussedit.edit.views"):
        EditEngine(small_scene.gaussians, cfg)
    assert 'set [regularizer_views] name = "ring", frames = 4' in caplog.text


def test_regularizer_resolution_is_checked(tiny_config):
    with pytest.raises(ConfigError, match=r"edit.regularizer.resolution: \(width, height\) must be at least 8"):
        tiny_config("edit.regularizer.resolution=[4, 4]")


def test_the_same_model_under_guidance_and_regularizer_is_loaded_once(small_scene, tiny_config):
    cfg = tiny_config()
    cfg.guidance.params["model"] = "mock-multiview"  # a regulariser must be multi-view (check_view_setup)
    cfg.regularizer = ComponentRef(cfg.guidance.name, copy.deepcopy(cfg.guidance.params))
    engine = EditEngine(small_scene.gaussians, cfg)
    assert engine.ctx.guidance is not engine.ctx.regularizer
    assert engine.ctx.guidance.model is engine.ctx.regularizer.model
    other = copy.deepcopy(cfg)
    other.regularizer.params["model_params"]["num_points"] = 512
    engine = EditEngine(small_scene.gaussians, other)
    assert engine.ctx.guidance.model is not engine.ctx.regularizer.model
    assert engine.ctx.regularizer.model.denoiser is not engine.ctx.guidance.model.denoiser


def test_checkpoints_from_before_the_new_keys_resume(small_scene, tiny_config, tmp_path):
    cfg = tiny_config("edit.checkpoint_every=2", iterations=4)
    first = EditEngine(small_scene.gaussians, cfg, out_dir=tmp_path / "run")
    first.optimize.iteration(0)
    first.optimize.iteration(1)
    data = first.ctx.checkpoint_data()
    del data.state["config"]["regularizer_views"]  # the config of an older version
    del data.state["config"]["edit"]["regularizer"]["resolution"]
    second = EditEngine(small_scene.gaussians, cfg, out_dir=tmp_path / "run")
    second.restore(data)
    assert second.ctx.step == 2
    changed = copy.deepcopy(data)
    changed.state["config"]["edit"]["batch_size"] = 3
    with pytest.raises(ckpt.CheckpointError, match="differs in: edit"):
        EditEngine(small_scene.gaussians, cfg, out_dir=tmp_path / "run").restore(changed)
