"""``gaussedit doctor``: whether this machine can run what the user wants, one :class:`Finding` per check.

Checks, in order: Python; every installed gaussedit distribution's requirements (and those of the optional
extras that are installed: viser, Ray), each against its declared range; the plugins' entry points; the cpu
renderer's numba kernels (compiled and cached, or compiled on first use); torch's threads; onnxruntime and its
providers; CUDA and gsplat; ffmpeg for turntables; viser for the web editor; Ray for ``batch --ray``.

``--model PATH`` adds the model's own checks (its :class:`~gaussedit.registry.ComponentSpec`'s ``doctor``: the
export folder's layout, fingerprint, dtype, the torch twin's ops) and an estimate of the memory an edit with it needs
at the pipeline's resolution and batch (:func:`gaussedit.edit.plan.edit_plan`). A model folder that cannot be used
is bad input: one line, exit 2, before any other check.
"""

from __future__ import annotations

import importlib.util
import logging
import os
import sys
from importlib import metadata
from pathlib import Path
from typing import Any, Iterable

from gaussedit.diagnostics import Finding

logger = logging.getLogger(__name__)

OPTIONAL = {
    "viser": ("gaussedit ui (the web editor)", "pip install 'gaussedit[ui]'"),
    "ray": ("gaussedit batch --ray", "pip install 'gaussedit[ray]'"),
    "gsplat": ("the gsplat renderer (CUDA)", "pip install 'gaussedit-gsplat[cuda]' on a machine with a CUDA GPU"),
}
"""Optional distributions: what needs each, and how to install it."""

DEFAULT_GAUSSIANS = 200_000
"""The scene size of ``--model``'s memory estimate unless ``--gaussians`` says otherwise."""


def _version(name: str) -> str | None:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return None


def python_check() -> Finding:
    from packaging.specifiers import SpecifierSet

    here = ".".join(str(v) for v in sys.version_info[:3])
    wanted = (metadata.metadata("gaussedit").get("Requires-Python") or "").strip()
    if wanted and here not in SpecifierSet(wanted):
        return Finding("python", "error", f"{here} (gaussedit needs {wanted})", f"use a Python {wanted}")
    return Finding("python", "ok", f"{here} ({sys.executable})")


def _gaussedit_distributions() -> list[str]:
    names = {d.metadata["Name"] for d in metadata.distributions() if d.metadata["Name"]}
    return sorted(n for n in names if n.lower().replace("_", "-").startswith("gaussedit"))


def requirement_checks() -> list[Finding]:
    """Each runtime requirement of every installed gaussedit distribution, and of the installed optional extras
    (viser, ray), against its declared range: ok with the installed version, else an error with the pip line."""
    from packaging.requirements import Requirement

    findings: dict[str, Finding] = {}
    extras = [name for name in ("viser", "ray") if _version(name)]  # their own requirements: only conflicts shown
    for owner in _gaussedit_distributions() + extras:
        for text in metadata.requires(owner) or []:
            req = Requirement(text)
            if req.marker is not None and not req.marker.evaluate({"extra": ""}):
                continue  # an extra's requirement, or another platform's
            if req.name.lower().startswith("gaussedit"):
                continue
            installed = _version(req.name)
            wanted = str(req.specifier) or "any version"
            key = req.name.lower()
            if installed is None:
                finding = Finding(req.name, "error", f"not installed ({owner} needs {wanted})",
                                  f"pip install '{req.name}{req.specifier}'")  # fmt: skip
            elif req.specifier and not req.specifier.contains(installed, prereleases=True):
                finding = Finding(req.name, "error", f"{installed}, but {owner} needs {wanted}",
                                  f"pip install '{req.name}{req.specifier}'")  # fmt: skip
            else:
                finding = Finding(req.name, "ok", f"{installed} ({owner}: {wanted})")
            if owner in extras and finding.status == "ok":
                continue
            if key not in findings or finding.status == "error":
                findings[key] = finding
    return [findings[k] for k in sorted(findings)]


def plugin_checks(registry: Any) -> list[Finding]:
    """Every entry point: an error naming each broken one (it fails to import or validate)."""
    infos = registry.plugins()
    broken = [info for info in infos if info.status == "broken"]
    findings = [Finding("plugins", "ok", f"{len(infos) - len(broken)} entry points load "
                        f"({', '.join(_gaussedit_distributions())})")]  # fmt: skip
    for info in broken:
        findings.append(Finding(f"plugin {info.name!r} ({info.kind})", "error", info.error or "broken",
                                f"reinstall or update {info.distribution or 'its distribution'}"))  # fmt: skip
    return findings


def cpu_kernel_check() -> Finding:
    """The cpu renderer's numba kernels: cached on disk (no compile on first use) or not yet."""
    spec = importlib.util.find_spec("gaussedit_cpu")
    if spec is None or spec.origin is None:
        return Finding("cpu kernels", "warning", "gaussedit-cpu is not installed (only the slow torch renderer)",
                       "pip install plugins/gaussedit-cpu")  # fmt: skip
    if importlib.util.find_spec("numba") is None:
        return Finding("cpu kernels", "error", "numba is not installed", "pip install numba")
    folders = [Path(spec.origin).parent / "__pycache__"]
    if os.environ.get("NUMBA_CACHE_DIR"):
        folders.append(Path(os.environ["NUMBA_CACHE_DIR"]))
    cached = sum(len(list(folder.rglob("*.nbi"))) for folder in folders if folder.is_dir())
    if cached == 0:
        return Finding("cpu kernels", "warning", "not compiled yet: the first render compiles them (minutes)",
                       f"{Path(sys.executable).name} -m gaussedit_cpu.warmup")  # fmt: skip
    return Finding("cpu kernels", "ok", f"{cached} kernels compiled and cached ({folders[-1]})")


