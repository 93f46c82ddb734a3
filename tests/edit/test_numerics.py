"""The numerical guard (issue 12): a non-finite loss, gradient or parameter stops the run at that step with one line
naming the step, the stage and the component; the last good checkpoint stays, the report says "failed", and no
``edited.ply`` is written."""

from __future__ import annotations

import json
import sys
from importlib.metadata import EntryPoint, entry_points

import pytest
import torch

from gaussedit.edit import run_edit
from gaussedit.run.numerics import NonFiniteError, NumericalGuard, _all_finite
from gaussedit.registry import KINDS, Registry

NAN_GUIDANCE = '''
"""A guidance that turns non-finite from iteration ``at`` on: a NaN loss, or a finite loss with an infinite
image gradient (sqrt at 0)."""
from dataclasses import dataclass
import torch
from gaussedit.registry import ComponentSpec

@dataclass
class NanConfig:
    at: int = 2
    mode: str = "loss"

class NanGuidance:
    multiview = False

    def __init__(self, config):
        self.config = config

    def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
        loss = (images - 0.5).pow(2).mean()
        if context["iteration"] >= self.config.at:
            if self.config.mode == "loss":
                loss = loss * float("nan")
            else:
                loss = loss + torch.sqrt(images - images.detach()).sum()
        return {"loss_mean": loss}

SPEC = ComponentSpec(kind="guidance", description="non-finite from an iteration on", config=NanConfig,
                     build=lambda config, context: NanGuidance(config))
'''

NAN_REFINER = '''
"""A refiner whose targets are NaN."""
from dataclasses import dataclass
import torch
from gaussedit.registry import ComponentSpec

@dataclass
class NanRefinerConfig:
    strength: float = 0.5

class NanRefiner:
    def __init__(self, config):
        self.config = config

    def refine(self, images, prompt, cameras, *, strength, generator, context=None):
        return torch.full_like(images, float("nan"))

SPEC = ComponentSpec(kind="refiner", description="NaN targets", config=NanRefinerConfig,
                     build=lambda config, context: NanRefiner(config))
'''


@pytest.fixture
def registry(tmp_path, monkeypatch):
    (tmp_path / "nan_guidance.py").write_text(NAN_GUIDANCE)
    (tmp_path / "nan_refiner.py").write_text(NAN_REFINER)
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in ("nan_guidance", "nan_refiner"):
        sys.modules.pop(name, None)
    installed = [ep for group in KINDS.values() for ep in entry_points(group=group)]
    return Registry([
        *installed,
        EntryPoint("nan-guidance", "nan_guidance:SPEC", "gaussedit.guidance"),
        EntryPoint("nan-refiner", "nan_refiner:SPEC", "gaussedit.refiners"),
    ])  # fmt: skip


def _checkpoints_are_finite(out) -> list[str]:
    from safetensors.torch import load_file

    names = sorted(p.name for p in (out / "checkpoints").glob("*.safetensors"))
    for name in names:
        tensors = load_file(out / "checkpoints" / name)
        assert all(torch.isfinite(t).all() for t in tensors.values() if t.is_floating_point()), name
    return names


@pytest.mark.parametrize(
    "mode, message",
    [
        ("loss", r"^step 3 of stage 2 \(optimisation\): the guidance 'nan-guidance' returned a non-finite loss_mean "
                 r"\(nan\); the run stopped"),
        ("grad", r"^step 3 of stage 2 \(optimisation\): the guidance 'nan-guidance' produced a non-finite gradient "
                 r"of \w+ \(\d+ of \d+ rows\)"),
    ],
)  # fmt: skip
def test_non_finite_guidance_stops_the_run_at_its_step(registry, tiny_config, small_scene, tmp_path, mode, message):
    cfg = tiny_config(f"guidance={{name = 'nan-guidance', at = 2, mode = '{mode}'}}", "edit.checkpoint_every=1",
                      "edit.keep_checkpoints=10", iterations=5)  # fmt: skip
    out = tmp_path / "run"
    with pytest.raises(NonFiniteError, match=message) as exc:
        run_edit(small_scene.gaussians, cfg, registry=registry, out_dir=out)
    assert "\n" not in str(exc.value)
    assert not (out / "edited.ply").exists()
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and report["error"]["type"] == "NonFiniteError"
    assert report["error"]["step"] == 2
    assert _checkpoints_are_finite(out) == ["step-000001.safetensors", "step-000002.safetensors"]


