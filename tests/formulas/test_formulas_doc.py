"""docs/formulas.md names, for every formula, the closed-form tests that pin it: each must exist."""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
REFERENCE = re.compile(r"`(tests/[\w/]+\.py)::(\w+)`")


def _test_functions(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    return {node.name for node in ast.walk(tree) if isinstance(node, ast.FunctionDef) and node.name.startswith("test")}


def test_every_formula_names_tests_that_exist() -> None:
    text = (ROOT / "docs" / "formulas.md").read_text(encoding="utf-8")
    rows = [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("| Formula")]
    assert len(rows) >= 15
    missing = []
    for row in rows:
        references = REFERENCE.findall(row.split("|")[3])
        assert references, f"a formula without a test: {row[:80]}"
        for path, name in references:
            if not (ROOT / path).is_file() or name not in _test_functions(ROOT / path):
                missing.append(f"{path}::{name}")
    assert not missing, f"docs/formulas.md names tests that do not exist: {missing}"
