"""Checking a batch before it runs: every job's scene, pipeline, components and concept (one line naming the
job on the first problem), and the fingerprint that names a job's result."""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from gaussedit.batch.jobs import Job, JobsFileError
from gaussedit.config import parse_override


# ----------------------------------------------------------------------------------------------- validation
@dataclass
class CheckedJob:
    """A job validated against its pipeline and scene.

    Attributes:
        job: the job.
        config: the validated pipeline (before an image prompt's concept is learned).
        scene_fingerprint: SHA-256 of the scene's tensors (as in ``report.json``).
        inside_roi: Gaussians the ROI selects.
        fingerprint: SHA-256 of everything that makes the job's bytes (:func:`job_fingerprint`).
    """

    job: Job
    config: Any
    scene_fingerprint: str
    scene_count: int
    inside_roi: int
    fingerprint: str


def check_jobs(jobs: list[Job], source: str | Path | None = None) -> list[CheckedJob]:
    """Validate every job as ``gaussedit edit`` would before writing anything: the pipeline with the job's overrides,
    ROI, prompt, seed and iterations; each scene file (loaded once per path); the ROI selecting Gaussians of it; the
    components' names and parameters; an image prompt's files or a concept file.

    Args:
        jobs: from :func:`load_jobs`.
        source: the jobs file, named at the start of messages.

    Raises:
        JobsFileError: one line naming the job and the key, at the first bad job (in file order).
    """
    from gaussedit.registry import Registry

    registry = Registry()
    scenes: dict[Path, tuple[str, Any, int]] = {}
    try:
        return [_check_job(job, registry, scenes) for job in jobs]
    except JobsFileError as exc:
        if source is None:
            raise
        raise JobsFileError(f"{source}: {exc}") from None


def _check_job(job: Job, registry: Any, scenes: dict[Path, tuple[str, Any, int]]) -> CheckedJob:
    from gaussedit.config import read_pipeline_text
    from gaussedit.edit import load_edit_config
    from gaussedit.edit.prompting import build_prompts
    from gaussedit.errors import GaussEditError
    from gaussedit.scene.roi import resolve_roi

    def fail(key: str | None, exc: BaseException | str) -> JobsFileError:
        message = " ".join(str(exc).split())
        return JobsFileError(f"{job.label}: {key}: {message}" if key else f"{job.label}: {message}")

    try:
        read_pipeline_text(job.pipeline)
    except GaussEditError as exc:
        raise fail("pipeline", exc) from None
    for item in job.overrides:
        try:
            parse_override(item)
        except GaussEditError as exc:
            raise fail("set", exc) from None
    if job.concept is not None and not job.concept.is_file():
        raise fail("concept", f"concept file {str(job.concept)!r} does not exist")
    if job.image is not None:
        from gaussedit.concepts.learn import image_files

        try:
            image_files(job.image, "image")
        except GaussEditError as exc:
            raise fail(None, exc) from None
    if job.roi is not None:  # applied after the overrides, as --roi is
        try:
            resolve_roi(job.roi)
        except GaussEditError as exc:
            raise fail("roi", exc) from None
    try:
        config = load_edit_config(
            job.pipeline, job.all_overrides(), roi=job.roi, prompt=job.prompt, seed=job.seed,
            iterations=job.iterations,
        )  # fmt: skip
    except GaussEditError as exc:
        raise fail(None, exc) from None
    try:
        roi = resolve_roi(config.roi)
    except GaussEditError as exc:
        raise fail("roi", exc) from None
    try:
        build_prompts(config.prompt)
    except GaussEditError as exc:
        raise fail("prompt", exc) from None
    if job.image is not None and "model" not in config.guidance.params:
        raise fail("image", "the pipeline's [guidance] names no model; an image prompt's concept is learned by one")
    _check_components(config, registry, fail)

    fingerprint, means, count = _scene_info(job, scenes, fail)
    try:
        inside = int(roi.select_rows(means, fingerprint).sum())
    except GaussEditError as exc:  # a selection of another scene
        raise fail("roi", exc) from None
    if inside == 0:
        lo, hi = means.min(0).values.tolist(), means.max(0).values.tolist()
        box = ",".join(f"{v:.3g}" for v in (*lo, *hi))
        raise fail(
            "roi", f"ROI {roi.to_spec()} contains none of the scene's {count} Gaussians; the scene's centres span "
            f"box:{box}; move or enlarge the ROI",
        )  # fmt: skip
    return CheckedJob(job, config, fingerprint, count, inside, job_fingerprint(job, config, fingerprint))


