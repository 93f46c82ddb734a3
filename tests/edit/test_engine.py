"""The edit engine on tiny runs: what is optimised, hooks, context, determinism, outputs and output safety."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from PIL import Image

from gaussedit.edit import EditEngine, run_edit
from gaussedit.run.folder import OUTPUT_FILES
from gaussedit.errors import GaussEditError
from gaussedit.protocols import SCENE_CONTEXT_KEYS
from gaussedit.registry import Registry, hookimpl
from gaussedit.scene.gaussians import TENSOR_FIELDS


class Recorder:
    """A hook plugin that records every call."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, dict]] = []

    @hookimpl
    def gaussedit_edit_start(self, config, scene, edited_count, out_dir):
        self.calls.append(("start", {"edited_count": edited_count, "n": len(scene), "out_dir": out_dir}))

    @hookimpl
    def gaussedit_iteration_end(self, step, losses, mode, guidance):
        self.calls.append(("iteration", {"step": step, "loss": losses["loss"], "mode": mode, "guidance": guidance}))

    @hookimpl
    def gaussedit_checkpoint(self, step, path):
        self.calls.append(("checkpoint", {"step": step, "path": path}))

    @hookimpl
    def gaussedit_edit_end(self, scene, report, out_dir):
        self.calls.append(("end", {"n": len(scene), "report": report}))


def test_only_the_edited_gaussians_change(small_scene, tiny_config):
    scene = small_scene.gaussians
    engine = EditEngine(scene, tiny_config())
    before = engine.ctx.edited()
    result = engine.run()
    mask = engine.ctx.split.inside_mask
    assert result.untouched.equal(scene.subset(~mask))
    n_out = int((~mask).sum())
    assert result.scene.subset(torch.arange(n_out)).equal(scene.subset(~mask))
    assert len(result.edited) == int(mask.sum()) == small_scene.n_object
    moved = [name for name in TENSOR_FIELDS if not torch.equal(getattr(before, name), getattr(result.edited, name))]
    assert {"means", "log_scales", "opacity_logits", "sh_dc"} <= set(moved)
    assert scene.equal(small_scene.gaussians)  # the input is not modified


def test_one_adam_group_per_attribute_with_configured_rates(small_scene, tiny_config):
    engine = EditEngine(small_scene.gaussians, tiny_config("edit.lr.means=0.123", "edit.lr.opacity=0.5"))
    lrs = {g["name"]: g["lr"] for g in engine.ctx.optimizer.param_groups}
    assert lrs == {"means": 0.123, "log_scales": 5e-3, "quats": 1e-3, "opacity_logits": 0.5, "sh_dc": 5e-2}
    params = [g["params"][0] for g in engine.ctx.optimizer.param_groups]
    assert all(p.requires_grad and p.is_leaf for p in params)
    assert sum(p.shape[0] for p in params[:1]) == small_scene.n_object


def test_hooks_are_called_at_the_right_moments(small_scene, tiny_config, tmp_path):
    registry = Registry()
    recorder = Recorder()
    registry.hook_manager().register(recorder)
    run_edit(small_scene.gaussians, tiny_config("edit.checkpoint_every=2", iterations=5), registry=registry,
             out_dir=tmp_path / "run")  # fmt: skip
    kinds = [k for k, _ in recorder.calls]
    assert kinds[0] == "start" and kinds[-1] == "end"
    assert recorder.calls[0][1]["edited_count"] == small_scene.n_object
    assert recorder.calls[0][1]["n"] == len(small_scene.gaussians)
    steps = [d["step"] for k, d in recorder.calls if k == "iteration"]
    assert steps == [1, 2, 3, 4, 5]
    assert {d["mode"] for k, d in recorder.calls if k == "iteration"} <= {"local", "global"}
    assert {d["guidance"] for k, d in recorder.calls if k == "iteration"} == {"primary"}
    ckpts = [d for k, d in recorder.calls if k == "checkpoint"]
    assert [d["step"] for d in ckpts] == [2, 4, 5]  # every 2, then the final one
    assert all(Path(d["path"]).name.startswith("step-") for d in ckpts)
    assert recorder.calls[-1][1]["report"]["status"] == "finished"


