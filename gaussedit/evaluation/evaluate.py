"""Measure an edit as the paper does: render the original and the edited scene from the same orbit, then CLIP
directional similarity and DINO similarity (:mod:`gaussedit.evaluation.metrics`) with configurable encoders.

:func:`evaluate_scenes` is the core (``gaussedit eval`` and the edit engine call it). It validates everything and
computes every figure before it writes anything; with ``out_dir`` it then writes ``eval.json``,
``contact_sheet.png`` and ``turntable.gif`` (see ``docs/evaluation.md``).
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.config.pipeline import ComponentRef, load_pipeline_mapping
from gaussedit.errors import ConfigError, GaussEditError
from gaussedit.evaluation.metrics import clip_directional_similarity, dino_similarity
from gaussedit.protocols import Encoder, Renderer
from gaussedit.scene.gaussians import Gaussians

logger = logging.getLogger(__name__)

DEFAULT_ENCODERS = "mock-encoders"
"""The built-in encoders pipeline (``gaussedit/pipelines/mock-encoders.toml``): mock-clip and mock-dino."""

EVAL_FILES = ("eval.json", "contact_sheet.png", "turntable.gif")
"""What :func:`evaluate_scenes` writes into ``out_dir``."""

REPORT_FORMAT = "gaussedit-eval/1"
BACKGROUND = (1.0, 1.0, 1.0)
"""Renders are composited on white (a plain background, as DINO-similarity references usually are)."""

ROI_RADIUS_FACTOR = 3.2
"""Camera distance around an ROI: this x the ROI's radius scale (the edit previews' default)."""

BOUNDS_RADIUS_FACTOR = 1.1
"""Camera distance around a scene: this x the diagonal of its robust bounds (``gaussedit render``'s default)."""

RENDER_CHUNK = 8
"""Cameras rendered per rasterize call (bounds memory on large scenes)."""

TURNTABLE_MS = 80
"""Duration of one turntable frame, in milliseconds."""


@dataclass
class EvalEncoders:
    """The two encoders of an evaluation and how they were named.

    Attributes:
        clip: a text-image encoder (``has_text`` True) for CLIP directional similarity.
        dino: an image-only encoder (``has_text`` False) for DINO similarity.
        clip_ref, dino_ref: the entry-point names and parameters they were built from (None when passed built).
        source: where they came from, for reports ("built-in pipeline 'mock-encoders'", a file path, ...).
    """

    clip: Encoder
    dino: Encoder
    clip_ref: ComponentRef | None = None
    dino_ref: ComponentRef | None = None
    source: str = "given"

    def describe(self) -> dict[str, Any]:
        """JSON-ready names, entry points, parameters and fingerprints of both encoders."""

        def one(enc: Encoder, ref: ComponentRef | None) -> dict[str, Any]:
            return {
                "name": str(enc.name),
                "entry_point": ref.name if ref else None,
                "params": dict(ref.params) if ref else {},
                "fingerprint": str(enc.fingerprint),
                "has_text": bool(enc.has_text),
            }

        return {"source": self.source, "clip": one(self.clip, self.clip_ref), "dino": one(self.dino, self.dino_ref)}


def load_encoders(
    source: str | os.PathLike[str] | Mapping[str, Any] | EvalEncoders | None = None, *, registry: Any = None
) -> EvalEncoders:
    """Build the evaluation's encoders from an encoders pipeline.

    The pipeline is a TOML file or built-in pipeline name (default :data:`DEFAULT_ENCODERS`), or the same as a
    mapping, with exactly two component sections::

        [clip]
        name = "mock-clip"      # a real one: name = "clip-onnx", path = "..."
        [dino]
        name = "mock-dino"      # a real one: name = "dino-onnx", path = "..."

    Each names an entry point of group ``gaussedit.encoders``; the other keys are its parameters.

    Raises:
        ConfigError: unknown or missing sections, a [clip] encoder without text, a [dino] encoder with text
            (the sections look swapped), or something that is not an Encoder.
        PluginError: an unknown or broken encoder name.
    """
    if isinstance(source, EvalEncoders):
        check_encoders(source.clip, source.dino, source.source)
        return source
    from gaussedit.registry import BuildContext, Registry

    if isinstance(source, Mapping):
        data, label = dict(source), "encoders"
    else:
        data, label = load_pipeline_mapping(DEFAULT_ENCODERS if source is None else source)
    unknown = sorted(set(data) - {"clip", "dino"})
    if unknown:
        raise ConfigError(f"{label}: unknown section(s) {', '.join(unknown)}; an encoders pipeline has [clip] and "
                          "[dino] only")  # fmt: skip
    missing = [k for k in ("clip", "dino") if k not in data]
    if missing:
        raise ConfigError(f"{label}: missing section(s) {', '.join(f'[{k}]' for k in missing)}; an encoders "
                          'pipeline names both, e.g. [clip] name = "mock-clip" and [dino] name = "mock-dino"')
    registry = registry if registry is not None else Registry()
    context = BuildContext(registry=registry)
    refs = {k: ComponentRef.from_table(data[k], f"{label} [{k}]") for k in ("clip", "dino")}
    built = {k: registry.create("encoder", r.name, r.params, context, where=k) for k, r in refs.items()}
    check_encoders(built["clip"], built["dino"], label)
    return EvalEncoders(built["clip"], built["dino"], refs["clip"], refs["dino"], label)


def check_encoders(clip: Any, dino: Any, label: str = "encoders") -> None:
    """Raise :class:`ConfigError` unless ``clip`` is an Encoder with text and ``dino`` an image-only Encoder."""
    for key, enc in (("clip", clip), ("dino", dino)):
        if not isinstance(enc, Encoder):
            raise ConfigError(f"{label} [{key}]: built a {type(enc).__name__}, not an encoder (name, fingerprint, "
                              "has_text, embed_images, embed_texts)")  # fmt: skip
    if not clip.has_text:
        raise ConfigError(f"{label} [clip]: encoder {clip.name!r} has no text embeddings (has_text = False); CLIP "
                          "directional similarity needs a text-image encoder such as mock-clip or clip-onnx")
    if dino.has_text:
        raise ConfigError(f"{label} [dino]: encoder {dino.name!r} is a text-image encoder; DINO similarity takes an "
                          "image-only encoder such as mock-dino or dino-onnx (are [clip] and [dino] swapped?)")


def roi_orbit(roi: Any) -> tuple[Tensor, float]:
    """(centre (3,) float64, camera distance) of the evaluation orbit around an ROI spec string, table or ROI:
    its centre, and :data:`ROI_RADIUS_FACTOR` x its radius scale.

    Raises:
        ConfigError: an invalid ROI (:func:`gaussedit.scene.roi.roi_from_mapping`).
    """
    from gaussedit.scene.roi import roi_from_mapping

    region = roi_from_mapping(roi)
    return region.center.to(torch.float64), ROI_RADIUS_FACTOR * float(region.radius_scale)


def load_reference_image(path: str | os.PathLike[str]) -> Tensor:
    """A reference image file as a (1, H, W, 3) float32 tensor in [0, 1]; transparency is composited on white.

    Raises:
        GaussEditError: the file is missing or not an image PIL can read.
    """
    from gaussedit.io.images import load_image

    return load_image(path, background=BACKGROUND, label=f"--reference {str(path)!r}")[None]


def _reference_tensor(reference: Tensor) -> Tensor:
    """An in-memory reference as (B, H, W, 3) float32 in [0, 1]."""
    ref = reference.detach().to("cpu", torch.float32)
    if ref.ndim == 3:
        ref = ref[None]
    if ref.ndim != 4 or ref.shape[-1] != 3 or not torch.isfinite(ref).all():
        raise ConfigError(f"reference image tensor has shape {tuple(reference.shape)}; expected finite (H, W, 3) "
                          "or (B, H, W, 3) values in [0, 1]")  # fmt: skip
    return ref.clamp(0, 1)


def _scene(scene: Gaussians | str | os.PathLike[str], what: str) -> tuple[Gaussians, str | None]:
    """Load a scene path (any supported format) or take a Gaussians; refuse an empty scene."""
    from gaussedit.io import load_scene

    if isinstance(scene, Gaussians):
        g, path = scene, None
    else:
        g, path = load_scene(scene), os.fspath(scene)
    if len(g) == 0:
        raise GaussEditError(f"{path or what}: the {what} scene has no Gaussians to render")
    return g.detach(), path


def _scene_fingerprint(g: Gaussians) -> str:
    from gaussedit.scene.fingerprint import scene_fingerprint

    return scene_fingerprint(g)


def _run_layer(path: str | os.PathLike[str], original: str, edited: str) -> list[tuple[str, Any]]:
    """``[(path, layer)]`` when the layer file at ``path`` reads and turns the scene of fingerprint ``original`` into
    the one of ``edited``; else ``[]``."""
    from gaussedit.io.layer_file import load_layer

    if not Path(path).is_file():
        return []
    try:
        layer = load_layer(path)
    except GaussEditError:
        return []
    ok = layer.source_fingerprint == original and layer.result_fingerprint == edited
    return [(os.fspath(path), layer)] if ok else []


def render_views(renderer: Renderer, scene: Gaussians, cameras: Cameras) -> Tensor:
    """(C, H, W, 3) float32 renders in [0, 1] of ``scene`` on the white :data:`BACKGROUND`, no gradient."""
    from gaussedit.render import render_gaussians

    out = []
    with torch.no_grad():
        for start in range(0, len(cameras), RENDER_CHUNK):
            cams = cameras[start : start + RENDER_CHUNK]
            bg = torch.tensor(BACKGROUND, dtype=scene.dtype, device=scene.device).expand(len(cams), 3).contiguous()
            renders, _, _ = render_gaussians(renderer, scene, cams, backgrounds=bg)
            out.append(renders[..., :3].clamp(0, 1).to("cpu", torch.float32))
    return torch.cat(out)


def contact_sheet(original: Tensor, edited: Tensor, pad: int = 2) -> Tensor:
    """One image: row v is original view v | edited view v, white padding; (V·H + pads, 2·W + pad, 3)."""
    from gaussedit.io.images import image_grid

    pairs = torch.stack([original, edited], dim=1).reshape(-1, *original.shape[1:])
    return image_grid(pairs, columns=2, pad=pad)


def gif_bytes(frames: Tensor, duration_ms: int = TURNTABLE_MS) -> bytes:
    """(F, H, W, 3) float frames in [0, 1] -> an endlessly looping GIF (PIL's writer, adaptive 256-colour palettes)."""
    from PIL import Image

    from gaussedit.io.images import to_uint8

    images = [Image.fromarray(to_uint8(f)).convert("P", palette=Image.Palette.ADAPTIVE, colors=256) for f in frames]
    buffer = io.BytesIO()
    images[0].save(buffer, format="GIF", save_all=True, append_images=images[1:], duration=duration_ms, loop=0)
    return buffer.getvalue()


def png_bytes(image: Tensor) -> bytes:
    """(H, W, 3) float in [0, 1] -> 8-bit PNG bytes."""
    from PIL import Image

    from gaussedit.io.images import to_uint8

    buffer = io.BytesIO()
    Image.fromarray(to_uint8(image)).save(buffer, format="PNG")
    return buffer.getvalue()


def check_eval_out_dir(out_dir: str | os.PathLike[str], *, force: bool = False) -> Path:
    """Refuse a file, or a folder that holds anything, unless ``force``; return the folder as a Path."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise GaussEditError(f"--out {str(out)!r} is a file; pass a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise GaussEditError(f"--out {str(out)!r} is not empty; choose a new folder or pass --force to write "
                             f"{', '.join(EVAL_FILES)} into it")  # fmt: skip
    return out


def _write_outputs(out: Path, payloads: dict[str, bytes]) -> None:
    """Write every file atomically; if one fails, remove those written here (and the folder if made here)."""
    from gaussedit.io.atomic import atomic_write

    created = not out.exists()
    written: list[Path] = []
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name, data in payloads.items():
            with atomic_write(out / name) as f:
                f.write(data)
            written.append(out / name)
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        if created and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


def _check_prompt(text: Any, flag: str) -> str:
    if not isinstance(text, str) or not text.strip():
        raise ConfigError(f"{flag} is {text!r}; expected a non-empty prompt such as 'a blue cube'")
    return text


def evaluate_scenes(
    original: Gaussians | str | os.PathLike[str],
    edited: Gaussians | str | os.PathLike[str],
    *,
    prompt_original: str,
    prompt_edit: str,
    reference: str | os.PathLike[str] | Tensor | None = None,
    views: int = 8,
    encoders: str | os.PathLike[str] | Mapping[str, Any] | EvalEncoders | None = None,
    center: Sequence[float] | Tensor | None = None,
    radius: float | None = None,
    size: int = 128,
    roi: Any = None,
    elevation_deg: float = 20.0,
    fov_deg: float = 50.0,
    up_axis: str = "auto",
    renderer: str | Renderer = "cpu",
    out_dir: str | os.PathLike[str] | None = None,
    force: bool = False,
    turntable_frames: int = 24,
    turntable_size: int = 128,
    layers: Sequence[str | os.PathLike[str]] | None = None,
    run_layer: str | os.PathLike[str] | None = None,
) -> dict[str, Any]:
    """CLIP directional similarity and DINO similarity of an edit, from ``views`` orbit renders of both scenes.

    Both scenes are rendered from the same ``views`` cameras at evenly spaced azimuths (0 = the +x side), at
    ``elevation_deg``, ``fov_deg`` (horizontal), ``size`` x ``size`` pixels, on white, with ``renderer``. The orbit
    centre and distance are ``center``/``radius`` when given, else from ``roi`` (its centre and
    :data:`ROI_RADIUS_FACTOR` x its radius scale), else from the ORIGINAL scene's robust bounds (their centre and
    :data:`BOUNDS_RADIUS_FACTOR` x their diagonal).

    * CLIP directional (``encoders.clip``): edited vs original renders, ``prompt_edit`` vs ``prompt_original``.
    * DINO (``encoders.dino``): edited renders vs ``reference`` (one image, broadcast to every view) when given,
      else vs the original's render of the same view.

    Args:
        original, edited: scene files (.ply, .compressed.ply, .splat) or in-memory scenes.
        prompt_original, prompt_edit: texts describing the scene before and after the edit.
        reference: an image file, or a (H, W, 3) / (B, H, W, 3) float tensor in [0, 1], or None.
        views: number of evaluation views (>= 1).
        encoders: an encoders pipeline (file, built-in name, mapping) or built :class:`EvalEncoders`; None is
            :data:`DEFAULT_ENCODERS` (mock-clip and mock-dino). See :func:`load_encoders`.
        center, radius: the orbit's (3,) centre and camera distance (either overrides what roi/bounds give).
        size: pixels per (square) view (>= 8).
        roi: an ROI spec string or table (``box:...``, ``sphere:...``, ``obb:...``) to centre the orbit on.
        elevation_deg, fov_deg, up_axis: the orbit's elevation, horizontal field of view and world up axis
            ("auto": the original scene's, as ``gaussedit edit`` finds it: its cameras, else estimated from it).
        renderer: a renderer entry-point name or a built renderer (a name's scenes are moved to the CPU when it is
            ``cpu`` or ``torch``).
        out_dir: when given, write :data:`EVAL_FILES` there (refused when it is not empty, unless ``force``), after
            every figure is computed; a failed write removes what this call wrote.
        layers: the edit's layer files, in order (applied to ``original`` they give ``edited``): the regions of
            the ``preservation`` figures (:mod:`gaussedit.evaluation.preservation`); without them ``roi`` is the
            region; with neither there are none.
        run_layer: a layer file to use as ``layers`` when neither ``layers`` nor ``roi`` is given and it was made
            on ``original`` and gives ``edited`` (``gaussedit eval`` passes the run folder's own); else ignored.
        turntable_frames, turntable_size: frames (>= 1) and pixels (>= 8) of ``turntable.gif`` (the edited scene on
            the same orbit, ``360 / turntable_frames`` degrees per frame).

    Returns:
        The report (JSON-ready; what ``eval.json`` holds): ``clip_directional`` and ``dino`` (per view and mean,
        also ×100), ``preservation`` (PSNR and SSIM outside the edited regions, or null), ``views``, ``encoders`` (names and fingerprints), ``prompts``, ``reference``, the scenes'
        ``original``/``edited`` paths and fingerprints, and ``files`` written (empty without ``out_dir``).

    Raises:
        GaussEditError: any bad input (missing or unreadable scene, bad ROI, unreadable reference image, unknown
            encoder, a [dino] encoder with text, bad view counts or sizes, a non-empty ``out_dir``); nothing is
            written then.
    """
    from gaussedit.cameras.orbit import UP_AXES, orbit_views
    from gaussedit.registry import Registry
    from gaussedit.scene.stats import robust_bounds

    prompt_original = _check_prompt(prompt_original, "prompt_original (--prompt-original)")
    prompt_edit = _check_prompt(prompt_edit, "prompt_edit (--prompt-edit)")
    checks = ((views, 1, "views (--views)"), (size, 8, "size (--size)"), (turntable_frames, 1, "turntable_frames"),
              (turntable_size, 8, "turntable_size"))  # fmt: skip
    for value, minimum, flag in checks:
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise ConfigError(f"{flag} is {value!r}; expected an integer >= {minimum}")
    if up_axis != "auto" and up_axis not in UP_AXES:
        raise ConfigError(f"--up {up_axis!r} is not valid; expected auto or one of {', '.join(UP_AXES)}")
    out = check_eval_out_dir(out_dir, force=force) if out_dir is not None else None

    # everything the user can get wrong is checked before any rendering
    roi_center, roi_radius = roi_orbit(roi) if roi is not None else (None, None)
    encs = load_encoders(encoders)
    from gaussedit.io.layer_file import load_layer

    loaded_layers = [(os.fspath(p), load_layer(p)) for p in layers or ()]
    ref_path: str | None = None
    if reference is None:
        ref_images = None
    elif isinstance(reference, Tensor):
        ref_images = _reference_tensor(reference)
    else:
        ref_path = os.fspath(reference)
        ref_images = load_reference_image(reference)
    orig_scene, orig_path = _scene(original, "original")
    edit_scene, edit_path = _scene(edited, "edited")
    fingerprints = (_scene_fingerprint(orig_scene), _scene_fingerprint(edit_scene))
    if not loaded_layers and roi is None and run_layer is not None:
        loaded_layers = _run_layer(run_layer, *fingerprints)
    regions = None  # the edited regions, for the preservation figures (docs/evaluation.md)
    if loaded_layers or roi is not None:
        from gaussedit.evaluation.preservation import regions_from_layers, regions_from_roi

        regions = (regions_from_layers(loaded_layers, orig_scene, edit_scene) if loaded_layers
                   else regions_from_roi(roi, orig_scene, edit_scene, "roi"))  # fmt: skip
    up_source = "given"
    if up_axis == "auto":  # the original scene's, as edit, render and ui find it
        from gaussedit.io.scene_source import detect_scene_up

        up = detect_scene_up(None if isinstance(original, Gaussians) else original, orig_scene)
        up_axis, up_source = up.axis, up.source
        logger.info("up axis %s", up.describe())
    if isinstance(renderer, str):
        renderer_name = renderer
        render_impl = Registry().create("renderer", renderer)
        if renderer in ("cpu", "torch"):
            orig_scene, edit_scene = orig_scene.to("cpu"), edit_scene.to("cpu")
    else:
        renderer_name, render_impl = type(renderer).__name__, renderer

    if center is not None:
        orbit_center, source = torch.as_tensor(center, dtype=torch.float64).reshape(-1), "given"
    elif roi_center is not None:
        orbit_center, source = roi_center, "roi"
    else:
        bounds_center, extent = robust_bounds(orig_scene)
        orbit_center, source = bounds_center.to(torch.float64), "original-bounds"
    if orbit_center.shape != (3,) or not torch.isfinite(orbit_center).all():
        raise ConfigError(f"orbit centre {orbit_center.tolist()} is not three finite numbers")
    if radius is not None:
        orbit_radius = float(radius)
    elif roi_radius is not None:
        orbit_radius = roi_radius
    else:
        _, extent = robust_bounds(orig_scene)
        orbit_radius = BOUNDS_RADIUS_FACTOR * float(extent.double().norm())
    if not (math.isfinite(orbit_radius) and orbit_radius > 0):
        raise GaussEditError(f"orbit radius is {orbit_radius:g} (the original scene has no extent?); pass --roi "
                             "SPEC to centre the views on a region")  # fmt: skip

    def orbit(n: int, px: int) -> Cameras:
        return orbit_views(
            n, center=orbit_center.to(orig_scene.dtype), radius=orbit_radius, elevation_deg=elevation_deg,
            fov_deg=fov_deg, width=px, height=px, up_axis=up_axis,
        )  # fmt: skip

    cameras = orbit(views, size)
    logger.info("rendering %d views of both scenes at %dx%d (orbit centre %s, radius %.4g, %s)", views, size, size,
                [round(v, 4) for v in orbit_center.tolist()], orbit_radius, source)  # fmt: skip
    orig_images = render_views(render_impl, orig_scene, cameras)
    edit_images = render_views(render_impl, edit_scene, cameras)

    preserved = None
    if regions:
        from gaussedit.evaluation.preservation import preservation

        preserved = preservation(render_impl, orig_scene, edit_scene, cameras, regions, orig_images, edit_images)
        outside = preserved["outside"]
        logger.info("outside the edited regions: PSNR %s dB, SSIM %s", outside["psnr_db"] if outside["mse"] else "inf",
                    outside["ssim"])  # fmt: skip

    text = encs.clip.embed_texts([prompt_original, prompt_edit])
    clip = clip_directional_similarity(orig_images, edit_images, text[0], text[1], encs.clip)
    dino = dino_similarity(edit_images, ref_images if ref_images is not None else orig_images, encs.dino)
    if clip.zero_text_delta:
        logger.warning("the two prompts embed alike with %s; CLIP directional similarity is undefined", encs.clip.name)
    elif clip.zero_image_delta:
        logger.warning("%d of %d views render alike (zero image direction); their CLIP directional similarity is "
                       "undefined", len(clip.zero_image_delta_views), views)  # fmt: skip

    report: dict[str, Any] = {
        "format": REPORT_FORMAT,
        "original": {"path": orig_path, "fingerprint": fingerprints[0], "gaussians": len(orig_scene)},
        "edited": {"path": edit_path, "fingerprint": fingerprints[1], "gaussians": len(edit_scene)},
        "prompts": {"original": prompt_original, "edit": prompt_edit},
        "reference": _describe_reference(ref_path, ref_images),
        "views": {
            "count": views,
            "size": size,
            "azimuths_deg": [360.0 * i / views for i in range(views)],
            "elevation_deg": float(elevation_deg),
            "fov_deg": float(fov_deg),
            "up_axis": up_axis,
            "up_from": up_source,
            "center": orbit_center.tolist(),
            "radius": orbit_radius,
            "orbit_from": source,
            "roi": roi if roi is None or isinstance(roi, (str, Mapping)) else str(roi),
            "background": list(BACKGROUND),
            "renderer": renderer_name,
        },
        "encoders": encs.describe(),
        "clip_directional": clip.as_dict(),
        "dino": dino.as_dict(),
        "preservation": preserved,
        "files": [],
    }
    logger.info("CLIP directional similarity %s, DINO similarity %s", _fmt(clip.mean), _fmt(dino.mean))
    if out is None:
        return report

    frames = render_views(render_impl, edit_scene, orbit(turntable_frames, turntable_size))
    report["files"] = list(EVAL_FILES)
    report["turntable"] = {"frames": turntable_frames, "size": turntable_size, "frame_ms": TURNTABLE_MS}
    payloads = {
        "eval.json": (json.dumps(report, indent=2, allow_nan=False) + "\n").encode(),
        "contact_sheet.png": png_bytes(contact_sheet(orig_images, edit_images)),
        "turntable.gif": gif_bytes(frames),
    }
    _write_outputs(out, payloads)
    logger.info("wrote %s to %s", ", ".join(EVAL_FILES), out)
    return report


def _describe_reference(path: str | None, images: Tensor | None) -> dict[str, Any]:
    """The report's ``reference``: the image file's path and SHA-256 (of the decoded float32 pixels for a tensor)."""
    if images is None:
        return {"kind": "original-views", "path": None, "fingerprint": None}
    if path is not None:
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    else:
        digest = hashlib.sha256(images.contiguous().numpy().tobytes()).hexdigest()
    return {"kind": "image", "path": path, "fingerprint": digest, "images": int(images.shape[0]),
            "size": [int(images.shape[2]), int(images.shape[1])]}  # fmt: skip


def _fmt(value: float | None) -> str:
    return "undefined" if value is None else f"{value:.4f} (x100: {100 * value:.2f})"