def test_a_learning_rate_that_overflows_the_scales_blames_the_renderer_in_one_line(tiny_config, small_scene, tmp_path):
    cfg = tiny_config("edit.lr.scales=1000", "edit.checkpoint_every=1", iterations=5)
    out = tmp_path / "run"
    with pytest.raises(NonFiniteError, match=r"^step 2 of stage 2 \(optimisation\): the renderer 'cpu' produced a "
                                             r"non-finite gradient of log_scales"):  # fmt: skip
        run_edit(small_scene.gaussians, cfg, out_dir=out)
    assert not (out / "edited.ply").exists()
    assert _checkpoints_are_finite(out) == ["step-000001.safetensors"]


def test_non_finite_refinement_targets_stop_stage_3(registry, tiny_config, small_scene, tmp_path):
    cfg = tiny_config("refiner={name = 'nan-refiner'}", "refine.iterations=3", "refine.views=2",
                      "refine.heldout_views=0", "refine.batch_size=1", "refine.resolution=[16, 16]",
                      iterations=2)  # fmt: skip
    out = tmp_path / "run"
    with pytest.raises(NonFiniteError, match=r"stage 3 \(refinement\): the refiner 'nan-refiner' produced "
                                             r"non-finite targets"):  # fmt: skip
        run_edit(small_scene.gaussians, cfg, registry=registry, out_dir=out)
    assert not (out / "edited.ply").exists()
    assert json.loads((out / "report.json").read_text())["status"] == "failed"
    assert _checkpoints_are_finite(out)  # the end-of-stage-2 checkpoint resumes


def test_guard_checks_name_the_tensor_the_rows_and_the_learning_rate():
    guard = NumericalGuard("stage 2 (optimisation)", "the renderer 'cpu'", {"primary": "the guidance 'sds'"},
                           {"opacity_logits": "edit.lr.opacity"})  # fmt: skip
    good = {"means": torch.zeros(4, 3), "opacity_logits": torch.zeros(4, 1)}
    guard.check_losses(1, {"loss_sds": torch.tensor(0.5), "t": torch.tensor(float("nan"))})  # only loss_* counts
    guard.check_parameters(1, good)
    bad = dict(good, opacity_logits=torch.tensor([[0.0], [float("inf")], [float("nan")], [1.0]]))
    with pytest.raises(NonFiniteError, match=r"^step 7 of stage 2 \(optimisation\): the Adam step made "
                                             r"opacity_logits non-finite \(2 of 4 rows, edit.lr.opacity\)"):
        guard.check_parameters(7, bad)
    with pytest.raises(NonFiniteError, match=r"the guidance 'sds' returned a non-finite loss_sds \(inf\)"):
        guard.check_losses(3, {"loss_sds": torch.tensor(float("inf"))})
    means = torch.zeros(4, 3, requires_grad=True)
    means.grad = torch.tensor([[0.0, float("nan"), 0.0]] + [[0.0] * 3] * 3)
    with pytest.raises(NonFiniteError, match=r"the renderer 'cpu' produced a non-finite gradient of means "
                                             r"\(1 of 4 rows\)"):
        guard.check_gradients(2, {"means": means})


def test_the_finiteness_check_is_exact_where_a_sum_is_not():
    """The guard's quick check sums each tensor; finite values whose sum overflows still count as finite, and a
    single NaN, +inf or -inf anywhere (also +inf beside -inf, whose sum is NaN) does not."""
    huge = torch.full((64,), 3.0e38)  # finite, sum overflows float32
    assert _all_finite([huge, torch.ones(3)]) and _all_finite([torch.tensor([1e300], dtype=torch.float64)])
    assert _all_finite([]) and _all_finite([torch.zeros(0)])
    for bad in (float("nan"), float("inf"), -float("inf")):
        t = torch.ones(1000)
        t[617] = bad
        assert not _all_finite([torch.ones(5), t])
    assert not _all_finite([torch.tensor([float("inf"), -float("inf")])])
