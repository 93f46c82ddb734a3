"""The key of a learned concept in the cache (issue 28): the reference images' bytes, the model, the category and
every learning setting make it; where the images lie does not."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from types import SimpleNamespace

import pytest

from gaussedit.concepts.cache import concept_cache_key
from gaussedit.concepts.learn import LearnConfig


@pytest.fixture()
def images(tmp_path: Path) -> list[Path]:
    paths = [tmp_path / "a.png", tmp_path / "b.png"]
    paths[0].write_bytes(b"first image")
    paths[1].write_bytes(b"second image")
    return paths


MODEL = SimpleNamespace(fingerprint="model-sha", name="mock")


def key(images, model=MODEL, category="horse", config=LearnConfig()) -> str:
    return concept_cache_key(images, model, category, config)


@pytest.mark.parametrize("field", [f.name for f in dataclasses.fields(LearnConfig)])
def test_every_learning_setting_is_part_of_the_key(images, field: str) -> None:
    value = getattr(LearnConfig(), field)
    changed = {
        bool: lambda v: not v, int: lambda v: v + 1, float: lambda v: v * 2 + 1e-3, str: lambda v: v + "x",
        tuple: lambda v: (v[0] / 2, v[1]),
    }[type(value)](value)  # fmt: skip
    assert key(images, config=dataclasses.replace(LearnConfig(), **{field: changed})) != key(images)


def test_images_model_and_category_are_part_of_the_key(images, tmp_path: Path) -> None:
    before = key(images)
    assert len(before) == 24 and before == key(images)
    assert key(images, category="cow") != before
    assert key(images, model=SimpleNamespace(fingerprint="another-model", name="mock")) != before
    assert key(images[::-1]) != before  # the order of the images is part of the bytes learned from
    images[1].write_bytes(b"second image, edited")
    assert key(images) != before


def test_where_the_images_lie_is_not(images, tmp_path: Path) -> None:
    elsewhere = tmp_path / "copy"
    elsewhere.mkdir()
    copies = []
    for path in images:
        copies.append(elsewhere / path.name)
        copies[-1].write_bytes(path.read_bytes())
    assert key(copies) == key(images)
