"""The torch twin against ONNX's own node tests: every reference case of every op the registry claims.

The ``onnx`` package ships, for each operator, reference cases (a one-node model, inputs and the outputs ONNX's
numpy reference computed: ``onnx.backend.test.case.node.collect_testcases(op_type)``). :func:`run_node_tests`
evaluates the twin (:class:`~gaussedit_onnx.twin.OnnxTwin`, its default float32 compute dtype) on each case of
each op in :data:`gaussedit_onnx.ops.OPS` and compares every output with the expected one (the case's own
``rtol``/``atol``, float16 cases within 1e-2 relative: the twin computes them in float32; integers and booleans
exactly; NaNs at the same places). A case ends as

* ``passed``;
* ``refused``: the twin refuses the node at construction with a one-line reason (an attribute form, input type
  or opset it does not implement; :class:`~gaussedit_onnx.twin.TwinUnsupportedError`), which is what a user's
  graph with that node gets too: honest, not wrong;
* ``skipped``: outside what the registry claims, with the reason (an opset older than
  :data:`~gaussedit_onnx.twin.MIN_OPSET`, an element type torch has no dtype for, a training-mode or
  sequence/optional case);

Cases at opsets newer than :data:`~gaussedit_onnx.twin.MAX_TESTED_OPSET` (onnx writes each op's cases at its
newest version) are run too: they are what tells whether the claim can be raised.
* ``failed``: a wrong value or an exception at a claimed opset: a bug to fix, or a form to stop claiming;
* ``newer``: not passed at an opset beyond the claim.

``python -m gaussedit_onnx.node_tests [--markdown]`` prints the table docs/models.md holds;
``tests/onnx/test_node_conformance.py`` runs it and allows no ``failed``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections import Counter, defaultdict
from dataclasses import dataclass
from typing import Iterable

import numpy as np

logger = logging.getLogger(__name__)

UNSUPPORTED_TYPES = {"tensor(string)", "tensor(bfloat16)", "tensor(float8e4m3fn)", "tensor(float8e4m3fnuz)",
                     "tensor(float8e5m2)", "tensor(float8e5m2fnuz)", "tensor(uint4)", "tensor(int4)",
                     "tensor(complex64)", "tensor(complex128)", "tensor(float4e2m1)", "tensor(uint16)",
                     "tensor(uint32)", "tensor(uint64)"}  # fmt: skip
"""Element types outside the twin's claim (no torch dtype, or none the converters handle)."""

FLOAT16_RTOL = 1e-2


@dataclass(frozen=True)
class CaseResult:
    """One reference case: ``op``, ``case`` (its name), ``opset``, ``status`` and, unless passed, ``reason``."""

    op: str
    case: str
    opset: int
    status: str
    reason: str = ""


def _opset(model) -> int:
    return next((int(o.version) for o in model.opset_import if o.domain in ("", "ai.onnx")), 0)


def _types(model) -> set[str]:
    import onnx

    names = set()
    for value in [*model.graph.input, *model.graph.output]:
        if value.type.HasField("tensor_type"):
            names.add(onnx.helper.tensor_dtype_to_string(value.type.tensor_type.elem_type).replace("TensorProto.", ""))
        else:
            names.add("non-tensor")
    return {f"tensor({n.lower()})" if n != "non-tensor" else n for n in names}


def _compare(actual, expected: np.ndarray, rtol: float, atol: float) -> str | None:
    """None when equal within the tolerances, else what differs."""
    got = actual.detach().cpu().numpy() if hasattr(actual, "detach") else np.asarray(actual)
    if got.shape != expected.shape:
        return f"shape {got.shape} != {expected.shape}"
    if expected.dtype.kind in "biu" or expected.dtype == np.bool_:
        return None if np.array_equal(got.astype(expected.dtype), expected) else "integer values differ"
    if expected.dtype == np.float16:
        rtol = max(rtol, FLOAT16_RTOL)
        atol = max(atol, 1e-3)
    g, e = got.astype(np.float64), expected.astype(np.float64)
    same_nan = np.isnan(g) == np.isnan(e)
    if not same_nan.all():
        return "NaNs at other places"
    mask = ~np.isnan(e)
    if not np.allclose(g[mask], e[mask], rtol=rtol, atol=atol, equal_nan=False):
        worst = float(np.max(np.abs(g[mask] - e[mask]))) if mask.any() else 0.0
        return f"max abs difference {worst:.3g} (rtol {rtol:g}, atol {atol:g})"
    return None


def run_case(op: str, case) -> CaseResult:
    """Evaluate one reference case with the twin (a case beyond the claimed opsets that does not pass is
    ``newer``, not ``failed``)."""
    from gaussedit_onnx.twin import MAX_TESTED_OPSET

    result = _run_case(op, case)
    if result.status in ("failed", "refused") and result.opset > MAX_TESTED_OPSET:
        return CaseResult(result.op, result.case, result.opset, "newer", result.reason)
    return result


