"""What a batch reports: ``batch.json`` (rewritten atomically after every job, so a crash keeps it), the final
table on stdout, and ``contact_sheet.png`` (each finished job's ``after.png`` with its name).

``batch.json`` (format ``gaussedit_batch: 1``): ``jobs_file``, ``out``, ``backend``, ``retries``, ``status``
("running", "finished", "failed", "interrupted"), ``started``/``updated`` (ISO times), ``wall_s``, ``counts`` per
status, ``jobs_per_hour``, and ``jobs``: one entry per job in file order with ``index``, ``name``, ``sweep``,
``run_dir`` (relative to the batch folder), ``fingerprint``, ``status`` ("pending", "running", "finished",
"failed", "interrupted"), ``reused`` (finished by an earlier run of the batch: not run again), ``attempts`` (worker
processes started for it by this run), ``seconds`` (wall time in this run, from its first start), ``run_seconds``
(the run report's set-up + loop + outputs + evaluation time of its last part), ``iterations``, ``resumed_from``,
``iterations_per_second``, ``evaluation`` (``clip_directional_x100``, ``dino``, ``janus_views`` where the
pipeline computes them) and ``error`` (one line).
"""

from __future__ import annotations

import io
import logging
import sys
import time
from pathlib import Path
from typing import Any

from gaussedit.batch.runner import JOBS_DIR, count_attempts, outcome_from_report, write_json_atomic

logger = logging.getLogger(__name__)

SUMMARY_FILE = "batch.json"
CONTACT_SHEET = "contact_sheet.png"
SUMMARY_FORMAT = 1
TILE_WIDTH = 256
SHEET_COLUMNS = 4
_STATUSES = ("pending", "running", "finished", "failed", "interrupted")


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


