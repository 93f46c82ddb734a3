"""The jobs file of ``gaussedit batch``: a TOML list of edits, expanded and checked before any job starts.

Layout (``docs/batch.md`` has the full reference)::

    [defaults]                      # every key of a job; each job and sweep overrides them
    pipeline = "mock"
    scene = "scenes/garden.ply"      # paths are relative to the jobs file
    iterations = 300
    set = ["edit.resolution=[64, 64]"]   # --set overrides; a job's own `set` is appended to these
    [defaults.resources]            # per job, for Ray (the local backend runs one job per worker)
    cpus = 1

    [[job]]
    name = "horse-a"                # names the run folder DIR/jobs/horse-a/
    roi = "box:-1,-1,0,1,1,2"
    prompt = "a red horse"
    seed = 1

    [[sweep]]                       # one job per point of the cartesian product of `grid`
    name = "cfg"                    # default sweep1, sweep2, ...
    roi = "box:-1,-1,0,1,1,2"
    prompt = "a red sphere"
    [sweep.grid]
    seed = [1, 2]                   # a job key ...
    "guidance.cfg_scale" = [50, 100]    # ... or a pipeline key (becomes a --set override)
    # -> cfg-seed=1-cfg_scale=50, cfg-seed=1-cfg_scale=100, cfg-seed=2-cfg_scale=50, cfg-seed=2-cfg_scale=100

:func:`load_jobs` parses, merges and expands the file into :class:`Job` objects (paths made absolute, names checked
and unique); :func:`~gaussedit.batch.checks.check_jobs` then validates every job as ``gaussedit edit`` would (the pipeline with its
overrides, the scene file, the ROI selecting Gaussians, the prompt, the component names and parameters) and
returns the validated configs. Every error is one line naming the job (``job 3 'horse-b'``) and the key.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gaussedit.config import parse_override, parse_toml, toml_value, validate_dataclass
from gaussedit.edit.request import DEFAULT_CONCEPT_STEPS
from gaussedit.errors import ConfigError
from gaussedit.text_files import read_text_file

JOB_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._=+,-]*$")
MAX_NAME_LENGTH = 200
DEFAULT_THREADS = 1
_NAME_UNSAFE = re.compile(r"[^A-Za-z0-9._=+,-]+")
_MEMORY_RE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([KMGT]i?B|B)?\s*$", re.IGNORECASE)
_MEMORY_UNITS = {
    "b": 1, "kb": 1000, "mb": 1000**2, "gb": 1000**3, "tb": 1000**4,
    "kib": 1024, "mib": 1024**2, "gib": 1024**3, "tib": 1024**4,
}  # fmt: skip


_FORBID_EXTRA = {"extra": "forbid"}


class JobsFileError(ConfigError):
    """A jobs file that cannot be run: bad TOML, an unknown key, a missing scene, a bad ROI, a duplicate name."""


# ---------------------------------------------------------------------------------------------- the schema
@dataclass
class ResourcesTable:
    """``resources`` of a job as written (every key optional, merged over ``[defaults.resources]``)."""

    __pydantic_config__ = _FORBID_EXTRA

    cpus: float | None = None
    gpus: float | None = None
    memory: int | str | None = None


@dataclass
class JobTable:
    """One ``[[job]]`` entry, the ``[defaults]`` table or a sweep's base keys, as written (all keys optional)."""

    __pydantic_config__ = _FORBID_EXTRA

    name: str | None = None
    scene: str | None = None
    roi: str | dict[str, Any] | None = None
    prompt: str | None = None
    image: str | None = None
    category: str | None = None
    concept: str | None = None
    concept_steps: int | None = None
    pipeline: str | None = None
    seed: int | None = None
    iterations: int | None = None
    set: list[str] = field(default_factory=list)
    threads: int | None = None
    resources: ResourcesTable = field(default_factory=ResourcesTable)


JOB_KEYS = tuple(f.name for f in dataclasses.fields(JobTable))
GRID_JOB_KEYS = ("scene", "roi", "prompt", "image", "category", "concept", "pipeline", "seed", "iterations", "threads")
"""Job keys a sweep's grid may vary; any key with a dot is a pipeline key (a ``--set`` override)."""


