"""How the edit engine renders: the step's main render, the frozen rows, and G_n's context render.

A global step renders G_all = G_n ⊕ G_e (G_n first). G_n is constant, so the engine tells the renderer that its
rows need no gradients (``frozen_rows=len(G_n)``, passed only to a renderer whose ``rasterize`` declares that
keyword: third-party renderers keep working unchanged). When the step's guidance asks for renders of G_n alone
(``background_images``/``background_depths``, :data:`~gaussedit.protocols.RENDERED_CONTEXT_KEYS`), a renderer
with ``rasterize_with_prefix`` (every :class:`~gaussedit.render.core.TileRasterizer`) makes both renders from one
projection of G_n; other renderers get a second ``rasterize`` call for G_n. Every path gives the same bytes.

``StepRenderer.path`` selects the path (kept so that ``benchmarks/edit.py`` can measure the gain in one run):

* ``"fused"`` (default): the above;
* ``"separate"``: the path before issue 14: no ``frozen_rows``, and G_n rendered in a call of its own.
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError
from gaussedit.protocols import RENDERED_CONTEXT_KEYS

if TYPE_CHECKING:
    from gaussedit.edit.config import EditConfig
    from gaussedit.edit.engine import EditEngine

RENDER_PATHS = ("fused", "separate")
"""The values of :attr:`StepRenderer.path`."""

SCENE_RENDER_MODE = "RGB+ED"
"""Render mode of G_n's context renders (colour and expected depth)."""


def wants_scene_renders(edit: EditConfig, mode: str, guidance: Any) -> bool:
    """Whether a step needs renders of G_n: a global step with ``edit.scene_context`` whose guidance names a
    rendered context key in its ``context_keys`` (any guidance when ``guidance`` is None)."""
    if mode == "local" or not edit.scene_context:
        return False
    return guidance is None or bool(set(getattr(guidance, "context_keys", ())) & set(RENDERED_CONTEXT_KEYS))


def scene_context(renders: Tensor, alphas: Tensor) -> dict[str, Tensor]:
    """The context keys of G_n's RGB+ED render: its colours, and its expected depth (0 where G_n covers under
    half a pixel)."""
    depth = torch.where(alphas > 0.5, renders[..., 3:4], torch.zeros_like(alphas))
    return {"background_images": renders[..., :3].contiguous(), "background_depths": depth}


def declares_keyword(fn: Any, name: str) -> bool:
    """Whether the callable ``fn`` names the keyword argument ``name`` in its signature (``**kwargs`` does not
    count: a wrapper that forwards everything may wrap a renderer that does not know it)."""
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False
    param = params.get(name)
    return param is not None and param.kind in (param.KEYWORD_ONLY, param.POSITIONAL_OR_KEYWORD)


class StepRenderer:
    """The engine's renders (see the module docstring); reads the renderer, background, SH degree, device and
    dtype from the engine at each call, so a renderer swapped in after construction is honoured."""

    def __init__(self, engine: EditEngine, path: str = "fused") -> None:
        self.engine = engine
        self.path = path
        self._caps: tuple[Any, bool, bool] | None = None

    @property
    def path(self) -> str:
        return self._path

    @path.setter
    def path(self, value: str) -> None:
        if value not in RENDER_PATHS:
            raise ConfigError(f"render path {value!r} is unknown; use one of {', '.join(RENDER_PATHS)}")
        self._path = value

    def capabilities(self) -> tuple[bool, bool]:
        """(takes ``frozen_rows``, has ``rasterize_with_prefix``) of the engine's renderer, checked once per
        renderer object."""
        renderer = self.engine.renderer
        if self._caps is None or self._caps[0] is not renderer:
            prefix = callable(getattr(renderer, "rasterize_with_prefix", None))
            self._caps = (renderer, declares_keyword(renderer.rasterize, "frozen_rows"), prefix)
        return self._caps[1], self._caps[2]

    def _arguments(self, parts: list[dict[str, Tensor]], cameras: Cameras, background: Tensor | None):
        e = self.engine
        act = parts[0] if len(parts) == 1 else {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        bg = e.background if background is None else background
        args = (act["means"], act["quats"], act["scales"], act["opacities"], act["colors"],
                cameras.viewmats.to(e.device, e.dtype), cameras.Ks.to(e.device, e.dtype), cameras.width,
                cameras.height)  # fmt: skip
        return args, bg.reshape(1, -1).expand(len(cameras), bg.numel()).contiguous()

    def rasterize(
        self,
        parts: list[dict[str, Tensor]],
        cameras: Cameras,
        *,
        render_mode: str = "RGB",
        background: Tensor | None = None,
        frozen_rows: int = 0,
    ) -> tuple[Tensor, Tensor]:
        """Render the concatenation of activated parts over a solid background; ``frozen_rows`` reaches the
        renderer only on the fused path and when it takes the keyword. Returns renders and alphas."""
        args, bgs = self._arguments(parts, cameras, background)
        extra = {}
        if frozen_rows and self.path == "fused" and self.capabilities()[0]:
            extra["frozen_rows"] = int(frozen_rows)
        renders, alphas, _ = self.engine.renderer.rasterize(
            *args, sh_degree=self.engine.sh_degree, backgrounds=bgs, render_mode=render_mode, **extra
        )
        return renders, alphas

    def step(self, mode: str, cameras: Cameras, scene_renders: bool) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """The step's images (B, H, W, 3), differentiable in G_e, and, when ``scene_renders`` and the renderer
        can share the projection, G_n's RGB+ED render and alphas (else None: the caller renders G_n itself).
        The time of G_n's own work goes to the engine's ``loop_context`` phase."""
        e = self.engine
        if mode == "local":
            return self.rasterize([e._edit_act()], cameras)[0][..., :3], None
        parts, k = [e._untouched_act, e._edit_act()], len(e.untouched)
        if not (scene_renders and self.path == "fused" and self.capabilities()[1] and k > 0):
            return self.rasterize(parts, cameras, frozen_rows=k)[0][..., :3], None
        args, bgs = self._arguments(parts, cameras, None)
        (renders, _, _), (g_n, alphas, meta) = e.renderer.rasterize_with_prefix(
            *args, frozen_rows=k, sh_degree=e.sh_degree, backgrounds=bgs, render_mode="RGB", prefix_backgrounds=bgs,
            prefix_render_mode=SCENE_RENDER_MODE,
        )  # fmt: skip
        seconds = float(meta.get("seconds", 0.0))
        e.timer.seconds["loop_render"] -= seconds  # counted by the caller's loop_render timer
        e.timer.seconds["loop_context"] += seconds
        return renders[..., :3], (g_n, alphas)

    def scene_renders(self, cameras: Cameras) -> tuple[Tensor, Tensor]:
        """G_n alone in RGB+ED over the edit background, without gradients (its own call)."""
        with torch.no_grad():
            return self.rasterize([self.engine._untouched_act], cameras, render_mode=SCENE_RENDER_MODE)
