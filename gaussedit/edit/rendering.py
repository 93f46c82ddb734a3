"""How the edit engine renders: the step's main render, the frozen rows, and G_n's context render.

A global step renders G_all = G_n ⊕ G_e (G_n first). G_n is constant, so the engine tells the renderer that its
rows need no gradients (``frozen_rows=len(G_n)``, passed only to a renderer that declares the ``"frozen_rows"``
capability, :func:`~gaussedit.protocols.renderer_capabilities`: third-party renderers keep working unchanged). When
the step's guidance asks for renders of G_n alone (``background_images``/``background_depths``,
:data:`~gaussedit.protocols.RENDERED_CONTEXT_KEYS`), a renderer with the ``"prefix_render"`` capability (every
:class:`~gaussedit.render.core.TileRasterizer`) makes both renders from one projection of G_n; other renderers get
a second ``rasterize`` call for G_n. Every path gives the same bytes.

``StepRenderer.path`` selects the path (kept so that ``benchmarks/edit.py`` can measure the gain in one run):

* ``"fused"`` (default): the above;
* ``"separate"``: the path before issue 14: no ``frozen_rows``, and G_n rendered in a call of its own.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.contracts import check_render_output, component_boundary
from gaussedit.errors import ConfigError
from gaussedit.protocols import (
    FROZEN_ROWS,
    PREFIX_RENDER,
    RENDERED_CONTEXT_KEYS,
    GuidanceContext,
    renderer_capabilities,
)
from gaussedit.run.interrupts import PhaseTimer

if TYPE_CHECKING:
    from gaussedit.edit.config import EditConfig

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


def scene_context(renders: Tensor, alphas: Tensor) -> GuidanceContext:
    """The context keys of G_n's RGB+ED render: its colours, and its expected depth (0 where G_n covers under
    half a pixel)."""
    depth = torch.where(alphas > 0.5, renders[..., 3:4], torch.zeros_like(alphas))
    return {"background_images": renders[..., :3].contiguous(), "background_depths": depth}


class StepRenderer:
    """The edit's renders (see the module docstring) with one renderer, background, SH degree and phase timer.

    Args:
        renderer: the run's :class:`~gaussedit.protocols.Renderer` (``.renderer`` may be swapped later; its
            capabilities are read again for a new object).
        background: (D,) colour behind every render unless a call gives its own.
        sh_degree: the scene's SH degree (None: plain colours).
        timer: where G_n's share of a fused render is booked (``loop_context``).
        path: ``"fused"`` or ``"separate"`` (:data:`RENDER_PATHS`).
        name: the renderer's entry-point name, blamed when its output breaks the Renderer contract
            (:func:`gaussedit.contracts.check_render_output`).
    """

    def __init__(self, renderer: Any, background: Tensor, sh_degree: int | None, timer: PhaseTimer,
                 path: str = "fused", name: str = "renderer") -> None:  # fmt: skip
        self.renderer, self.background, self.sh_degree, self.timer = renderer, background, sh_degree, timer
        self.path, self.name = path, name

    @property
    def path(self) -> str:
        return self._path

    @path.setter
    def path(self, value: str) -> None:
        if value not in RENDER_PATHS:
            raise ConfigError(f"render path {value!r} is unknown; use one of {', '.join(RENDER_PATHS)}")
        self._path = value

    def capabilities(self) -> tuple[bool, bool]:
        """(takes ``frozen_rows``, has ``rasterize_with_prefix``) of the renderer, as it declares them."""
        declared = renderer_capabilities(self.renderer)
        return FROZEN_ROWS in declared, PREFIX_RENDER in declared

    def _arguments(self, parts: list[dict[str, Tensor]], cameras: Cameras, background: Tensor | None):
        act = parts[0] if len(parts) == 1 else {k: torch.cat([p[k] for p in parts]) for k in parts[0]}
        bg = self.background if background is None else background
        device, dtype = act["means"].device, act["means"].dtype
        args = (act["means"], act["quats"], act["scales"], act["opacities"], act["colors"],
                cameras.viewmats.to(device, dtype), cameras.Ks.to(device, dtype), cameras.width,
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
        """Render the concatenation of activated parts (:meth:`~gaussedit.scene.gaussians.Gaussians.render_inputs`)
        over a solid background; ``frozen_rows`` reaches the renderer only on the fused path and when it declares
        the capability. Returns renders (C, H, W, 3 or 4) and alphas (C, H, W, 1)."""
        args, bgs = self._arguments(parts, cameras, background)
        extra = {}
        if frozen_rows and self.path == "fused" and self.capabilities()[0]:
            extra["frozen_rows"] = int(frozen_rows)
        out = self.renderer.rasterize(
            *args, sh_degree=self.sh_degree, backgrounds=bgs, render_mode=render_mode, **extra
        )
        renders, alphas, _ = self._checked(out, cameras, render_mode, args[0].dtype)
        return renders, alphas

    def _checked(self, out: Any, cameras: Cameras, render_mode: str, dtype: torch.dtype) -> tuple:
        channels = 3 * ("RGB" in render_mode) + ("D" in render_mode)
        with component_boundary("renderer", self.name):
            return check_render_output(out, len(cameras), cameras.height, cameras.width, channels, dtype)

    def step(
        self, mode: str, cameras: Cameras, scene_renders: bool, edited: dict[str, Tensor], untouched: dict[str, Tensor]
    ) -> tuple[Tensor, tuple[Tensor, Tensor] | None]:
        """The step's images (B, H, W, 3), differentiable in G_e, and, when ``scene_renders`` and the renderer
        can share the projection, G_n's RGB+ED render and alphas (else None: the caller renders G_n itself).

        Args:
            edited, untouched: activated G_e (with gradients) and G_n (detached), as ``render_inputs()`` gives.

        The time of G_n's own work goes to the timer's ``loop_context`` phase."""
        if mode == "local":
            return self.rasterize([edited], cameras)[0][..., :3], None
        parts, k = [untouched, edited], int(untouched["means"].shape[0])
        if not (scene_renders and self.path == "fused" and self.capabilities()[1] and k > 0):
            return self.rasterize(parts, cameras, frozen_rows=k)[0][..., :3], None
        args, bgs = self._arguments(parts, cameras, None)
        main, prefix = self.renderer.rasterize_with_prefix(
            *args, frozen_rows=k, sh_degree=self.sh_degree, backgrounds=bgs, render_mode="RGB",
            prefix_backgrounds=bgs, prefix_render_mode=SCENE_RENDER_MODE,
        )  # fmt: skip
        renders, _, _ = self._checked(main, cameras, "RGB", args[0].dtype)
        g_n, alphas, meta = self._checked(prefix, cameras, SCENE_RENDER_MODE, args[0].dtype)
        seconds = float(meta.get("seconds", 0.0))
        self.timer.seconds["loop_render"] -= seconds  # counted by the caller's loop_render timer
        self.timer.seconds["loop_context"] += seconds
        return renders[..., :3], (g_n, alphas)

    def scene_renders(self, cameras: Cameras, untouched: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
        """G_n alone (activated, ``untouched``) in RGB+ED over the background, without gradients (its own call)."""
        with torch.no_grad():
            return self.rasterize([untouched], cameras, render_mode=SCENE_RENDER_MODE)
