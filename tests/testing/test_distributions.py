"""Acceptance: the kit on real distributions pip-installed into a temporary folder (as a plugin author's CI would).

The example plugin passes every check of every component it exports; a deliberately broken distribution (a model
whose denoiser returns the wrong shape) fails with its one-line message.
"""

from __future__ import annotations

import shutil
import sys
from importlib import metadata
from pathlib import Path

import pytest

from gaussedit.registry import HOOKS_GROUP, KINDS, Registry
from gaussedit.testing import CHECKS, ConformanceError, check_model, pip_install, write_distribution

REPO = Path(__file__).resolve().parents[2]

BROKEN_MODULE = '''
"""A model plugin whose denoiser drops a channel: the kit must catch it."""
from dataclasses import dataclass

import torch

from gaussedit.protocols import DiffusionModel
from gaussedit.registry import ComponentSpec


@dataclass
class Config:
    resolution: int = 8


class Text:
    def encode(self, texts):
        return torch.tensor([[1.0 if t else 0.0] for t in texts])


class Denoiser:
    def predict_noise(self, noisy, timesteps, conditioning, *, cameras=None, context=None):
        return noisy[:, :2]


def build(config, context):
    return DiffusionModel(denoiser=Denoiser(), text_encoder=Text(), resolution=(config.resolution,) * 2,
                          name="broken-model")


SPEC = ComponentSpec(kind="model", description="broken on purpose", config=Config, build=build)
'''


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(registry, dists): a Registry of the installed plugins plus the two distributions pip-installed into a
    temporary folder (put on sys.path while the module runs); dists maps distribution name -> its entry points."""
    root = Path(tmp_path_factory.mktemp("dists"))
    example = root / "example"  # a copy, so the build leaves the checkout's example folder alone
    shutil.copytree(REPO / "examples" / "gaussedit-example-plugin", example,
                    ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))  # fmt: skip
    broken = write_distribution(
        root / "broken", "broken-gaussedit-model", {"broken_gaussedit_model/__init__.py": BROKEN_MODULE},
        {"gaussedit.models": {"broken-model": "broken_gaussedit_model:SPEC"}},
    )
    target = root / "site"
    pip_install(target, example, broken)
    groups = {*KINDS.values(), HOOKS_GROUP}
    dists = {d.metadata["Name"]: [ep for ep in d.entry_points if ep.group in groups]
             for d in metadata.distributions(path=[str(target)])}  # fmt: skip
    base = [ep for group in groups for ep in metadata.entry_points(group=group)]
    sys.path.insert(0, str(target))
    try:
        yield Registry(entry_points=[*base, *(ep for eps in dists.values() for ep in eps)]), dists
    finally:
        sys.path.remove(str(target))


def test_example_distribution_passes_the_kit(installed):
    registry, dists = installed
    components = [(kind, ep.name) for ep in dists["gaussedit-example-plugin"]
                  for kind, group in KINDS.items() if ep.group == group]  # fmt: skip
    assert ("model", "example-flat-color") in components
    for kind, name in components:
        report = CHECKS[kind](name, registry=registry)
        assert report.name == name and "build-deterministic" in report.checks
    assert "edit" in check_model("example-flat-color", {"color": [1.0, 0.0, 0.0]}, registry=registry)


def test_broken_distribution_fails_with_its_message(installed):
    registry, dists = installed
    assert [ep.name for ep in dists["broken-gaussedit-model"]] == ["broken-model"]
    with pytest.raises(ConformanceError) as info:
        check_model("broken-model", registry=registry)
    assert str(info.value) == (
        "check_model(broken-model) [denoiser-shape]: the denoiser returned shape (2, 2, 8, 8) for noisy "
        "(2, 3, 8, 8); predict_noise must return the noisy input's shape (the ε-prediction)"
    )