class ContextSpy:
    """Wraps a guidance and records the context keys and image sizes of every call."""

    def __init__(self, inner) -> None:
        self.inner, self.multiview, self.seen = inner, getattr(inner, "multiview", False), []
        self.context_keys = getattr(inner, "context_keys", ())

    def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
        bg = context.get("background_images")
        self.seen.append({
            "keys": set(context), "prompt": prompt.text, "range": timestep_range,
            "bg": None if bg is None else bg.shape, "depth": context.get("background_depths"),
            "up_axis": context.get("up_axis"), "cameras": cameras, "images": tuple(images.shape),
        })  # fmt: skip
        return self.inner(images, prompt, cameras, timestep_range=timestep_range, generator=generator, context=context)


@pytest.mark.parametrize("p_local", [0.0, 1.0])
def test_local_and_global_steps_get_their_prompt_and_context(small_scene, tiny_config, p_local):
    engine = EditEngine(small_scene.gaussians, tiny_config(f"edit.p_local={p_local}", iterations=3))
    engine.ctx.guidance = spy = ContextSpy(engine.ctx.guidance)
    engine.run()
    assert len(spy.seen) == 3
    roi_keys = {"object_center", "object_half_extents", "object_rotation", "up_axis", "iteration"}
    assert roi_keys <= set(SCENE_CONTEXT_KEYS)
    for call in spy.seen:
        assert call["range"] == (0.02, 0.98)
        assert call["up_axis"] == "+z"
        if p_local == 1.0:
            assert call["keys"] == roi_keys | {"background_color"}
            assert call["prompt"] == "a red sphere"
        else:
            assert call["keys"] == roi_keys | {"background_images", "background_depths"}
            assert call["prompt"] == "a red sphere in a scene"
            assert tuple(call["bg"]) == (2, 32, 32, 3)
            depth = call["depth"]
            assert depth.shape == (2, 32, 32, 1) and bool((depth > 0).any()) and bool((depth == 0).any())


def test_timestep_schedule_reaches_the_guidance(small_scene, tiny_config):
    cfg = tiny_config("edit.timesteps.milestones=[2]", "edit.timesteps.ranges=[[0.5, 0.9], [0.1, 0.2]]", iterations=4)
    engine = EditEngine(small_scene.gaussians, cfg)
    engine.ctx.guidance = spy = ContextSpy(engine.ctx.guidance)
    engine.run()
    assert [c["range"] for c in spy.seen] == [(0.5, 0.9), (0.5, 0.9), (0.1, 0.2), (0.1, 0.2)]


def test_regularizer_alternates_with_the_category_prompt(small_scene, tiny_config):
    overrides = ["regularizer.model_params.resolution=[32, 32]", "regularizer.model_params.num_points=1024"]
    cfg = tiny_config(*overrides, iterations=6, prompt="a V* sphere", pipeline="mock-janus")
    engine = EditEngine(small_scene.gaussians, cfg)
    engine.ctx.guidance, engine.ctx.regularizer = primary, reg = ContextSpy(engine.ctx.guidance), ContextSpy(engine.ctx.regularizer)
    result = engine.run()
    assert len(primary.seen) == 3 and len(reg.seen) == 3
    assert {c["prompt"] for c in reg.seen} == {"a sphere"}
    assert all("background_color" in c["keys"] for c in reg.seen)  # the regulariser sees local renders
    assert result.report["iterations"]["regularizer_steps"] == 3
    assert result.report["loss_curve"]["guidance"] == ["primary", "regularizer"] * 3
    assert "janus" in result.report["evaluation"]


def test_same_seed_same_bytes_and_another_seed_differs(small_scene, tiny_config):
    a = run_edit(small_scene.gaussians, tiny_config(seed=3)).edited
    b = run_edit(small_scene.gaussians, tiny_config(seed=3)).edited
    c = run_edit(small_scene.gaussians, tiny_config(seed=4)).edited
    assert a.equal(b)
    assert not a.equal(c)


def test_outputs_and_report(small_scene, tiny_config, tmp_path):
    out = tmp_path / "run"
    result = run_edit(small_scene.gaussians, tiny_config(iterations=4), out_dir=out)
    for name in OUTPUT_FILES:
        assert (out / name).is_file(), name
    assert [p.name for p in (out / "checkpoints").iterdir()] == ["step-000004.safetensors"]
    report = json.loads((out / "report.json").read_text())
    assert report == json.loads(json.dumps(result.report))
    assert report["seed"] == 0 and report["config"]["edit"]["iterations"] == 4
    assert report["counts"]["inside_roi"] == small_scene.n_object
    assert report["counts"]["outside_roi"] == small_scene.n_ground
    assert report["counts"]["output"] == len(small_scene.gaussians)
    assert len(report["loss_curve"]["loss"]) == 4 and report["loss_curve"]["step"] == [1, 2, 3, 4]
    assert report["versions"]["components"]["renderer"]["name"] == "cpu"
    assert report["versions"]["torch"] == torch.__version__
    timings = report["timings_s"]
    for key in ("setup", "loop", "loop_render", "loop_guidance", "loop_backward", "loop_optimizer", "loop_other"):
        assert timings[key] >= 0
    with Image.open(out / "before.png") as im:
        assert im.size == (2 * 32 + 2, 32)  # 2 views side by side with 2 px padding