class BatchSummary:
    """The batch's state, updated by the backends' events (``started``, ``retrying``, ``finished``).

    Args:
        out_dir: the batch folder.
        jobs_file: the jobs file.
        checked: the validated jobs (:class:`gaussedit.batch.jobs.CheckedJob`), in order.
        states: the run folders' states before the run (:class:`gaussedit.batch.runner.FolderState` by name).
        backend: the backend's description (``batch.json``'s ``backend``).
        progress: show a progress bar on stderr when it is a terminal.
    """

    def __init__(self, out_dir: Path, jobs_file: Path, checked: list[Any], states: dict[str, Any],
                 backend: dict[str, Any], *, progress: bool = False) -> None:  # fmt: skip
        self.out_dir = Path(out_dir)
        self.jobs_file = Path(jobs_file)
        self.backend = backend
        self.t0 = time.perf_counter()
        self.started_at = _now()
        self.status = "running"
        self.total = len(checked)
        self.entries: dict[str, dict[str, Any]] = {}
        self._first_start: dict[str, float] = {}
        self._attempts_before: dict[str, int] = {}
        for item in checked:
            job = item.job
            entry: dict[str, Any] = {
                "index": job.index, "name": job.name, "sweep": job.sweep, "run_dir": f"{JOBS_DIR}/{job.name}",
                "fingerprint": item.fingerprint, "status": "pending", "reused": False, "attempts": 0,
                "seconds": None, "run_seconds": None, "iterations": job.iterations, "resumed_from": None,
                "iterations_per_second": None, "evaluation": {}, "error": None,
            }  # fmt: skip
            state = states.get(job.name)
            if state is not None and state.state == "finished":
                entry.update(_pick(outcome_from_report(state.report)), reused=True)
            self.entries[job.name] = entry
            self._attempts_before[job.name] = count_attempts(self.out_dir / JOBS_DIR / job.name)
        self._progress = _Progress(self.total, enabled=progress)
        self._progress.advance(sum(e["status"] == "finished" for e in self.entries.values()))

    # ------------------------------------------------------------------ events
    def started(self, name: str, attempt: int, *, submitted: bool = False) -> None:
        """A worker started the job (local), or its task was submitted (Ray: ``submitted``)."""
        entry = self.entries[name]
        entry["status"] = "running"
        self._first_start.setdefault(name, time.perf_counter())
        if attempt == 1:
            logger.info("job %d/%d %r: %s", entry["index"], self.total, name, "submitted" if submitted else "started")
        self.write()

    def retrying(self, name: str, attempt: int, why: str) -> None:
        entry = self.entries[name]
        logger.warning("job %d/%d %r: %s; running it again from its newest checkpoint (retry %d)",
                       entry["index"], self.total, name, why, attempt)  # fmt: skip

    def finished(self, name: str, outcome: dict[str, Any]) -> None:
        entry = self.entries[name]
        entry.update(_pick(outcome))
        total = outcome.get("attempts_total")
        if isinstance(total, int):
            entry["attempts"] = max(0, total - self._attempts_before[name])
        if self.backend.get("kind") == "local" and name in self._first_start:
            entry["seconds"] = round(time.perf_counter() - self._first_start[name], 3)
        elif isinstance(outcome.get("seconds"), (int, float)):
            entry["seconds"] = outcome["seconds"]  # Ray: the task's own time (its last attempt), not its queueing
        status = entry["status"]
        where = f"job {entry['index']}/{self.total} {name!r}"
        if status == "finished":
            speed = entry.get("iterations_per_second")
            retried = f", {entry['attempts']} worker starts" if entry["attempts"] > 1 else ""
            logger.info("%s: finished in %.1f s%s%s", where, entry["seconds"] or 0.0,
                        f" ({speed:.1f} it/s)" if speed else "", retried)  # fmt: skip
            self._progress.advance(1)
        elif status == "failed":
            logger.error("%s: failed: %s", where, entry.get("error"))
            self._progress.advance(1)
        elif status == "interrupted":
            logger.warning("%s: interrupted; run the same command again to continue it", where)
        self.write()

    # ------------------------------------------------------------------ outputs
    def counts(self) -> dict[str, int]:
        counts = dict.fromkeys(_STATUSES, 0)
        for entry in self.entries.values():
            counts[entry["status"]] = counts.get(entry["status"], 0) + 1
        return counts

    def as_dict(self) -> dict[str, Any]:
        wall = time.perf_counter() - self.t0
        ran = [e for e in self.entries.values() if e["status"] == "finished" and not e["reused"]]
        return {
            "gaussedit_batch": SUMMARY_FORMAT,
            "jobs_file": str(self.jobs_file.resolve()),
            "out": str(self.out_dir.resolve()),
            "backend": self.backend,
            "status": self.status,
            "started": self.started_at,
            "updated": _now(),
            "wall_s": round(wall, 3),
            "counts": self.counts(),
            "jobs_per_hour": round(3600 * len(ran) / wall, 3) if ran and wall > 0 else None,
            "jobs": list(self.entries.values()),
        }

    def write(self) -> None:
        write_json_atomic(self.out_dir / SUMMARY_FILE, self.as_dict())

    def close(self, interrupted: bool) -> str:
        """Set the final status, write ``batch.json`` and the contact sheet; return the status."""
        self._progress.close()
        counts = self.counts()
        if interrupted or counts["interrupted"] or counts["pending"] or counts["running"]:
            self.status = "interrupted"
            for entry in self.entries.values():
                if entry["status"] == "running":
                    entry["status"] = "interrupted"
        elif counts["failed"]:
            self.status = "failed"
        else:
            self.status = "finished"
        self.write()
        sheet = write_contact_sheet(self.out_dir, [e for e in self.entries.values() if e["status"] == "finished"])
        if sheet is not None:
            logger.info("contact sheet: %s", sheet)
        return self.status

    def print_table(self, file: Any = None) -> None:
        """The final table (job, status, time, it/s, attempts, evaluation figures, error) on stdout."""
        from rich.console import Console
        from rich.table import Table

        stream = file or sys.stdout
        console = Console(file=stream, width=None if stream.isatty() else 160, soft_wrap=False)
        entries = list(self.entries.values())
        figures = [k for k in ("clip_directional_x100", "dino", "janus_views")
                   if any((e.get("evaluation") or {}).get(k) is not None for e in entries)]  # fmt: skip
        titles = {"clip_directional_x100": "CLIP dir x100", "dino": "DINO", "janus_views": "Janus views"}
        with_errors = any(e.get("error") for e in entries)
        counts = self.counts()
        summary = ", ".join(f"{n} {s}" for s, n in counts.items() if n)
        table = Table(title=f"gaussedit batch: {summary}", title_justify="left")
        for title, justify in (("#", "right"), ("job", "left"), ("status", "left"), ("time s", "right"),
                               ("it/s", "right"), ("attempts", "right")):  # fmt: skip
            table.add_column(title, justify=justify)  # type: ignore[arg-type]
        for key in figures:
            table.add_column(titles[key], justify="right")
        if with_errors:
            table.add_column("error", overflow="fold")
        for e in entries:
            status = e["status"] + (" (earlier)" if e["reused"] else "")
            seconds = e.get("run_seconds") if e["reused"] else e.get("seconds")
            row = [str(e["index"]), e["name"], status, _num(seconds, 1), _num(e.get("iterations_per_second"), 1),
                   str(e.get("attempts") or 0)]  # fmt: skip
            row += [_num((e.get("evaluation") or {}).get(k), 3) for k in figures]
            if with_errors:
                row.append(e.get("error") or "")
            table.add_row(*row)
        console.print(table)


