"""What happens when something raises during an edit (after set-up): the failure policy of docs/hooks.md.

* The run stops. When the loop state is consistent (not half-way through an Adam step, not refining) and newer
  than the last checkpoint, a checkpoint of it is written (without calling hooks), so the run resumes.
* When the output folder holds anything (checkpoints, the demo's input.ply, ...), ``report.json`` is written
  with ``"status": "failed"`` and an ``"error"`` table; otherwise an output folder this run created is removed,
  so no empty folder is left behind.
* The exception is attributed: a :class:`~gaussedit.registry.failures.PluginFailure` (one line naming the kind,
  the entry-point name and the distribution; CLI exit code 1) when a plugin's code is in the traceback
  (:meth:`Registry.blame <gaussedit.registry.Registry.blame>`); a user error (:class:`GaussEditError`, exit 2)
  and a gaussedit bug (no plugin in the traceback; traceback kept) are re-raised unchanged after logging
  where the run stopped.
"""

from __future__ import annotations

import logging
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any

from gaussedit.edit.report import write_json
from gaussedit.errors import GaussEditError
from gaussedit.registry.failures import PluginFailure, error_line
from gaussedit.run import checkpoint as ckpt
from gaussedit.run import folder as run_folder
from gaussedit.run.folder import REPORT_FILE

if TYPE_CHECKING:
    from gaussedit.edit.engine import EditEngine

logger = logging.getLogger(__name__)

def stop_run(engine: EditEngine, exc: Exception, *, created_out_dir: bool) -> BaseException:
    """Apply the failure policy to ``exc`` raised by ``engine.run()``; returns the exception to raise."""
    checkpoint = _checkpoint_at_failure(engine)
    plugin = exc.plugin if isinstance(exc, PluginFailure) else engine.registry.blame(exc)
    original = exc.error if isinstance(exc, PluginFailure) else exc
    _write_failed_report(engine, original, plugin, created_out_dir=created_out_dir)
    where = f"; the run stopped after {engine.step} iterations, {_resume_hint(engine, checkpoint)}"
    if isinstance(exc, GaussEditError) or plugin is None:
        kind = "user error" if isinstance(exc, GaussEditError) else "error"
        logger.error("%s %s%s", kind, error_line(original), where)
        return exc
    return PluginFailure.raised(plugin, original, "run", where)


def _resume_hint(engine: EditEngine, checkpoint: Path | None) -> str:
    if engine.out_dir is None:
        return "in memory (no checkpoint)"
    if checkpoint is None:
        return "no checkpoint was written"
    return f"checkpoint {checkpoint} (resume with gaussedit edit --resume {engine.out_dir})"


def _checkpoint_at_failure(engine: EditEngine) -> Path | None:
    """The checkpoint the run resumes from: a new one of the current state when that is safe, else the newest."""
    if engine.out_dir is None:
        return None
    found = run_folder.list_checkpoints(engine.out_dir) if engine.out_dir.is_dir() else []
    newest = found[-1] if found else None
    consistent = (not engine._mutating and engine.refine_stage is None and engine.active_stage is None
                  and engine.step > 0)  # a plugin stage's own checkpoints stand
    if consistent and (newest is None or newest.name != run_folder.checkpoint_name(engine.step)):
        try:  # no hooks: a hook may be what failed
            return ckpt.save_checkpoint(engine.out_dir, engine.checkpoint_data(),
                                        keep=engine.config.edit.keep_checkpoints)  # fmt: skip
        except Exception:  # keep the original error; the newest periodic checkpoint still resumes
            logger.debug("could not write a checkpoint after the failure", exc_info=True)
    return newest


def _write_failed_report(engine: EditEngine, exc: BaseException, plugin: Any, *, created_out_dir: bool) -> None:
    out = engine.out_dir
    if out is None or not out.is_dir():
        return
    if not _has_files(out):
        if created_out_dir:
            shutil.rmtree(out, ignore_errors=True)
            logger.debug("removed the empty output folder %s", out)
        return
    try:
        report = engine._report({})
    except Exception:  # the state may be partial: a minimal report still records the failure
        logger.debug("full report unavailable after the failure", exc_info=True)
        report = {"pipeline": engine.pipeline_label, "seed": engine.config.seed}
    report["status"] = "failed"
    report["outputs"] = {}
    report["error"] = {
        "type": type(exc).__name__,
        "message": " ".join(str(exc).split()),
        "step": engine.step,
        "plugin": plugin.as_dict() if plugin is not None else None,
    }
    try:
        write_json(out / REPORT_FILE, report)
    except Exception:
        logger.debug("could not write the failed report", exc_info=True)


def _has_files(folder: Path) -> bool:
    return any(p.is_file() for p in folder.rglob("*"))
