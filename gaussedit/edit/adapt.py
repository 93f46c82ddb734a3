"""Scene-adaptive codecs (:class:`~gaussedit.protocols.SceneAdaptiveCodec`) fitted before the loop.

A guidance whose model's codec has ``adapt_to_scene`` (e.g. ``sd-onnx`` with ``vae_gradient = "tiny"`` and no
tiny encoder given: it distils one from the model's own VAE) gets renders of the **input** scene (the edit has
not touched it yet) from :data:`ADAPT_VIEWS` seeded global-step cameras, resized to the model's resolution as
SDS resizes its renders. The scene key passed along is a digest of those renders, so a codec that caches what
it fitted finds it again for the same scene, views and resolution, and only then.
"""

from __future__ import annotations

import hashlib
import logging
from typing import TYPE_CHECKING, Any

import torch

from gaussedit.edit.views import step_cameras
from gaussedit.guidance.sds import images_to_model_input
from gaussedit.protocols import SceneAdaptiveCodec
from gaussedit.run.streams import STREAM_ADAPT, make_generator

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext

logger = logging.getLogger(__name__)

ADAPT_VIEWS = 8
"""Renders a scene-adaptive codec is fitted on (the last is held out for its agreement figures)."""


def adaptive_codecs(guidances: dict[str, Any]) -> dict[str, tuple[Any, SceneAdaptiveCodec]]:
    """role -> (model, codec) for each guidance whose model's codec is scene-adaptive."""
    found = {}
    for role, guidance in guidances.items():
        model = getattr(guidance, "model", None)
        codec = getattr(model, "codec", None)
        if isinstance(codec, SceneAdaptiveCodec):
            found[role] = (model, codec)
    return found


def adapt_codecs(ctx: "EditContext") -> dict[str, Any]:
    """Fit every scene-adaptive codec of the ctx's guidances; role -> the figures each returned."""
    codecs = adaptive_codecs({"guidance": ctx.guidance, "regularizer": ctx.regularizer})
    if not codecs:
        return {}
    generator = make_generator(ctx.config.seed, STREAM_ADAPT)
    cameras = []
    while sum(len(c) for c in cameras) < ADAPT_VIEWS:
        cameras.append(step_cameras(ctx, "global", generator))
    figures: dict[str, Any] = {}
    renders = torch.cat([ctx.render_views(ctx.input_scene, c)[0] for c in cameras])[:ADAPT_VIEWS]
    for role, (model, codec) in codecs.items():
        images = images_to_model_input(renders.to(torch.float32), tuple(model.resolution))
        key = hashlib.sha256(images.contiguous().numpy().tobytes()).hexdigest()[:20]
        logger.info("%s: fitting %s's codec to %d renders of the scene", role, model.name, len(images))
        figures[role] = codec.adapt_to_scene(images, key)
    return figures