def _run_case(op: str, case) -> CaseResult:
    from gaussedit_onnx.twin import MIN_OPSET, OnnxTwin, TwinUnsupportedError

    opset = _opset(case.model)
    if opset < MIN_OPSET:
        return CaseResult(op, case.name, opset, "skipped", f"opset {opset} older than {MIN_OPSET}")
    odd = sorted(_types(case.model) & (UNSUPPORTED_TYPES | {"non-tensor"}))
    if odd:
        return CaseResult(op, case.name, opset, "skipped", f"type {odd[0]}")
    if "training" in case.name:
        return CaseResult(op, case.name, opset, "skipped", "training mode")
    try:
        twin = OnnxTwin(case.model, name=case.name)
    except TwinUnsupportedError as exc:
        reason = str(exc).split("(", 1)[-1].split(")", 1)[0] if "(" in str(exc) else str(exc)
        return CaseResult(op, case.name, opset, "refused", reason[:120])
    except Exception as exc:
        return CaseResult(op, case.name, opset, "failed", f"construction: {type(exc).__name__}: {exc}"[:160])
    names = [v.name for v in case.model.graph.input]
    outputs = [v.name for v in case.model.graph.output]
    for inputs, expected in case.data_sets:
        feeds = {n: np.asarray(v) for n, v in zip(names, inputs) if n in twin.input_names}
        try:
            got = twin.run(feeds)
        except TwinUnsupportedError as exc:
            return CaseResult(op, case.name, opset, "refused", str(exc)[:120])
        except Exception as exc:
            return CaseResult(op, case.name, opset, "failed", f"{type(exc).__name__}: {str(exc).splitlines()[0]}"[:160])
        for name, value in zip(outputs, expected):
            if name not in got:
                return CaseResult(op, case.name, opset, "failed", f"output {name} missing")
            problem = _compare(got[name], np.asarray(value), float(case.rtol), float(case.atol))
            if problem:
                return CaseResult(op, case.name, opset, "failed", f"{name}: {problem}")
    return CaseResult(op, case.name, opset, "passed")


def run_node_tests(ops: Iterable[str] | None = None) -> list[CaseResult]:
    """Every single-node reference case of every claimed op (all of :data:`~gaussedit_onnx.ops.OPS` by
    default). (The cases of function bodies expanded into many nodes test ONNX's decompositions, not one op.)"""
    import warnings

    from onnx.backend.test.case.node import collect_testcases

    from gaussedit_onnx.ops import OPS

    wanted = set(ops if ops is not None else OPS)
    results = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cases = collect_testcases()  # onnx collects once per process: take them all, then pick
        for case in sorted(cases, key=lambda c: c.name):
            nodes = list(case.model.graph.node)
            if len(nodes) != 1 or nodes[0].domain not in ("", "ai.onnx") or nodes[0].op_type not in wanted:
                continue
            results.append(run_case(nodes[0].op_type, case))
    return results


def markdown_table(results: list[CaseResult]) -> str:
    """The per-op table of docs/models.md: opsets seen, cases passed / refused / skipped / failed, reasons."""
    by_op: dict[str, list[CaseResult]] = defaultdict(list)
    for r in results:
        by_op[r.op].append(r)
    lines = ["| op | opsets passed | passed | refused | skipped | newer opset, not passed | failed | why not passed |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for op, rows in sorted(by_op.items()):
        counts = Counter(r.status for r in rows)
        opsets = sorted({r.opset for r in rows if r.status == "passed"})
        span = f"{opsets[0]}-{opsets[-1]}" if len(opsets) > 1 else (str(opsets[0]) if opsets else "-")
        reasons = sorted({r.reason for r in rows if r.status != "passed"})
        why = "; ".join(reasons[:3]) + (f"; +{len(reasons) - 3} more" if len(reasons) > 3 else "")
        lines.append(f"| {op} | {span} | {counts['passed']} | {counts['refused']} | {counts['skipped']} | "
                     f"{counts['newer']} | {counts['failed']} | {why.replace('|', '/')} |")  # fmt: skip
    if not by_op:
        lines.append("| (no cases) | | | | | | | |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m gaussedit_onnx.node_tests", description=__doc__.split("\n\n")[0])
    parser.add_argument("--markdown", action="store_true", help="print the docs/models.md table")
    parser.add_argument("ops", nargs="*", help="only these op types")
    args = parser.parse_args(argv)
    results = run_node_tests(args.ops or None)
    if args.markdown:
        print(markdown_table(results))
    else:
        for r in results:
            if r.status != "passed":
                print(f"{r.status:8} {r.op:24} {r.case:60} opset {r.opset}: {r.reason}")
    counts = Counter(r.status for r in results)
    print(f"{counts['passed']} passed, {counts['failed']} failed, {counts['refused']} refused, {counts['skipped']} "
          f"skipped, {counts['newer']} newer", file=sys.stderr)  # fmt: skip
    return 1 if counts["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