def test_in_memory_run_writes_nothing(small_scene, tiny_config, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = run_edit(small_scene.gaussians, tiny_config(iterations=2))
    assert result.out_dir is None and list(tmp_path.iterdir()) == []


def test_non_empty_out_dir_needs_force(small_scene, tiny_config, tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(GaussEditError, match=r"is not empty; choose a new folder, pass --force"):
        run_edit(small_scene.gaussians, tiny_config(iterations=2), out_dir=out)
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt"]
    run_edit(small_scene.gaussians, tiny_config(iterations=2), out_dir=out, force=True)
    assert (out / "edited.ply").is_file() and (out / "notes.txt").read_text() == "mine"


def test_errors_before_anything_is_written(small_scene, tiny_config, tmp_path):
    out = tmp_path / "run"
    cfg = tiny_config()
    cfg.roi = "box:10,10,10,11,11,11"
    with pytest.raises(GaussEditError, match="contains none of the scene"):
        run_edit(small_scene.gaussians, cfg, out_dir=out)
    cfg = tiny_config("guidance.model=mock-nope")
    with pytest.raises(GaussEditError, match="unknown model 'mock-nope'"):
        run_edit(small_scene.gaussians, cfg, out_dir=out)
    assert not out.exists()


def test_densify_changes_the_count_and_keeps_running(small_scene, tiny_config):
    cfg = tiny_config(
        "edit.densify.enabled=true", "edit.densify.start=2", "edit.densify.every=2", "edit.densify.stop=100",
        "edit.densify.grad_threshold=0.0", "edit.densify.max_gaussians=400", iterations=6,
    )  # fmt: skip
    result = run_edit(small_scene.gaussians, cfg)
    assert small_scene.n_object < len(result.edited) <= 400
    assert result.report["counts"]["edited_final"] == len(result.edited)
    assert len(result.scene) == small_scene.n_ground + len(result.edited)


@pytest.mark.parametrize("model, asks", [("mock-shape", True), ("mock-random", False)])
def test_the_untouched_scene_is_rendered_as_context_only_for_a_guidance_that_asks(small_scene, tiny_config, model,
                                                                                   asks):
    """A global step renders G_n alone (no grad, RGB+ED) only when the guidance's context_keys name it."""
    from gaussedit.edit import EditEngine

    params = ["guidance.model_params={resolution = [32, 32]}"] if model == "mock-random" else []
    cfg = tiny_config(f"guidance.model={model!r}", *params, "edit.p_local=0.0", iterations=3)
    engine = EditEngine(small_scene.gaussians, cfg)
    assert ("background_images" in engine.ctx.guidance.context_keys) is asks
    modes = []
    renderer = engine.ctx.renderer

    class Counting:  # the render modes the renderer is asked for (G_n's comes with the main render, shared)
        capabilities = renderer.capabilities

        def rasterize(self, *args, **kw):
            modes.append(kw.get("render_mode", "RGB"))
            return renderer.rasterize(*args, **kw)

        def rasterize_with_prefix(self, *args, **kw):
            modes.extend([kw["render_mode"], kw["prefix_render_mode"]])
            return renderer.rasterize_with_prefix(*args, **kw)

    engine.ctx.renderer = Counting()
    seen = []
    guidance = engine.ctx.guidance
    engine.ctx.guidance = lambda images, prompt, cameras, **kw: seen.append(sorted(kw["context"])) or guidance(
        images, prompt, cameras, **kw
    )
    engine.ctx.guidance.context_keys = guidance.context_keys
    for i in range(3):
        engine.optimize.iteration(i)
    assert modes.count("RGB+ED") == (3 if asks else 0) and modes.count("RGB") == 3
    assert all(("background_images" in keys) is asks and ("background_color" in keys) is not asks for keys in seen)