def thread_check() -> Finding:
    import torch

    threads = torch.get_num_threads()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if threads > cores:
        return Finding("torch threads", "warning", f"{threads} threads on {cores} usable cores (oversubscribed)",
                       f"set OMP_NUM_THREADS={cores} or torch.set_num_threads({cores})")  # fmt: skip
    return Finding("torch threads", "ok", f"{threads} threads on {cores} usable cores")


def onnxruntime_check() -> Finding:
    try:
        import onnxruntime
    except Exception as exc:  # a broken wheel raises anything
        return Finding("onnxruntime", "error", f"does not import ({type(exc).__name__}: {exc})",
                       "pip install --force-reinstall onnxruntime")  # fmt: skip
    providers = onnxruntime.get_available_providers()
    return Finding("onnxruntime", "ok", f"{onnxruntime.__version__}, providers {', '.join(providers)}")


def cuda_checks() -> list[Finding]:
    import torch

    if not torch.cuda.is_available():
        return [Finding("CUDA", "warning", "no CUDA GPU (torch " + torch.__version__ + ")",
                        "the cpu renderer and onnxruntime's CPU provider are used; gsplat and GPU models need a "
                        "CUDA GPU")]  # fmt: skip
    found = [Finding("CUDA", "ok", f"{torch.cuda.get_device_name(0)} (torch {torch.__version__}, "
                     f"CUDA {torch.version.cuda})")]  # fmt: skip
    found.append(_optional("gsplat"))
    return found


def ffmpeg_check() -> Finding:
    try:
        import imageio_ffmpeg

        exe = imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as exc:  # missing package or binary
        return Finding("ffmpeg", "warning", f"not found ({type(exc).__name__}); turntable.mp4 is not written",
                       "pip install imageio-ffmpeg")  # fmt: skip
    return Finding("ffmpeg", "ok", exe)


def _optional(name: str) -> Finding:
    needs, fix = OPTIONAL[name]
    version = _version(name)
    if version is None:
        return Finding(name, "warning", f"not installed: {needs} is unavailable", fix)
    return Finding(name, "ok", f"{version} ({needs})")


def environment_checks(registry: Any) -> list[Finding]:
    """Every check of this machine (the module docstring's list but ``--model``)."""
    findings = [python_check(), *requirement_checks(), *plugin_checks(registry), cpu_kernel_check(),
                thread_check(), onnxruntime_check(), *cuda_checks(), ffmpeg_check(), _optional("viser"),
                _optional("ray")]  # fmt: skip
    return findings


def model_checks(registry: Any, name: str, path: Path, *, pipeline: str | None, gaussians: int) -> list[Finding]:
    """``--model PATH``: the model component's own checks, then the memory estimate of an edit with it.

    Raises:
        ConfigError: the model folder cannot be used (one line; ``gaussedit doctor`` exits 2).
    """
    from gaussedit.errors import ConfigError

    spec = registry.spec("model", name)
    config = registry.validate("model", name, {"path": str(path)}, where="--model")
    if spec.doctor is None:
        raise ConfigError(f"model {name!r} has no checks of its files; pass --model-name with an ONNX model "
                          "(sd-onnx, mvdream-onnx)")  # fmt: skip
    findings = list(spec.doctor(config))
    findings.append(memory_check(name, path, pipeline=pipeline, gaussians=gaussians))
    return findings


def memory_check(name: str, path: Path, *, pipeline: str | None, gaussians: int) -> Finding:
    """The expected peak memory of an edit with the model (as the guidance, at the pipeline's resolution and batch)
    against the memory free now."""
    from gaussedit.config import toml_value
    from gaussedit.edit.config import load_edit_config
    from gaussedit.edit.plan import edit_plan
    from gaussedit.registry import Registry

    if pipeline is None:  # the mock pipeline's edit settings with this model as its guidance
        overrides = [f"guidance.model={toml_value(name)}", f"guidance.model_params={toml_value({'path': str(path)})}"]
    else:  # the pipeline's own guidance, its model read from PATH
        overrides = [f"guidance.model_params.path={toml_value(str(path))}"]
    label = pipeline or "mock"
    config = load_edit_config(label, overrides, roi="box:-1,-1,-1,1,1,1", prompt="a horse")
    plan = edit_plan(config, Registry(), scene_count=gaussians)
    w, h = config.edit.resolution
    detail = (f"an edit of {gaussians} Gaussians at {w}x{h}, batch {config.edit.batch_size} ({label}) peaks at "
              f"{plan.peak_bytes / 2**30:.1f} GiB; {plan.available_bytes / 2**30:.1f} GiB free")  # fmt: skip
    if plan.fits:
        return Finding("memory", "ok", detail)
    if plan.can_fit:
        return Finding("memory", "warning", detail + "; the run lowers its UNet chunks to fit",
                       "; ".join(plan.options()[:2]))  # fmt: skip
    return Finding("memory", "error", detail + "; it cannot fit", "; ".join(plan.options()[:3]))


def exit_code(findings: Iterable[Finding]) -> int:
    """0 when nothing is an error, else 1 (the environment cannot run everything it should)."""
    return 1 if any(f.status == "error" for f in findings) else 0
