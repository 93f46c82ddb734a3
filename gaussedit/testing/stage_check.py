"""``check_stage``: the conformance check of a ``gaussedit.stages`` component (:class:`~gaussedit.protocols.Stage`).

It runs the stage inside a small mock edit (``[stages] order = ["initialize", "optimize", NAME]``) and checks:

* the protocol's methods exist; ``state()`` is a :class:`~gaussedit.protocols.StageState` with JSON-ready data and
  tensors; ``report()`` is JSON-ready and lands in ``report.json``'s ``stages`` section;
* the edited Gaussians stay finite and valid; the same seed gives the same bytes; the global RNG is untouched;
* **resume**: the run is stopped inside the stage (a Ctrl-C, sent when the stage asks ``should_stop()`` for the
  second time) and resumed from its checkpoint: the result must be the bytes of the straight run. A stage that asks
  ``should_stop()`` fewer than twice has nothing to interrupt and skips this check.
"""

from __future__ import annotations

import json
import os
import signal
import tempfile
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from gaussedit.protocols import StageState
from gaussedit.registry import ComponentSpec, Registry
from gaussedit.testing.checker import ConformanceReport, _build, _check_config, _resolve, registry_with
from gaussedit.testing.fixtures import demo_scene, tiny_edit_config, tiny_edit_mapping

EDIT_ITERATIONS = 2


class _Counting:
    """A stage wrapper that counts ``should_stop()`` calls and sends SIGINT at call ``stop_at`` (0: never)."""

    def __init__(self, stage: Any, stop_at: int, calls: list[int]) -> None:
        self._stage, self._stop_at, self._calls = stage, stop_at, calls

    def run(self, context: Any) -> None:
        outer = self

        class _Context:
            def __getattr__(self, name: str) -> Any:
                return getattr(context, name)

            def should_stop(self) -> bool:
                outer._calls[0] += 1
                if outer._calls[0] == outer._stop_at:
                    os.kill(os.getpid(), signal.SIGINT)  # the run's Ctrl-C guard turns it into should_stop()
                return context.should_stop()

        self._stage.run(_Context())

    def __getattr__(self, name: str) -> Any:
        return getattr(self._stage, name)


def _wrapped(spec: ComponentSpec, stop_at: int, calls: list[int]) -> ComponentSpec:
    return ComponentSpec(kind="stage", description=spec.description, config=spec.config,
                         build=lambda config, context: _Counting(spec.build(config, context), stop_at, calls))  # fmt: skip


def check_stage(
    spec_or_name: ComponentSpec | str,
    params: Mapping[str, Any] | None = None,
    *,
    registry: Registry | None = None,
    name: str | None = None,
) -> ConformanceReport:
    """Check a stage (see the module docstring). Arguments as :func:`gaussedit.testing.check_model`."""
    from gaussedit.edit import EditEngine, run_edit

    c, t = _resolve(None, "stage", spec_or_name, params, registry, name, "check_stage")
    config = _check_config(c, t)
    stage = _build(c, t, config)
    with c.check("stage-type"):
        missing = [m for m in ("run", "state", "restore", "report") if not callable(getattr(stage, m, None))]
        if missing:
            c.fail("stage-type", f"build returned a {type(stage).__name__} without {', '.join(missing)}(); "
                                 "implement gaussedit.protocols.Stage")  # fmt: skip
        state = stage.state()
        if not isinstance(state, StageState):
            c.fail("stage-type", f"state() returned a {type(state).__name__}; return gaussedit.protocols.StageState")

    def edit(stop_at: int, out_dir: Path | None, calls: list[int], resume: bool = False) -> Any:
        data, _ = tiny_edit_mapping("mock")
        data["renderer"] = {"name": "torch"}  # the core reference renderer: no JIT warm-up, fast at 32 px
        data.pop("refiner", None)
        data["stages"] = {"order": ["initialize", "optimize", t.name], "params": {t.name: dict(t.params)}}
        cfg = tiny_edit_config(mapping=data, iterations=EDIT_ITERATIONS)
        reg = registry_with(_wrapped(t.spec, stop_at, calls), t.name, t.registry)
        scene = demo_scene(small=True).gaussians
        if resume:
            return run_edit(scene, cfg, registry=reg, resume=out_dir)
        if out_dir is None:
            return EditEngine(scene, cfg, registry=reg).run()
        return run_edit(scene, cfg, registry=reg, out_dir=out_dir)

    calls = [0]
    with c.check("edit", f"a {EDIT_ITERATIONS}-iteration mock edit with the stage after the SDS loop"):
        with c.global_rng("edit-leaves-global-rng", "the edit with the stage"):
            first = edit(0, None, calls)
        for field, value in first.edited.tensors():
            if value.is_floating_point() and not bool(torch.isfinite(value).all()):
                c.fail("edit", f"the edited Gaussians' {field} are not finite after the stage")
        first.edited.validate()
        section = first.report.get("stages", {}).get(t.name)
        if section is None:
            c.fail("edit", "the run's report has no stages entry for the stage")
        try:
            json.dumps(section, allow_nan=False)
        except (TypeError, ValueError) as exc:
            c.fail("report", f"report() is not JSON-ready ({exc}); return numbers, strings, lists and dicts")
        c.passed("report")
    asked = calls[0]
    with c.check("build-deterministic", "a second run, with the stage built again, from the same seed"):
        if not edit(0, None, [0]).edited.equal(first.edited):
            c.fail("build-deterministic", "two runs from the same seed gave different Gaussians; draw only from "
                                          "context.generator(...)")  # fmt: skip
    if asked < 2 or threading.current_thread() is not threading.main_thread():  # Ctrl-C needs the main thread
        return c.report
    with tempfile.TemporaryDirectory(prefix="gaussedit-check-stage-") as folder, c.check("resume"):
        out = Path(folder) / "run"
        from gaussedit.edit import EditInterrupted

        try:
            edit(2, out, [0])
            c.fail("resume", "the run was not stopped by Ctrl-C inside the stage; return from run() when "
                             "context.should_stop() is true")  # fmt: skip
        except EditInterrupted:
            pass
        resumed = edit(0, out, [0], resume=True)
        if not resumed.edited.equal(first.edited):
            c.fail("resume", "stopped inside the stage and resumed, the run gave other Gaussians than straight "
                             "through; state() must hold everything run() needs to continue (restore() reads it)")  # fmt: skip
    return c.report
