"""Small, deterministic inputs for plugin tests: cameras, the demo scene, a tiny edit config, a scene context.

Everything here is seeded by its arguments and never touches the global torch RNG, so a test can compare bytes.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from functools import lru_cache
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at

logger = logging.getLogger(__name__)

TINY_RESOLUTION = 32
"""Render and model size (pixels) of :func:`tiny_edit_config`."""

DEFAULT_PROMPT = "a red sphere"
"""The prompt of :func:`tiny_edit_config` (the mocks understand its shape and colour words)."""


def make_cameras(
    n: int = 4,
    size: int = 32,
    seed: int = 0,
    *,
    center: Sequence[float] = (0.0, 0.0, 0.0),
    radius: float = 3.0,
    fov_deg: float = 50.0,
    dtype: torch.dtype = torch.float32,
) -> Cameras:
    """``n`` cameras of ``size`` x ``size`` pixels looking at ``center`` from a sphere of ``radius`` (+z up).

    Azimuths are evenly spaced (with a seeded offset), elevations seeded in [0, 40] degrees; the same arguments
    give the same bytes. The global RNG is not used.
    """
    if n < 1 or size < 1:
        raise ValueError(f"make_cameras needs n >= 1 and size >= 1, got n={n}, size={size}")
    g = torch.Generator().manual_seed(int(seed))
    offset = torch.rand((), generator=g, dtype=torch.float64) * (2 * torch.pi / n)
    azimuth = offset + torch.arange(n, dtype=torch.float64) * (2 * torch.pi / n)
    elevation = torch.deg2rad(torch.rand(n, generator=g, dtype=torch.float64) * 40.0)
    c = torch.tensor(center, dtype=torch.float64).reshape(1, 3)
    eyes = c + radius * torch.stack(
        [elevation.cos() * azimuth.cos(), elevation.cos() * azimuth.sin(), elevation.sin()], dim=1
    )
    viewmats = look_at(eyes, c.expand(n, 3)).to(dtype)
    Ks = intrinsics_from_fov(fov_deg, size, size, dtype=dtype).expand(n, 3, 3).clone()
    return Cameras(viewmats, Ks, size, size)


@lru_cache(maxsize=2)
def _demo_scene(small: bool) -> Any:
    from gaussedit.scene.procedural import cube_on_ground

    if small:
        return cube_on_ground(face_resolution=6, ground_spacing=0.25)
    return cube_on_ground()


def demo_scene(small: bool = True) -> Any:
    """The built-in demo scene (:func:`gaussedit.scene.procedural.cube_on_ground`), a
    :class:`~gaussedit.scene.procedural.ProceduralScene` with ``gaussians`` and ``roi_spec``.

    ``small=True`` gives 616 Gaussians (a 6 x 6 grid per cube face on a coarse ground), fast enough for unit
    tests; ``small=False`` the full demo. Built once per process (the result is shared: do not modify it).
    """
    return _demo_scene(bool(small))


TINY_OVERRIDES: dict[str, Any] = {
    "edit.resolution": [TINY_RESOLUTION, TINY_RESOLUTION],
    "edit.log_every": 0,
    "edit.preview.views": 2,
    "edit.preview.width": TINY_RESOLUTION,
    "edit.preview.height": TINY_RESOLUTION,
    "view_sampler.width": TINY_RESOLUTION,
    "view_sampler.height": TINY_RESOLUTION,
    "regularizer_views.width": TINY_RESOLUTION,
    "regularizer_views.height": TINY_RESOLUTION,
}
"""Keys :func:`tiny_edit_config` sets in every pipeline (where the parent table exists)."""

SHRINK_IF_PRESENT: dict[str, Any] = {"resolution": [TINY_RESOLUTION, TINY_RESOLUTION], "num_points": 1024}
"""Keys of ``guidance``/``regularizer``/``refiner`` ``model_params`` that are shrunk when the pipeline sets them."""


def _set(data: dict[str, Any], path: str, value: Any, *, create_leaf: bool = True) -> None:
    *parents, leaf = path.split(".")
    node: Any = data
    for i, key in enumerate(parents):
        if not isinstance(node, dict):
            return
        if key not in node:
            if i == 0:  # the component or section is absent from this pipeline: nothing to shrink
                return
            node[key] = {}
        node = node[key]
    if isinstance(node, dict) and (create_leaf or leaf in node):
        node[leaf] = value


def shrink_pipeline(data: dict[str, Any]) -> dict[str, Any]:
    """Make a pipeline mapping (TOML layout) tiny in place: 32-pixel renders and models, 1024-point mock targets,
    2 preview views, batches of 2 (unless the view sampler makes rings of views). Returns ``data``."""
    for path, value in TINY_OVERRIDES.items():
        _set(data, path, value)
    for section in ("guidance", "regularizer", "refiner"):
        for key, value in SHRINK_IF_PRESENT.items():
            _set(data, f"{section}.model_params.{key}", value, create_leaf=False)
    edit = data.get("edit")
    view_sampler = data.get("view_sampler") or {}
    if isinstance(edit, dict) and view_sampler.get("name") != "ring":
        edit["batch_size"] = min(int(edit.get("batch_size", 2)), 2)
    return data


def tiny_edit_mapping(pipeline: str = "mock", *overrides: str) -> tuple[dict[str, Any], str]:
    """The pipeline's mapping (TOML layout) made tiny by :func:`shrink_pipeline`, then ``overrides``
    (``--set KEY.PATH=VALUE`` strings) applied; and its label."""
    from gaussedit.config import apply_overrides, load_pipeline_mapping

    data, label = load_pipeline_mapping(pipeline)
    shrink_pipeline(data)
    return apply_overrides(data, list(overrides)), label


def tiny_edit_config(
    pipeline: str = "mock",
    *overrides: str,
    iterations: int = 4,
    prompt: str = DEFAULT_PROMPT,
    seed: int = 0,
    roi: str | None = None,
    mapping: Mapping[str, Any] | None = None,
) -> Any:
    """A validated :class:`~gaussedit.edit.EditPipelineConfig` of a built-in pipeline (or a pipeline file) made
    tiny, for the small :func:`demo_scene`: an in-memory ``EditEngine(demo_scene().gaussians, config).run()`` of
    the ``mock`` pipeline takes about a second.

    Args:
        pipeline: built-in pipeline name or ``.toml`` file.
        overrides: ``--set`` items applied after the shrinking (they win).
        iterations, prompt, seed: as the CLI flags.
        roi: ROI spec; default the small demo scene's.
        mapping: a pipeline mapping to use instead of reading ``pipeline`` (already shrunk, overrides not applied).
    """
    from gaussedit.config import apply_overrides
    from gaussedit.edit.config import edit_config_from_mapping, object_from_prompt

    if mapping is None:
        data, label = tiny_edit_mapping(pipeline, *overrides)
    else:
        data, label = apply_overrides(_deepcopy(mapping), list(overrides)), str(pipeline)
    data["roi"] = roi if roi is not None else demo_scene(small=True).roi_spec
    data.setdefault("prompt", {})["object"] = object_from_prompt(prompt)
    data["seed"] = int(seed)
    data.setdefault("edit", {})["iterations"] = int(iterations)
    return edit_config_from_mapping(data, label)


def _deepcopy(mapping: Mapping[str, Any]) -> dict[str, Any]:
    import copy

    return copy.deepcopy(dict(mapping))


def scene_context(
    batch: int,
    *,
    center: Sequence[float] = (0.0, 0.0, 0.0),
    half_extent: float = 0.6,
    dtype=torch.float32,
    size: int | tuple[int, int] | None = None,
) -> dict[str, Any]:
    """A ``context`` dict as the edit engine passes it: the scene frame (:data:`gaussedit.protocols.SCENE_CONTEXT_KEYS`),
    ``iteration`` 0 and a white ``background_color`` (a local step); with ``size``, also what a global step gives a
    guidance that names them in ``context_keys``: ``background_images`` (batch, H, W, 3) in [0, 1] (a seeded
    grey-green ground under a white sky) and ``background_depths`` (batch, H, W, 1), 0 on the sky; ``size`` is
    H = W or (H, W)."""
    context: dict[str, Any] = {
        "object_center": torch.tensor(center, dtype=dtype),
        "object_half_extents": torch.full((3,), float(half_extent), dtype=dtype),
        "object_rotation": torch.eye(3, dtype=dtype),
        "up_axis": "+z",
        "iteration": 0,
        "background_color": torch.ones(3, dtype=dtype),
    }
    if size is not None:
        h, w = (size, size) if isinstance(size, int) else size
        rows = torch.arange(h, dtype=dtype).view(1, h, 1, 1).expand(batch, h, w, 1)
        ground = rows >= h // 2
        g = torch.Generator().manual_seed(7)
        texture = 0.35 + 0.1 * torch.rand(batch, h, w, 3, generator=g, dtype=dtype)
        context["background_images"] = torch.where(ground, texture * torch.tensor([0.8, 1.0, 0.8], dtype=dtype),
                                                   torch.ones((), dtype=dtype))  # fmt: skip
        context["background_depths"] = torch.where(ground, 2.0 + rows / h, torch.zeros((), dtype=dtype))
    return context


def random_images(batch: int, size: int = 32, seed: int = 0, *, requires_grad: bool = False) -> Tensor:
    """(batch, size, size, 3) float32 images in [0, 1], seeded (global RNG untouched)."""
    g = torch.Generator().manual_seed(int(seed))
    images = torch.rand(batch, size, size, 3, generator=g)
    return images.requires_grad_(requires_grad)


def iter_tensors(value: Any) -> Iterable[Tensor]:
    """Every tensor in a nested value (dicts, lists, tuples, dataclass-like objects with ``__dict__``)."""
    if isinstance(value, Tensor):
        yield value
    elif isinstance(value, Mapping):
        for v in value.values():
            yield from iter_tensors(v)
    elif isinstance(value, (list, tuple)):
        for v in value:
            yield from iter_tensors(v)
