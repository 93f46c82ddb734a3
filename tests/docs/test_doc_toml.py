"""Every ```toml block in docs/ and the README parses, and every pipeline-shaped one is a valid pipeline.

A pipeline-shaped block (its top-level keys are pipeline keys) is laid over the built-in ``mock`` as
``extends = "mock"`` would lay it, validated as a whole edit pipeline, and each component section it names
(and each ``compose`` term, and an ``sds`` section's ``model_params``) is validated against that component's config
dataclass when the component is installed here. Other blocks (pyproject fragments, jobs files, encoder pipelines)
are parsed only; the walkthrough's files are run by test_plugin_walkthrough.py.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import tomllib
from markdown_blocks import fenced_blocks

from gaussedit.config import load_pipeline_mapping
from gaussedit.config.pipeline import ComponentRef, merge_pipelines
from gaussedit.edit.config import EditPipelineConfig, edit_config_from_mapping
from gaussedit.registry import Registry

ROOT = Path(__file__).resolve().parents[2]
MARKDOWN = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCKS = [(doc, line, text) for doc in MARKDOWN for line, lang, _, text in fenced_blocks(doc) if lang == "toml"]
PIPELINE_KEYS = {f.name for f in dataclasses.fields(EditPipelineConfig)} | {"extends", "description"}
SECTION_KINDS = {"renderer": "renderer", "guidance": "guidance", "regularizer": "guidance",
                 "view_sampler": "view_sampler", "regularizer_views": "view_sampler", "refiner": "refiner"}  # fmt: skip
COMPOSE_TERM_KEYS = ("name", "weight", "weight_schedule", "key")


@pytest.fixture(scope="module")
def registry() -> Registry:
    return Registry()


def known(registry: Registry, kind: str, name: str) -> bool:
    return name in registry.names(kind)


def check_component(registry: Registry, kind: str, table, where: str) -> int:
    """Validate a component table and what nests in it; the number of tables validated."""
    ref = ComponentRef.from_table(table, where)
    if not known(registry, kind, ref.name):
        return 0
    checked = 1
    if kind == "guidance" and ref.name == "compose":
        for i, term in enumerate(ref.params.get("terms", [])):
            checked += check_component(registry, "guidance", {k: v for k, v in term.items()
                                                              if k not in COMPOSE_TERM_KEYS[1:]}, f"{where}.terms.{i}")  # fmt: skip
        return checked
    registry.validate(kind, ref.name, ref.params, where=where)
    model = ref.params.get("model")
    if isinstance(model, str) and known(registry, "model", model):
        registry.validate("model", model, ref.params.get("model_params", {}), where=f"{where}.model_params")
        checked += 1
    return checked


@pytest.mark.parametrize("doc, line, text", BLOCKS, ids=[f"{d.name}:{n}" for d, n, _ in BLOCKS])
def test_the_toml_blocks_parse_and_pipelines_validate(doc, line, text, registry) -> None:
    data = tomllib.loads(text)  # a syntax error fails here, naming the block
    if not set(data) <= PIPELINE_KEYS:
        return
    base = data.pop("extends", "mock")
    merged = merge_pipelines(load_pipeline_mapping(base)[0], data)
    merged.setdefault("roi", "box:-1,-1,0,1,1,2")
    edit_config_from_mapping(merged, f"{doc.name}:{line}")
    for section, kind in SECTION_KINDS.items():
        if section in data and data[section]:
            check_component(registry, kind, merged[section], f"{doc.name}:{line}: {section}")


def test_most_pipeline_blocks_have_their_components_checked(registry) -> None:
    """The check above is not vacuous: most pipeline blocks name components installed here."""
    checked = 0
    for doc, line, text in BLOCKS:
        data = tomllib.loads(text)
        if set(data) <= PIPELINE_KEYS:
            merged = merge_pipelines(load_pipeline_mapping("mock")[0], {k: v for k, v in data.items() if k != "extends"})
            checked += sum(check_component(registry, kind, merged[s], s) for s, kind in SECTION_KINDS.items()
                           if s in data and data[s])  # fmt: skip
    assert checked >= 8, checked
