"""Acceptance (issue 23): every output contract the conformance kit checks is checked where a run calls the
component. A pip-installed distribution ships one component per broken contract; each run stops with the kit's
line naming the component, its entry point and distribution, exit code 1, no traceback (one with --debug), a
report saying "failed" and its checkpoint kept."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from gaussedit.testing import pip_install, write_distribution

pytestmark = pytest.mark.slow

DIST = "contract-breakers 1.0.0"
SMALL = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
    "edit.checkpoint_every=1", "edit.log_every=0", "refine.iterations=2", "refine.batch_size=2",
]  # fmt: skip

BREAKERS = '''
"""Components that keep their contract for two calls in the edit loop, then break one output contract each
(tests/e2e/test_output_contracts.py)."""
from dataclasses import dataclass, replace

from gaussedit.registry import ComponentSpec

GOOD_CALLS = 2


@dataclass
class NoSettings:
    pass


class Counted:
    def __init__(self):
        self.calls = 0

    def broken(self):
        self.calls += 1
        return self.calls > GOOD_CALLS


class Guidance(Counted):
    multiview = False

    def __init__(self, terms):
        super().__init__()
        self.terms = terms

    def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
        good = {"loss_mean": (images - 0.5).pow(2).mean()}
        return self.terms(images) if self.broken() else good


def guidance(terms, description):
    return ComponentSpec(kind="guidance", description=description, config=NoSettings,
                         build=lambda config, context: Guidance(terms))


VECTOR_LOSS = guidance(lambda im: {"loss_hue": (im - 0.5).pow(2).mean(dim=(1, 2, 3))}, "a (B,) loss")
NOT_A_DICT = guidance(lambda im: (im - 0.5).pow(2).mean(), "a tensor, not a dict")
NO_LOSS = guidance(lambda im: {"brightness": im.mean()}, "no loss_* term")
NO_GRADIENT = guidance(lambda im: {"loss_flat": im.detach().mean()}, "a loss without a gradient")


class ShortNoise(Counted):
    def __init__(self, denoiser):
        super().__init__()
        self.denoiser = denoiser

    def predict_noise(self, noisy, timesteps, cond, **kwargs):
        eps = self.denoiser.predict_noise(noisy, timesteps, cond, **kwargs)
        return eps[..., :-1] if self.broken() else eps


def short_noise_model(config, context):
    base = context.registry.create("model", "mock-shape", {"resolution": [32, 32], "num_points": 1024}, context)
    return replace(base, denoiser=ShortNoise(base.denoiser))


SHORT_NOISE = ComponentSpec(kind="model", description="an eps one column short", config=NoSettings,
                            build=short_noise_model)


class TwoChannels(Counted):
    def __init__(self, base):
        super().__init__()
        self.base = base

    def rasterize(self, *args, **kwargs):
        renders, alphas, meta = self.base.rasterize(*args, **kwargs)
        if args[0].requires_grad and self.broken():  # the loop's renders of G_e
            return renders[..., :2], alphas, meta
        return renders, alphas, meta


TWO_CHANNELS = ComponentSpec(kind="renderer", description="renders of 2 channels", config=NoSettings,
                             build=lambda config, context: TwoChannels(
                                 context.registry.create("renderer", "torch", {}, context)))


class TooBright(Counted):
    def refine(self, images, prompt, cameras, *, strength, generator, context=None):
        self.broken()
        return images * 0 + 1.5


TOO_BRIGHT = ComponentSpec(kind="refiner", description="targets above 1", config=NoSettings,
                           build=lambda config, context: TooBright())


class OneShort(Counted):
    def __init__(self, base):
        super().__init__()
        self.base = base

    def sample(self, batch, **kwargs):
        cameras = self.base.sample(batch, **kwargs)
        return cameras[: batch - 1] if self.broken() else cameras


ONE_SHORT = ComponentSpec(kind="view_sampler", description="one camera short", config=NoSettings,
                          build=lambda config, context: OneShort(context.registry.create(
                              "view_sampler", "orbit", {"width": 32, "height": 32}, context)))


class HalfMask:
    name, fingerprint = "half-mask", "0"

    def segment(self, image, prompt, *, depth=None, alpha=None):
        import torch

        return torch.ones(image.shape[0] // 2, image.shape[1])


class Boom:
    name, fingerprint = "boom", "0"

    def segment(self, image, prompt, *, depth=None, alpha=None):
        raise ValueError("boom")


HALF_MASK = ComponentSpec(kind="segmenter", description="a mask of half the rows", config=NoSettings,
                          build=lambda config, context: HalfMask())
BOOM = ComponentSpec(kind="segmenter", description="raises", config=NoSettings, build=lambda config, context: Boom())
'''

ENTRY_POINTS = {
    "gaussedit.guidance": {name: f"contract_breakers:{attr}" for name, attr in [
        ("vector-loss", "VECTOR_LOSS"), ("not-a-dict", "NOT_A_DICT"), ("no-loss", "NO_LOSS"),
        ("no-gradient", "NO_GRADIENT")]},
    "gaussedit.models": {"short-noise": "contract_breakers:SHORT_NOISE"},
    "gaussedit.renderers": {"two-channels": "contract_breakers:TWO_CHANNELS"},
    "gaussedit.refiners": {"too-bright": "contract_breakers:TOO_BRIGHT"},
    "gaussedit.view_samplers": {"one-short": "contract_breakers:ONE_SHORT"},
    "gaussedit.segmenters": {"half-mask": "contract_breakers:HALF_MASK", "boom": "contract_breakers:BOOM"},
}  # fmt: skip

CASES = {
    "guidance-vector-loss": (["guidance={name = 'vector-loss'}"], "guidance 'vector-loss'", "guidance-output",
                             "term 'loss_hue' has shape (2,); every term must be a scalar"),
    "guidance-not-a-dict": (["guidance={name = 'not-a-dict'}"], "guidance 'not-a-dict'", "guidance-output",
                            "the guidance returned a Tensor; return a dict of scalar tensors"),
    "guidance-no-loss": (["guidance={name = 'no-loss'}"], "guidance 'no-loss'", "guidance-output",
                         "no 'loss_*' term among ['brightness']; name the optimised terms loss_<name>"),
    "guidance-no-gradient": (["guidance={name = 'no-gradient'}"], "guidance 'no-gradient'", "guidance-gradient",
                             "the loss terms carry no gradient w.r.t. the images"),
    "compose-term-vector-loss": (["guidance={name = 'compose', terms = [{name = 'vector-loss'}]}"],
                                 "guidance 'vector-loss'", "guidance-output",
                                 "term 'loss_hue' has shape (2,); every term must be a scalar"),
    "model-short-noise": (["guidance.model='short-noise'", "guidance.model_params={}"], "model 'short-noise'",
                          "denoiser-shape", "the denoiser returned shape (2, 3, 32, 31) for noisy (2, 3, 32, 32)"),
    "renderer-two-channels": (["renderer={name = 'two-channels'}"], "renderer 'two-channels'", "render",
                              "renders has shape (2, 32, 32, 2), expected (2, 32, 32, 3)"),
    "refiner-too-bright": (["refiner={name = 'too-bright'}", "refine.strength=0.5"], "refiner 'too-bright'", "refine",
                           "refined images span [1.5, 1.5]; clamp to [0, 1]"),
    "view-sampler-one-short": (["view_sampler={name = 'one-short'}"], "view sampler 'one-short'", "sample",
                               "sample(2) returned 1 cameras; return exactly batch cameras"),
}  # fmt: skip


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    root = tmp_path_factory.mktemp("dists")
    project = write_distribution(root / "breakers", "contract-breakers", {"contract_breakers/__init__.py": BREAKERS},
                                 ENTRY_POINTS, version="1.0.0")  # fmt: skip
    return pip_install(root / "site", project)


def cli(site: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "COLUMNS": "400"}
    code = f"import sys; from gaussedit.cli.main import main; sys.exit(main({list(args)!r}))"
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)


def edit_args(scene, scene_file: Path, out: Path, sets: list[str]) -> list[str]:
    overrides = [a for item in [*SMALL, *sets] for a in ("--set", item)]  # a later table replaces SMALL's keys
    return ["edit", str(scene_file), "--config", "mock", "--roi", scene.roi_spec, "--prompt", "a red sphere",
            "--iterations", "4", "--out", str(out), *overrides]  # fmt: skip


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_broken_output_stops_the_run_with_the_kits_line(site, tmp_path, demo_scene, demo_scene_file, case):
    sets, component, check, what = CASES[case]
    out = tmp_path / "run"
    result = cli(site, *edit_args(demo_scene, demo_scene_file, out, sets))
    assert result.returncode == 1, result.stderr[-3000:]
    assert "Traceback" not in result.stderr, result.stderr[-3000:]
    errors = [line for line in result.stderr.splitlines() if line.startswith("gaussedit edit:")]
    assert len(errors) == 1, result.stderr[-3000:]
    assert errors[0].startswith(f"gaussedit edit: {component} ({DIST}) broke its output contract [{check}]: {what}")
    assert "; the run stopped after " in errors[0]
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "failed" and report["error"]["type"] == "ContractViolation"
    assert report["error"]["plugin"]["name"] == component.split("'")[1]
    step = 4 if case.startswith("refiner") else 2  # two good calls in the loop; stage 3 after all four iterations
    assert f"the run stopped after {step} iterations, checkpoint " in errors[0]
    assert (out / "checkpoints" / f"step-{step:06d}.safetensors").is_file()
    assert not (out / "edited.ply").exists()


def test_debug_shows_the_traceback(site, tmp_path, demo_scene, demo_scene_file):
    result = cli(site, "--debug", *edit_args(demo_scene, demo_scene_file, tmp_path / "run",
                                             ["guidance={name = 'vector-loss'}"]))  # fmt: skip
    assert result.returncode == 1
    assert "Traceback" in result.stderr and "ContractViolation" in result.stderr


@pytest.mark.parametrize("segmenter, line", [
    ("half-mask", "segmenter 'half-mask' (contract-breakers 1.0.0) broke its output contract [segment]: the mask of "
                  "half-mask has shape (32, 64), expected (64, 64); return an (H, W) float mask of the image's size"),
    ("boom", "segmenter 'boom' (contract-breakers 1.0.0) raised ValueError: boom"),
])  # fmt: skip
def test_a_broken_segmenter_stops_select_with_one_line_naming_it(site, tmp_path, demo_scene_file, segmenter, line):
    out = tmp_path / "sel.safetensors"
    result = cli(site, "select", str(demo_scene_file), "--click", "32,32", "--views", "2", "--size", "64",
                 "--segmenter", segmenter, "--out", str(out))  # fmt: skip
    assert result.returncode == 1, result.stderr[-3000:]
    assert result.stderr.strip().splitlines() == [f"gaussedit select: {line}"], result.stderr[-3000:]
    assert not out.exists() and not out.with_suffix(".png").exists()
