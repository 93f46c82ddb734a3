"""The torch twin on ONNX's own reference cases (issue 28): every single-node case of every op the registry
claims passes, or is refused with a reason, at every claimed opset; docs/models.md holds the generated table."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from gaussedit_onnx.node_tests import markdown_table, run_node_tests

pytestmark = pytest.mark.slow  # ~20 s: every reference case of ~110 ops

DOCS = Path(__file__).resolve().parents[2] / "docs" / "models.md"
BEGIN, END = "<!-- node-tests:begin -->", "<!-- node-tests:end -->"


@pytest.fixture(scope="module")
def results():
    return run_node_tests()


def test_no_claimed_op_fails_a_reference_case(results) -> None:
    failed = [f"{r.op} {r.case} (opset {r.opset}): {r.reason}" for r in results if r.status == "failed"]
    assert failed == []
    counts = Counter(r.status for r in results)
    assert counts["passed"] > 600


def test_defaults_the_graphs_leave_out_are_covered(results) -> None:
    passed = {r.case for r in results if r.status == "passed"}
    # Softmax without an axis (default -1 since opset 13), Gemm without alpha/beta, Concat/Split/Gather defaults
    for case in ("test_softmax_default_axis", "test_gemm_default_no_bias", "test_gather_0", "test_split_equal_parts_default_axis_opset18"):
        assert case in passed, case


def test_docs_hold_the_generated_table(results) -> None:
    text = DOCS.read_text(encoding="utf-8")
    assert BEGIN in text and END in text, "docs/models.md lacks the node-test table markers"
    table = text.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert table == markdown_table(results), "regenerate it: python -m gaussedit_onnx.node_tests --markdown"
