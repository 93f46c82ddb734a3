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

from gaussedit.contracts import ContractViolation
from gaussedit.edit.outputs import run_report
from gaussedit.edit.report import write_json
from gaussedit.errors import GaussEditError
from gaussedit.registry.failures import PluginFailure, error_line
from gaussedit.run import checkpoint as ckpt
from gaussedit.run import folder as run_folder
from gaussedit.run.folder import REPORT_FILE

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext

logger = logging.getLogger(__name__)

def stop_run(ctx: EditContext, exc: Exception, *, created_out_dir: bool) -> BaseException:
    """Apply the failure policy to ``exc`` raised by the engine's run of ``ctx``; returns the exception to raise."""
    checkpoint = _checkpoint_at_failure(ctx)
    during = exc.during if isinstance(exc, PluginFailure) else "run"
    if isinstance(exc, ContractViolation) and exc.component is not None:
        plugin, during = ctx.registry.info(*exc.component), "output"
    else:
        plugin = exc.plugin if isinstance(exc, PluginFailure) else ctx.registry.blame(exc)
    original = exc.error if isinstance(exc, PluginFailure) else exc
    _write_failed_report(ctx, original, plugin, created_out_dir=created_out_dir)
    where = f"; the run stopped after {ctx.step} iterations, {_resume_hint(ctx, checkpoint)}"
    if isinstance(exc, GaussEditError) or plugin is None:
        kind = "user error" if isinstance(exc, GaussEditError) else "error"
        logger.error("%s %s%s", kind, error_line(original), where)
        return exc
    return PluginFailure.raised(plugin, original, during, where)


def _resume_hint(ctx: EditContext, checkpoint: Path | None) -> str:
    if ctx.out_dir is None:
        return "in memory (no checkpoint)"
    if checkpoint is None:
        return "no checkpoint was written"
    return f"checkpoint {checkpoint} (resume with gaussedit edit --resume {ctx.out_dir})"


def _checkpoint_at_failure(ctx: EditContext) -> Path | None:
    """The checkpoint the run resumes from: a new one of the current state when that is safe, else the newest."""
    if ctx.out_dir is None:
        return None
    found = run_folder.list_checkpoints(ctx.out_dir) if ctx.out_dir.is_dir() else []
    newest = found[-1] if found else None
    consistent = (not ctx.mutating and ctx.refine_stage is None and ctx.active_stage is None
                  and ctx.step > 0)  # a plugin stage's own checkpoints stand
    if consistent and (newest is None or newest.name != run_folder.checkpoint_name(ctx.step)):
        try:  # no hooks: a hook may be what failed
            return ckpt.save_checkpoint(ctx.out_dir, ctx.checkpoint_data(),
                                        keep=ctx.config.edit.keep_checkpoints)  # fmt: skip
        except Exception:  # keep the original error; the newest periodic checkpoint still resumes
            logger.debug("could not write a checkpoint after the failure", exc_info=True)
    return newest


def _write_failed_report(ctx: EditContext, exc: BaseException, plugin: Any, *, created_out_dir: bool) -> None:
    out = ctx.out_dir
    if out is None or not out.is_dir():
        return
    if not _has_files(out):
        if created_out_dir:
            shutil.rmtree(out, ignore_errors=True)
            logger.debug("removed the empty output folder %s", out)
        return
    try:
        report = run_report(ctx, {})
    except Exception:  # the state may be partial: a minimal report still records the failure
        logger.debug("full report unavailable after the failure", exc_info=True)
        report = {"pipeline": ctx.pipeline_label, "seed": ctx.config.seed}
    report["status"] = "failed"
    report["outputs"] = {}
    report["error"] = {
        "type": type(exc).__name__,
        "message": " ".join(str(exc).split()),
        "step": ctx.step,
        "plugin": plugin.as_dict() if plugin is not None else None,
    }
    try:
        write_json(out / REPORT_FILE, report)
    except Exception:
        logger.debug("could not write the failed report", exc_info=True)


def _has_files(folder: Path) -> bool:
    return any(p.is_file() for p in folder.rglob("*"))
