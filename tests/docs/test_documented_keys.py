"""The keys a plugin meets are documented where plugin authors read, and the documentation is checked against the
code: the guidance ``context`` (docs/guidance.md), the hook arguments (docs/hooks.md) and the run report's keys
(docs/editing.md)."""

from __future__ import annotations

import inspect
import re
import typing
from pathlib import Path

import pytest
import torch

from gaussedit.protocols import SCENE_CONTEXT_KEYS, GuidanceContext
from gaussedit.registry import ComponentSpec, hookspecs

ROOT = Path(__file__).resolve().parents[2]


def table_rows(doc: str, header: str) -> list[list[str]]:
    """The cells of the Markdown table whose header row starts with ``header`` (backticks stripped from cells
    that are one code span)."""
    lines = (ROOT / "docs" / doc).read_text(encoding="utf-8").splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header))
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip().strip("|").split(" | ")]
        rows.append([c[1:-1] if re.fullmatch(r"`[^`]+`", c) else c for c in cells])
    return rows


def test_the_context_table_is_scene_context_keys_word_for_word() -> None:
    documented = {key: text for key, text in table_rows("guidance.md", "| key | type, shape and meaning |")}
    assert documented == SCENE_CONTEXT_KEYS
    assert set(typing.get_type_hints(GuidanceContext)) == set(SCENE_CONTEXT_KEYS)


def test_the_kit_context_has_every_key_a_run_gives() -> None:
    from gaussedit.testing import scene_context

    assert set(scene_context(2, size=8)) == set(SCENE_CONTEXT_KEYS)
    assert scene_context(2, size=(8, 6))["background_images"].shape == (2, 8, 6, 3)


def test_the_hook_argument_table_is_the_specs() -> None:
    specs = {name: list(inspect.signature(fn).parameters)
             for name, fn in vars(hookspecs).items() if name.startswith("gaussedit_") and callable(fn)}  # fmt: skip
    rows = table_rows("hooks.md", "| hook | argument | type and meaning |")
    documented: dict[str, list[str]] = {}
    for hook, argument, meaning in rows:
        assert meaning, f"{hook}({argument}) has no meaning documented"
        documented.setdefault(hook, []).append(argument)
    assert documented == specs
    assert {hook for hook, _ in table_rows("hooks.md", "| hook | when |")} == set(specs)


class _Spy:
    """A guidance that records every context it gets (and asks for the rendered keys)."""

    multiview = False
    context_keys = ("background_images", "background_depths")

    def __init__(self, seen: list) -> None:
        self.seen = seen

    def __call__(self, images, prompt, cameras, *, timestep_range, generator, context=None):
        self.seen.append({k: (tuple(v.shape) if isinstance(v, torch.Tensor) else v) for k, v in context.items()})
        return {"loss_mean": (images - 0.5).pow(2).mean()}


@pytest.mark.slow
def test_a_run_passes_only_documented_context_keys_and_reports_only_documented_keys(tmp_path) -> None:
    from dataclasses import dataclass

    from gaussedit.edit import EditEngine
    from gaussedit.testing import demo_scene, registry_with, tiny_edit_config

    @dataclass
    class NoSettings:
        pass

    seen: list = []
    spec = ComponentSpec(kind="guidance", description="spy", config=NoSettings, build=lambda c, ctx: _Spy(seen))
    config = tiny_edit_config("mock", "guidance={name = 'spy'}", "edit.p_local=0.5", iterations=8)
    result = EditEngine(demo_scene(small=True).gaussians, config, registry=registry_with(spec, "spy"),
                        out_dir=tmp_path / "run").run()  # fmt: skip
    keys = {k for context in seen for k in context}
    assert keys == set(SCENE_CONTEXT_KEYS), keys ^ set(SCENE_CONTEXT_KEYS)  # local and global steps both ran
    for context in seen:
        if "background_images" in context:
            b, h, w, _ = context["background_images"]
            assert context["background_depths"] == (b, h, w, 1)
    documented = {row[0] for row in table_rows("editing.md", "| key | what it holds |")}
    assert set(result.report) <= documented, set(result.report) - documented
    assert documented - set(result.report) <= {"error"}  # a failed run's; a finished run has every other one