def _check_components(config: Any, registry: Any, fail: Any) -> None:
    """Every component's entry-point name and parameters (and the model a guidance names), without building any."""
    from gaussedit.errors import GaussEditError
    from gaussedit.registry.hooks_config import hook_settings

    sections = {
        "renderer": "renderer", "guidance": "guidance", "regularizer": "guidance", "view_sampler": "view_sampler",
        "regularizer_views": "view_sampler", "refiner": "refiner", "concept": "concept",
    }  # fmt: skip
    try:
        for key, kind in sections.items():
            ref = getattr(config, key)
            if ref is None:
                continue
            registry.validate(kind, ref.name, ref.params, where=key)
            model = ref.params.get("model")
            if kind in ("guidance", "refiner") and isinstance(model, str):
                registry.validate("model", model, ref.params.get("model_params") or {}, where=f"{key}.model_params")
        hook_settings(registry, config.hooks)
    except GaussEditError as exc:
        raise fail(None, exc) from None


def _scene_info(job: Job, scenes: dict[Path, tuple[str, Any, int]], fail: Any) -> tuple[str, Any, int]:
    """(fingerprint, centres, count) of the job's scene, loaded once per path."""
    from gaussedit.errors import GaussEditError
    from gaussedit.io import load_scene
    from gaussedit.scene.fingerprint import scene_fingerprint

    key = job.scene.resolve()
    if key not in scenes:
        if not job.scene.is_file():
            raise fail("scene", f"{str(job.scene)!r} does not exist" if not job.scene.exists() else
                       f"{str(job.scene)!r} is not a file")  # fmt: skip
        try:
            scene = load_scene(job.scene)
        except GaussEditError as exc:
            raise fail("scene", exc) from None
        scenes[key] = (scene_fingerprint(scene), scene.means.detach().clone(), len(scene))
    return scenes[key]


def job_mapping(job: Job) -> dict[str, Any]:
    """The job's pipeline as written: the pipeline file's (or built-in pipeline's) tables with the job's overrides,
    ROI, prompt, seed and iterations applied as ``load_edit_config`` applies them, before any default is filled
    in (so a gaussedit release that adds keys with defaults does not change it)."""
    from gaussedit.config import load_pipeline_mapping
    from gaussedit.edit import object_from_prompt

    data, _ = load_pipeline_mapping(job.pipeline, job.all_overrides())
    if job.roi is not None:
        data["roi"] = job.roi
    if job.prompt is not None and isinstance(data.setdefault("prompt", {}), dict):
        data["prompt"]["object"] = object_from_prompt(job.prompt)
    if job.seed is not None:
        data["seed"] = job.seed
    if job.iterations is not None and isinstance(data.setdefault("edit", {}), dict):
        data["edit"]["iterations"] = job.iterations
    return data


def job_fingerprint(job: Job, config: Any, scene_fingerprint: str) -> str:
    """SHA-256 of what determines a job's output bytes: its pipeline as written with the overrides, ROI, prompt,
    seed and iterations (:func:`job_mapping`; ``config`` is the validated form, which must exist, but its filled-in
    defaults are not hashed), the scene's tensors, the thread count, and an image prompt's images and settings or a
    concept file's bytes. File paths, job names and resources are not part of it."""
    payload: dict[str, Any] = {
        "format": 1,
        "pipeline": job_mapping(job),
        "scene": scene_fingerprint,
        "threads": job.threads,
    }
    if job.image is not None:
        from gaussedit.concepts.learn import image_files, images_digest

        payload["image"] = {
            "digest": images_digest(image_files(job.image, "image")),
            "category": job.category,
            "steps": job.concept_steps,
        }
    if job.concept is not None:  # the file's bytes, not where it is
        payload["concept_sha256"] = hashlib.sha256(job.concept.read_bytes()).hexdigest()
        concept = payload["pipeline"].get("concept")
        if isinstance(concept, dict) and concept.get("path") == str(job.concept):
            payload["pipeline"]["concept"] = {k: v for k, v in concept.items() if k != "path"}
    return hashlib.sha256(json.dumps(payload, sort_keys=True, default=str).encode("utf-8")).hexdigest()