_PICKED = ("status", "error", "seconds", "run_seconds", "iterations", "resumed_from", "iterations_per_second",
           "evaluation")  # fmt: skip


def _pick(outcome: dict[str, Any]) -> dict[str, Any]:
    return {k: outcome[k] for k in _PICKED if k in outcome and k != "seconds"}


def _num(value: Any, digits: int) -> str:
    if value is None:
        return "-"
    return f"{value:.{digits}f}" if isinstance(value, (int, float)) else str(value)


class _Progress:
    """A rich progress bar of finished jobs on stderr (only on a terminal)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self._bar = None
        if enabled and sys.stderr.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

            self._bar = Progress(TextColumn("batch"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                 console=Console(stderr=True), transient=True)  # fmt: skip
            self._task = self._bar.add_task("jobs", total=total)
            self._bar.start()

    def advance(self, n: int) -> None:
        if self._bar is not None and n:
            self._bar.advance(self._task, n)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None


def write_contact_sheet(out_dir: Path, entries: list[dict[str, Any]]) -> Path | None:
    """``contact_sheet.png``: each finished job's ``after.png`` scaled to :data:`TILE_WIDTH` pixels wide, with its
    number and name below, :data:`SHEET_COLUMNS` a row, in job order. None when no job has an ``after.png``."""
    from PIL import Image, ImageDraw, ImageFont

    from gaussedit.io.atomic import atomic_write

    tiles = []
    for entry in entries:
        path = Path(out_dir) / entry["run_dir"] / "after.png"
        if not path.is_file():
            continue
        try:
            with Image.open(path) as image:
                image = image.convert("RGB")
                height = max(1, round(image.height * TILE_WIDTH / image.width))
                tiles.append((f"{entry['index']} {entry['name']}", image.resize((TILE_WIDTH, height),
                                                                              Image.Resampling.LANCZOS)))
        except OSError as exc:
            logger.warning("contact sheet: skipping %s (%s)", path, exc)
    if not tiles:
        return None
    font = ImageFont.load_default()
    label_h, pad = 18, 6
    columns = min(SHEET_COLUMNS, len(tiles))
    rows = -(-len(tiles) // columns)
    cell_h = max(t.height for _, t in tiles) + label_h
    sheet = Image.new("RGB", (columns * (TILE_WIDTH + pad) + pad, rows * (cell_h + pad) + pad), "white")
    draw = ImageDraw.Draw(sheet)
    for k, (label, tile) in enumerate(tiles):
        x = pad + (k % columns) * (TILE_WIDTH + pad)
        y = pad + (k // columns) * (cell_h + pad)
        sheet.paste(tile, (x, y))
        draw.rectangle((x - 1, y - 1, x + tile.width, y + tile.height), outline=(160, 160, 160))
        text = label
        while len(text) > 4 and draw.textlength(text, font=font) > TILE_WIDTH:
            text = text[: -4 if text.endswith("...") else -1].rstrip() + "..."
        draw.text((x, y + tile.height + 3), text, fill="black", font=font)
    buffer = io.BytesIO()
    sheet.save(buffer, format="PNG")
    target = Path(out_dir) / CONTACT_SHEET
    with atomic_write(target) as f:
        f.write(buffer.getvalue())
    return target
