"""One resolution truth for SDS: the render resolution of a step is the model's input resolution.

``edit.resolution`` (``edit.regularizer.resolution`` for the regulariser's steps) is the SDS resolution. A model
whose config has a ``resolution`` field that defaults to None ("from the export": ``sd-onnx``, ``mvdream-onnx``)
and that the pipeline leaves unset is built at that resolution, so lowering ``edit.resolution`` lowers the
UNet's and the VAE's cost with it (before, the renders were resized up to the export's 512² and nothing got
cheaper). A model that runs at another resolution anyway (set in its ``model_params``, or fixed by the model)
gets one warning when the run starts that says what the mismatch costs and how to align the two. (Mock models
have fixed resolutions by design and get none.)

(width, height) in ``edit.*``; (height, width) in a model's ``resolution``, as in its config.
"""

from __future__ import annotations

import dataclasses
import logging
from typing import Any, Mapping

from gaussedit.registry import Registry

logger = logging.getLogger(__name__)


def _model_config_class(registry: Registry, params: Mapping[str, Any]) -> Any:
    name = params.get("model")
    if not isinstance(name, str):
        return None
    try:
        return registry.spec("model", name).config
    except Exception:  # an unknown model is reported by the build itself, with its own message
        return None


def resolution_from_pipeline(registry: Registry, params: Mapping[str, Any]) -> bool:
    """Whether the guidance's model is one whose resolution the pipeline sets (a ``resolution`` field that
    defaults to None, "from the export"); mock models with a fixed resolution are not."""
    config = _model_config_class(registry, params)
    if config is None or not dataclasses.is_dataclass(config):
        return False
    fields = {f.name: f for f in dataclasses.fields(config)}
    field = fields.get("resolution")
    return field is not None and field.default is None


def follows_render_resolution(registry: Registry, params: Mapping[str, Any]) -> bool:
    """Whether the guidance's model takes its resolution from the renders (see the module docstring): one whose
    resolution the pipeline sets, left unset in its ``model_params``."""
    model_params = params.get("model_params")
    if not isinstance(model_params, Mapping) or "resolution" in model_params:
        return False
    return resolution_from_pipeline(registry, params)


def with_render_resolution(registry: Registry, params: Mapping[str, Any], width_height: tuple[int, int]) -> dict[str, Any]:
    """The guidance's parameters with the model's resolution set to the render resolution when it follows it."""
    out = dict(params)
    if follows_render_resolution(registry, params):
        out["model_params"] = {**params["model_params"], "resolution": [int(width_height[1]), int(width_height[0])]}
    return out


def mismatch_warning(where: str, guidance: Any, width_height: tuple[int, int], key: str) -> str | None:
    """The warning when ``guidance``'s model runs at another resolution than its renders (None when they agree).

    The engine calls it only for models whose resolution the pipeline sets (:func:`resolution_from_pipeline`)
    and logs the message when the run starts, after every input check (so a refusal stays the only line)."""
    model = getattr(guidance, "model", None)
    resolution = getattr(model, "resolution", None)
    if resolution is None:
        return None
    h, w = int(resolution[0]), int(resolution[1])
    rw, rh = int(width_height[0]), int(width_height[1])
    if (w, h) == (rw, rh):
        return None
    ratio = (w * h) / max(rw * rh, 1)
    if ratio > 1:
        cost = (f"every step pays for {w}x{h} in the model ({ratio:.1f}x the pixels of the renders) and the model "
                f"sees no detail finer than {rw}x{rh}")  # fmt: skip
    else:
        cost = f"the renders are downsampled {1 / ratio:.1f}x before the model sees them (their detail is lost)"
    message = (
        f"{where}: renders of {rw}x{rh} ({key}) are resized to {getattr(model, 'name', 'the model')}'s {w}x{h}: "
        f"{cost}; set {key} = [{w}, {h}], or {where}.model_params.resolution = [{rh}, {rw}]"
    )
    return message
