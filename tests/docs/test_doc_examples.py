"""Every ```python block in docs/ and the README runs here, so the docs cannot drift from the code.

A file's blocks run in order in one namespace (a later block may use an earlier one's names), in a temporary
folder holding ``scene.ply`` (the small demo scene). Fences say what a block is:

* ```python: run;
* ```python notest: an illustration that needs the reader's own files or plugins (a capture folder, an installed
  model); not run;
* ```python file=PATH: a file of docs/plugins.md's walkthrough, written and run by
  ``tests/docs/test_plugin_walkthrough.py`` instead;
* ```python pytest: run, then each ``test_*`` function it defines is called with the gaussedit pytest plugin's
  fixtures, as a plugin author's suite would; ``gaussedit_registry`` there also holds the example plugin's
  ``example-brightness`` guidance under the name the block uses, ``my-guidance``.
"""

from __future__ import annotations

import inspect
import sys
import types
from pathlib import Path

import pytest
from markdown_blocks import fenced_blocks

ROOT = Path(__file__).resolve().parents[2]


def python_blocks(path: Path) -> list[tuple[int, set[str], str]]:
    """``(first line, fence words, code)`` of each ```python block of a Markdown file."""
    return [(line, set(words), text) for line, lang, words, text in fenced_blocks(path) if lang == "python"]


MARKDOWN = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
def runs_here(words: set[str]) -> bool:
    return "notest" not in words and not any(w.startswith("file=") for w in words)


DOCS = [p for p in MARKDOWN if any(runs_here(words) for _, words, _ in python_blocks(p))]


def test_every_fence_word_is_known() -> None:
    for doc in MARKDOWN:
        for line, words, _ in python_blocks(doc):
            known = {w for w in words if w in ("notest", "pytest") or w.startswith("file=")}
            assert words == known, f"{doc.name}:{line}: unknown fence words {sorted(words - known)}"


@pytest.mark.parametrize("doc", DOCS, ids=[p.name for p in DOCS])
def test_the_python_blocks_run(doc: Path, tmp_path, monkeypatch, request) -> None:
    from gaussedit.io import save_scene
    from gaussedit.testing import demo_scene

    monkeypatch.chdir(tmp_path)
    save_scene(demo_scene(small=True).gaussians, tmp_path / "scene.ply")
    module = types.ModuleType(f"docs_{doc.stem.replace('-', '_')}")  # a real module: dataclasses look theirs up
    monkeypatch.setitem(sys.modules, module.__name__, module)
    namespace = module.__dict__
    for line, words, code in python_blocks(doc):
        if not runs_here(words):
            continue
        exec(compile(code, f"{doc.relative_to(ROOT)}:{line}", "exec"), namespace)  # noqa: S102 - our own docs
        if "pytest" in words:
            for name, test in [(n, f) for n, f in namespace.items() if n.startswith("test_") and callable(f)]:
                if test.__code__.co_filename.endswith(f":{line}"):
                    test(**{arg: fixture(arg, request, monkeypatch) for arg in inspect.signature(test).parameters})


def fixture(name: str, request, monkeypatch):
    if name != "gaussedit_registry":
        return request.getfixturevalue(name)
    monkeypatch.syspath_prepend(str(ROOT / "examples" / "gaussedit-example-plugin" / "src"))
    from gaussedit_example_plugin.guidance import SPEC

    from gaussedit.testing import registry_with

    return registry_with(SPEC, "my-guidance")