@dataclass(frozen=True)
class Resources:
    """What one job asks of a Ray cluster (``num_cpus``, ``num_gpus``, ``memory`` in bytes)."""

    cpus: float = 1.0
    gpus: float = 0.0
    memory: int | None = None

    def as_dict(self) -> dict[str, Any]:
        return {"cpus": self.cpus, "gpus": self.gpus, "memory": self.memory}


@dataclass(frozen=True)
class Job:
    """One edit of a batch, merged with the defaults, paths absolute.

    Attributes:
        index: 1-based position in the expanded job list (the ``[[job]]`` entries, then each sweep's points).
        name: the run folder's name (``DIR/jobs/<name>/``).
        scene: the input scene file.
        pipeline: a pipeline file (absolute) or a built-in pipeline name.
        roi: ROI spec string or table; None: the pipeline's own ``roi``.
        prompt: ``--prompt`` (the object description); None: the pipeline's ``prompt.object``.
        image: reference image (or folder) of an image prompt, learned into a concept token by the job.
        category: the image prompt's or concept's category word (``prompt.category``).
        concept: a learned concept file (``concept.path``).
        concept_steps: learning steps of an image prompt.
        seed, iterations: ``--seed`` / ``--iterations`` (None: the pipeline's).
        overrides: the ``--set`` items, defaults' first.
        threads: torch (and numba) threads of the job's process; part of what makes its bytes.
        resources: Ray resources of the job.
        sweep: 1-based sweep number the job comes from, or None for a ``[[job]]`` entry.
    """

    index: int
    name: str
    scene: Path
    pipeline: str
    roi: str | dict[str, Any] | None = None
    prompt: str | None = None
    image: Path | None = None
    category: str | None = None
    concept: Path | None = None
    concept_steps: int = DEFAULT_CONCEPT_STEPS
    seed: int | None = None
    iterations: int | None = None
    overrides: tuple[str, ...] = ()
    threads: int = DEFAULT_THREADS
    resources: Resources = Resources()
    sweep: int | None = None

    @property
    def label(self) -> str:
        """How messages name the job: ``job 3 'horse-b'`` (with its sweep when it comes from one)."""
        origin = f" (sweep {self.sweep})" if self.sweep is not None else ""
        return f"job {self.index} {self.name!r}{origin}"

    def all_overrides(self) -> list[str]:
        """``overrides`` plus those of the job's concept file and category (an image prompt's concept is added by
        the job itself once learned)."""
        extra = []
        if self.concept is not None:
            extra.append(f"concept.path={toml_value(str(self.concept))}")
        if self.category:
            extra.append(f"prompt.category={toml_value(self.category)}")
        return [*self.overrides, *extra]

    def describe(self) -> dict[str, Any]:
        """JSON-ready view (``job.json``, ``--dry-run``)."""
        return {
            "index": self.index,
            "name": self.name,
            "sweep": self.sweep,
            "scene": str(self.scene),
            "pipeline": self.pipeline,
            "roi": self.roi,
            "prompt": self.prompt,
            "image": str(self.image) if self.image else None,
            "category": self.category,
            "concept": str(self.concept) if self.concept else None,
            "concept_steps": self.concept_steps,
            "seed": self.seed,
            "iterations": self.iterations,
            "overrides": list(self.overrides),
            "threads": self.threads,
            "resources": self.resources.as_dict(),
        }


# ------------------------------------------------------------------------------------------------- loading
def load_jobs(path: str | Path) -> list[Job]:
    """Parse, merge and expand a jobs file (no job is validated against its pipeline or scene yet: see
    :func:`~gaussedit.batch.checks.check_jobs`).

    Raises:
        JobsFileError: one line naming the file, the job or sweep, and the key.
    """
    path = Path(path)
    text = read_text_file(path, what="jobs file", error=JobsFileError)
    try:
        data = parse_toml(text, str(path))
    except ConfigError as exc:
        raise JobsFileError(str(exc)) from None
    return expand_jobs(data, path.resolve().parent, label=str(path))


def expand_jobs(data: Mapping[str, Any], base: Path, *, label: str = "jobs file") -> list[Job]:
    """The jobs of a parsed jobs file; relative paths are taken from ``base`` (the jobs file's folder)."""
    known = ("defaults", "job", "sweep")
    for key in data:
        if key not in known:
            import difflib

            close = difflib.get_close_matches(str(key), known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise JobsFileError(f"{label}: {key}: unknown key{hint} (known keys: [defaults], [[job]], [[sweep]])")
    defaults = data.get("defaults", {})
    if not isinstance(defaults, Mapping):
        raise JobsFileError(f"{label}: defaults: expected a table ([defaults]), got {type(defaults).__name__}")
    _check_table(defaults, f"{label}: defaults")
    if "name" in defaults:
        raise JobsFileError(f"{label}: defaults: name: a name belongs to each [[job]], not to [defaults]")
    entries = _array_of_tables(data, "job", label)
    sweeps = _array_of_tables(data, "sweep", label)
    if not entries and not sweeps:
        raise JobsFileError(f"{label}: no jobs: add [[job]] entries (or a [[sweep]])")

    raw: list[tuple[dict[str, Any], int | None, str]] = []  # (merged table, sweep number, where for messages)
    for i, entry in enumerate(entries, start=1):
        where = _entry_label("job", i, entry)
        _check_table(entry, f"{label}: {where}")
        if not isinstance(entry.get("name"), str) or not entry["name"].strip():
            raise JobsFileError(f"{label}: {where}: name: missing required key (the job's run folder name)")
        raw.append((_merge(defaults, entry), None, where))
    for k, sweep in enumerate(sweeps, start=1):
        raw.extend((table, k, where) for table, where in _expand_sweep(sweep, k, defaults, label))

    jobs: list[Job] = []
    seen: dict[str, str] = {}
    for index, (table, sweep_no, where) in enumerate(raw, start=1):
        name = table["name"]
        job_label = f"job {index} {name!r}" + (f" (sweep {sweep_no})" if sweep_no is not None else "")
        _check_name(name, f"{label}: {job_label}")
        folded = name.lower()
        if folded in seen:
            raise JobsFileError(
                f"{label}: {job_label}: name: {name!r} is already the name of {seen[folded]}; every job needs its "
                "own name (it names the run folder)"
            )
        seen[folded] = job_label
        jobs.append(_resolve(table, index, sweep_no, base, f"{label}: {job_label}"))
    return jobs


def _array_of_tables(data: Mapping[str, Any], key: str, label: str) -> list[Mapping[str, Any]]:
    value = data.get(key, [])
    if isinstance(value, Mapping) or not isinstance(value, list) or not all(isinstance(v, Mapping) for v in value):
        raise JobsFileError(f"{label}: {key}: expected an array of tables ([[{key}]] entries)")
    return value


def _entry_label(kind: str, number: int, entry: Mapping[str, Any]) -> str:
    name = entry.get("name")
    return f"{kind} {number} {name!r}" if isinstance(name, str) else f"{kind} {number}"


def _check_table(table: Mapping[str, Any], where: str, extra: tuple[str, ...] = ()) -> None:
    """Keys and types of one job-like table (one line naming the key)."""
    data = {k: v for k, v in table.items() if k not in extra}
    try:
        validate_dataclass(JobTable, data)
    except ConfigError as exc:
        message = str(exc)
        if extra and "unknown key" in message:
            message = message.replace("(known keys: ", f"(known keys: {', '.join(extra)}, ")
        raise JobsFileError(f"{where}: {message}") from None


def _merge(*tables: Mapping[str, Any]) -> dict[str, Any]:
    """Later tables win key by key; ``set`` lists are concatenated and ``resources`` merged key by key."""
    out: dict[str, Any] = {}
    for table in tables:
        for key, value in table.items():
            if key == "set":
                out["set"] = [*out.get("set", []), *value]
            elif key == "resources":
                out["resources"] = {**out.get("resources", {}), **value}
            else:
                out[key] = value
    return out


def _expand_sweep(
    sweep: Mapping[str, Any], number: int, defaults: Mapping[str, Any], label: str
) -> list[tuple[dict[str, Any], str]]:
    where = f"{label}: {_entry_label('sweep', number, sweep)}"
    _check_table(sweep, where, extra=("grid",))
    prefix = sweep.get("name") or f"sweep{number}"
    if not isinstance(prefix, str) or not prefix.strip():
        raise JobsFileError(f"{where}: name: expected a non-empty string")
    _check_name(prefix, where)
    grid = sweep.get("grid")
    if not isinstance(grid, Mapping) or not grid:
        raise JobsFileError(
            f"{where}: grid: missing or empty; give each varied key a list, e.g. grid = {{ seed = [1, 2] }}"
        )
    for key, values in grid.items():
        if key not in GRID_JOB_KEYS and "." not in key:
            import difflib

            close = difflib.get_close_matches(str(key), GRID_JOB_KEYS, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise JobsFileError(
                f"{where}: grid.{key}: unknown key{hint} (a job key: {', '.join(GRID_JOB_KEYS)}; or a pipeline key "
                "with a dot, e.g. 'guidance.cfg_scale')"
            )
        if not isinstance(values, list) or not values:
            raise JobsFileError(f"{where}: grid.{key}: expected a non-empty list of values, got {values!r}")
        if key in GRID_JOB_KEYS:
            for value in values:
                _check_table({key: value}, f"{where}: grid")
        else:
            try:
                parse_override(f"{key}=0")
            except ConfigError as exc:
                raise JobsFileError(f"{where}: grid.{key}: {exc}") from None
            for value in values:
                _check_toml_value(value, f"{where}: grid.{key}")
    keys = list(grid)
    short = _short_keys(keys)
    base = {k: v for k, v in sweep.items() if k not in ("name", "grid")}
    out = []
    for point in itertools.product(*(grid[k] for k in keys)):
        job_keys = {k: v for k, v in zip(keys, point) if k in GRID_JOB_KEYS}
        pipeline_keys = [f"{k}={toml_value(v)}" for k, v in zip(keys, point) if k not in GRID_JOB_KEYS]
        name = "-".join([prefix, *(f"{short[k]}={name_part(v)}" for k, v in zip(keys, point))])
        table = _merge(defaults, base, job_keys, {"set": pipeline_keys}, {"name": name})
        out.append((table, f"sweep {number} {prefix!r}"))
    return out


def _short_keys(keys: list[str]) -> dict[str, str]:
    """The last part of each dotted grid key, or the whole key where two keys share a last part."""
    last = [k.rsplit(".", 1)[-1] for k in keys]
    return {k: (s if last.count(s) == 1 else k) for k, s in zip(keys, last)}


def name_part(value: Any) -> str:
    """A grid value as it appears in a job name: ``1``, ``0.5``, ``true``, ``red_sphere``, ``64,64``."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = repr(value)
    elif isinstance(value, (list, tuple)):
        text = ",".join(name_part(v) for v in value)
    elif isinstance(value, Mapping):
        text = ",".join(f"{k}={name_part(v)}" for k, v in value.items())
    else:
        text = str(value)
    return _NAME_UNSAFE.sub("_", text).strip("_") or "_"


def _check_name(name: str, where: str) -> None:
    if len(name) > MAX_NAME_LENGTH or not JOB_NAME_RE.match(name) or name in (".", ".."):
        raise JobsFileError(
            f"{where}: name: {name!r} cannot name a run folder; use at most {MAX_NAME_LENGTH} letters, digits and "
            ". _ = + , - (starting with a letter or digit)"
        )


def _check_toml_value(value: Any, where: str) -> None:
    if isinstance(value, float) and not math.isfinite(value):
        raise JobsFileError(f"{where}: must be a finite number, got {value}")
    if isinstance(value, (list, tuple)):
        for item in value:
            _check_toml_value(item, where)
    elif isinstance(value, Mapping):
        for item in value.values():
            _check_toml_value(item, where)
    elif not isinstance(value, (str, int, float, bool)):
        raise JobsFileError(f"{where}: {value!r} is not a number, string, boolean, list or table")


def _path(value: str, base: Path) -> Path:
    p = Path(value).expanduser()
    return p if p.is_absolute() else (base / p)


def _roi(value: Any, base: Path) -> Any:
    """A job's ROI, with a selection file's path (``select:FILE``, ``{type = "select", path = ...}``) taken from
    the jobs file's folder like every other path."""
    if isinstance(value, str) and value.strip().lower().startswith("select:"):
        return f"select:{_path(value.strip()[len('select:'):].strip(), base)}"
    if isinstance(value, Mapping) and str(value.get("type", "")).lower() == "select" and "path" in value:
        return {**value, "path": str(_path(str(value["path"]), base))}
    return value


def _pipeline(value: str, base: Path) -> str:
    """A pipeline file (made absolute) or a built-in name: a value ending in .toml, or naming an existing path
    beside the jobs file, is a file."""
    candidate = _path(value, base)
    if value.endswith(".toml") or candidate.exists():
        return str(candidate)
    return value


def parse_memory(value: int | str | None, where: str) -> int | None:
    """Bytes from ``4294967296``, ``"4GiB"``, ``"512MiB"``, ``"2GB"`` (None: no memory request)."""
    if value is None:
        return None
    if isinstance(value, int):
        number, unit = float(value), "b"
    else:
        match = _MEMORY_RE.match(value)
        if not match:
            raise JobsFileError(f"{where}: resources.memory: {value!r} is not a size; use bytes or e.g. '4GiB', '512MiB'")
        number, unit = float(match.group(1)), (match.group(2) or "b").lower()
    size = int(number * _MEMORY_UNITS[unit])
    if size <= 0:
        raise JobsFileError(f"{where}: resources.memory: must be positive, got {value!r}")
    return size


def _resolve(table: Mapping[str, Any], index: int, sweep: int | None, base: Path, where: str) -> Job:
    def positive(key: str, value: Any, minimum: int) -> None:
        if value is not None and value < minimum:
            raise JobsFileError(f"{where}: {key}: must be at least {minimum}, got {value}")

    for key in ("scene", "pipeline"):
        if not table.get(key):
            raise JobsFileError(f"{where}: {key}: missing required key (set it in the job or in [defaults])")
    positive("iterations", table.get("iterations"), 1)
    positive("threads", table.get("threads"), 1)
    positive("concept_steps", table.get("concept_steps"), 1)
    image, concept, category = table.get("image"), table.get("concept"), table.get("category")
    if image and concept:
        raise JobsFileError(f"{where}: image: an image prompt learns a concept; give image or concept, not both")
    if image and not category:
        raise JobsFileError(f"{where}: category: an image prompt needs its category word, e.g. category = \"horse\"")
    prompt = table.get("prompt")
    if prompt is None and image:
        prompt = f"a V* {category}"  # the default concept token (prompt.concept_token) and the category
    for key, value in (("prompt", prompt), ("category", category)):
        if value is not None and not value.strip():
            raise JobsFileError(f"{where}: {key}: is empty")
    resources = table.get("resources") or {}
    threads = int(table.get("threads") or DEFAULT_THREADS)
    cpus = float(resources.get("cpus") if resources.get("cpus") is not None else threads)
    gpus = float(resources.get("gpus") or 0.0)
    for key, value in (("cpus", cpus), ("gpus", gpus)):
        if not math.isfinite(value) or value < 0:
            raise JobsFileError(f"{where}: resources.{key}: must be a finite number >= 0, got {value}")
    return Job(
        index=index,
        name=table["name"],
        scene=_path(table["scene"], base),
        pipeline=_pipeline(table["pipeline"], base),
        roi=_roi(table.get("roi"), base),
        prompt=prompt,
        image=_path(image, base) if image else None,
        category=category,
        concept=_path(concept, base) if concept else None,
        concept_steps=int(table.get("concept_steps") or DEFAULT_CONCEPT_STEPS),
        seed=table.get("seed"),
        iterations=table.get("iterations"),
        overrides=tuple(table.get("set", [])),
        threads=threads,
        resources=Resources(cpus=cpus, gpus=gpus, memory=parse_memory(resources.get("memory"), where)),
        sweep=sweep,
    )


