"""Stage 3 of GaussEdit: texture refinement against SDEdit targets (``docs/refine.md``).

SDS leaves coloured noise on the edited object. This stage removes it:

1. **cameras**: ``refine.views`` training cameras and ``refine.heldout_views`` held-out ones around the ROI, from
   the edit's view sampler (each set from its own seeded stream);
2. **targets** I_d: the refiner (``[refiner]``, SDEdit by default) denoises renders of the edited object from
   those cameras at ``refine.strength``, with the local prompt (and the edit's concept) and the scene context;
3. **reconstruction**: ``refine.iterations`` Adam steps on a batch of views with
   L_rec = (1 − λ) L1 + λ (1 − SSIM) (:mod:`gaussedit.refine.losses`);
4. **iterative dataset update** (Instruct-NeRF2NeRF): every ``refresh_every`` steps, ``refresh_count`` targets
   (drawn by the step's generator) are made again from the current renders.

Two routes:

* ``gaussians``: optimise G_e's ``refine.attributes`` (colours by default, so the shape cannot change); the output
  stays a splat scene;
* ``mesh`` (the paper's): extract G_e as a mesh (:func:`gaussedit.mesh.extract_mesh`), rasterize it once per
  camera with fixed geometry (face ids and barycentrics, :mod:`gaussedit.mesh.raster`) and optimise its vertex
  colours or a UV atlas texture; writes ``edited_mesh.<format>``.

Each step k draws from its own generator seeded from (seed, stream, k), so a run resumed from a refinement
checkpoint (which stores the stage, the step, the targets, the parameters and their Adam state) gives the same
bytes as one that ran straight through.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.contracts import check_refined_images, component_boundary
from gaussedit.errors import ConfigError
from gaussedit.refine.losses import l1_distance, reconstruction_loss
from gaussedit.run import checkpoint as ckpt
from gaussedit.run.numerics import NumericalGuard, describe_component
from gaussedit.run.optim import LR_KEYS, LearningRates, adam_state, load_adam_state, named_adam
from gaussedit.run.progress import LoopProgress
from gaussedit.run.streams import make_generator

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext

logger = logging.getLogger(__name__)

STREAM_REFINE_VIEWS = 10
STREAM_REFINE_HELDOUT = 11
STREAM_REFINE_TARGETS = 12
STREAM_REFINE_STEP = 13
_PREFIX = "refine_"  # checkpoint names are "adam/<group>/<key>": no slash inside a group name


@dataclass
class RefineConfig:
    """Stage 3, texture refinement (``docs/refine.md``): targets I_d from the refiner (SDEdit) of renders of the
    edited object, then reconstruction against them with (1 − λ) L1 + λ (1 − SSIM).

    Attributes:
        iterations: refinement steps (the paper: 0-200); 0 turns the stage off.
        route: ``"gaussians"`` (optimise G_e's colours; the output stays a splat scene) or ``"mesh"`` (extract the
            edited part as a mesh and optimise its vertex colours or UV texture; writes ``edited_mesh.<format>``).
        views: refinement cameras (from the view sampler, around the ROI), each with a target.
        heldout_views: further cameras with targets, never trained on: the report's held-out figures.
        batch_size: views per step.
        strength: SDEdit strength (noise level) of the targets; None: the refiner's own default.
        resolution: (width, height) of the refinement renders; None: ``edit.resolution``.
        refresh_every: iterative dataset update (Instruct-NeRF2NeRF): every K steps, re-make ``refresh_count``
            targets from the current renders; 0 keeps the first targets.
        refresh_count: targets refreshed each time.
        ssim_weight: λ of the D-SSIM term.
        attributes: G_e fields optimised by the ``gaussians`` route.
        lr: Adam learning rates of the ``gaussians`` route, per attribute (the paper's stage-2 values by default).
        mesh_resolution: density-grid resolution of the ``mesh`` route's extraction.
        mesh_faces: simplify the mesh to about this many faces (None: as extracted).
        texture: ``"vertex"`` (vertex colours) or ``"uv"`` (a per-face atlas texture of ``texture_size``²).
        texture_size: atlas side in pixels.
        mesh_lr: Adam learning rate of the vertex colours / texture.
        checkpoint_every: write a checkpoint every K refinement steps (0: only at the end).
        format: mesh file format of the ``mesh`` route.
    """

    __pydantic_config__ = {"extra": "forbid"}

    iterations: int = 0
    route: Literal["gaussians", "mesh"] = "gaussians"
    views: int = 16
    heldout_views: int = 4
    batch_size: int = 4
    strength: float | None = None
    resolution: tuple[int, int] | None = None
    refresh_every: int = 10
    refresh_count: int = 4
    ssim_weight: float = 0.2
    attributes: list[str] = field(default_factory=lambda: ["sh_dc", "sh_rest"])
    lr: LearningRates = field(default_factory=LearningRates)
    mesh_resolution: int = 128
    mesh_faces: int | None = None
    texture: Literal["vertex", "uv"] = "vertex"
    texture_size: int = 256
    mesh_lr: float = 0.01
    checkpoint_every: int = 50
    format: Literal["glb", "obj", "ply"] = "glb"


class RefineStage:
    """The refinement stage of one edit (see the module docstring).

    Args:
        ctx: the edit's run context (its renderer, G_e, cameras, prompts, scene context and refiner).
        resume: a refinement checkpoint to continue from, or None to start the stage.
    """

    name = "refine"

    def __init__(self, ctx: "EditContext", resume: ckpt.CheckpointData | None = None) -> None:
        self.ctx = ctx
        self.config = ctx.config.refine
        if ctx.refiner is None:
            raise ConfigError('refine.iterations needs a [refiner] section (e.g. name = "sdedit")')
        cfg = ctx.config
        width, height = self.config.resolution or cfg.edit.resolution
        self.cameras = self._cameras(self.config.views, STREAM_REFINE_VIEWS, width, height)
        self.heldout = (
            self._cameras(self.config.heldout_views, STREAM_REFINE_HELDOUT, width, height)
            if self.config.heldout_views
            else None
        )
        self.strength = self.config.strength
        if self.strength is None:  # the refiner's own default (Refiner.refine takes a float)
            self.strength = getattr(getattr(ctx.refiner, "config", None), "strength", None)
        if self.strength is None:
            raise ConfigError("set refine.strength: the refiner has no default strength")
        t0 = time.perf_counter()
        self.numerics = _refine_guard(cfg)
        self.step = 0
        self.history: dict[str, list[float]] = {"step": [], "loss": []}
        self.mesh: Any = None
        if self.config.route == "mesh":
            self._setup_mesh(resume)
        else:
            self._setup_gaussians()
        if resume is None:
            g = make_generator(cfg.seed, STREAM_REFINE_TARGETS)
            with torch.no_grad():
                self.targets = self.make_targets(self.render_all(self.cameras, initial=True), self.cameras, g)
                self.heldout_targets = None
                if self.heldout is not None:
                    renders = self.render_all(self.heldout, initial=True)
                    self.heldout_targets = self.make_targets(renders, self.heldout, g)
            self.figures = self._figures("before")
        else:
            self._restore(resume)
        ctx.timer.seconds["refine_setup"] += time.perf_counter() - t0

    # ------------------------------------------------------------------ set-up
    def _cameras(self, n: int, stream: int, width: int, height: int) -> Cameras:
        ctx = self.ctx
        scale = ctx.roi.radius_scale * ctx.config.edit.views.local_radius_factor
        g = make_generator(ctx.config.seed, stream)
        cams = ctx.view_sampler.sample(n, center=ctx.roi.center.to(ctx.dtype), radius_scale=scale, generator=g)
        return cams.resized(width, height) if (cams.width, cams.height) != (width, height) else cams

    def _setup_gaussians(self) -> None:
        ctx = self.ctx
        lr = self.config.lr
        self.attributes = [a for a in self.config.attributes if ctx.params[a].numel() > 0]
        self.optimizer = named_adam(ctx.params, {a: getattr(lr, LR_KEYS[a]) for a in self.attributes})

    def _setup_mesh(self, resume: ckpt.CheckpointData | None) -> None:
        from gaussedit.mesh.extract import extract_mesh
        from gaussedit.mesh.raster import uv_atlas

        ctx = self.ctx
        if resume is not None:
            import trimesh

            vertices = resume.buffers[_PREFIX + "mesh_vertices"].numpy()
            faces = resume.buffers[_PREFIX + "mesh_faces"].numpy()
            self.mesh = trimesh.Trimesh(vertices, faces, process=False)
        else:
            self.mesh = extract_mesh(
                ctx.edited(), resolution=self.config.mesh_resolution, target_faces=self.config.mesh_faces
            )
        self.vertices = torch.as_tensor(self.mesh.vertices, dtype=torch.float32)
        self.faces = torch.as_tensor(self.mesh.faces, dtype=torch.int64)
        self.vertex_colors = torch.as_tensor(self.mesh.visual.vertex_colors[:, :3], dtype=torch.float32) / 255.0
        self.uvs = None
        colors = self.vertex_colors
        if self.config.texture == "uv":  # a per-face atlas, starting from the mean colour (targets bring detail)
            self.uvs = uv_atlas(self.faces, texture_size=self.config.texture_size).face_uvs
            size = self.config.texture_size
            colors = self.vertex_colors.mean(dim=0).expand(size, size, 3).contiguous()
        self.color = colors.clone().requires_grad_(True)
        self.optimizer = named_adam({"color": self.color}, {"color": self.config.mesh_lr}, eps=1e-8)  # torch's ε
        self._fragments: dict[int, Any] = {}

    # ------------------------------------------------------------------ rendering
    def _mesh_fragments(self, cameras: Cameras, key: int) -> list[Any]:
        from gaussedit.mesh.raster import rasterize_mesh

        if key not in self._fragments:  # geometry is fixed: rasterize once per camera set
            self._fragments[key] = [
                rasterize_mesh(self.vertices, self.faces, cameras[i : i + 1]) for i in range(len(cameras))
            ]
        return self._fragments[key]

    def render(self, cameras: Cameras, index: Tensor, *, key: int = 0, initial: bool = False) -> Tensor:
        """(b, H, W, 3) renders of the views ``index`` of a camera set, differentiable w.r.t. the parameters.

        ``initial`` renders the mesh route with the extracted vertex colours (the first targets' input)."""
        ctx = self.ctx
        if self.config.route == "gaussians":
            from gaussedit.scene.gaussians import Gaussians

            fields = {k: (v if k in self.attributes else v.detach()) for k, v in ctx.params.items()}
            renders, _ = ctx.rasterize([Gaussians(**fields).render_inputs()], cameras[index])
            return renders[..., :3]
        from gaussedit.mesh.raster import shade_texture, shade_vertex_colors

        fragments = self._mesh_fragments(cameras, key)
        background = ctx.background.to(torch.float32)
        outs = []
        for i in index.tolist():
            if initial:
                outs.append(shade_vertex_colors(fragments[i], self.vertex_colors, background))
            elif self.uvs is None:
                outs.append(shade_vertex_colors(fragments[i], self.color, background))
            else:
                outs.append(shade_texture(fragments[i], self.uvs, self.color, background))
        return torch.cat(outs).clamp(0.0, 1.0)

    def render_all(self, cameras: Cameras, *, initial: bool = False) -> Tensor:
        """All views of a camera set, no gradient, in chunks of the batch size."""
        key = 0 if cameras is self.cameras else 1
        chunk = self.config.batch_size
        with torch.no_grad():
            return torch.cat([
                self.render(cameras, torch.arange(i, min(i + chunk, len(cameras))), key=key, initial=initial)
                for i in range(0, len(cameras), chunk)
            ])  # fmt: skip

    def make_targets(self, renders: Tensor, cameras: Cameras, generator: torch.Generator) -> Tensor:
        """SDEdit targets I_d of (n, H, W, 3) renders (chunks of the batch size, draws in order from ``generator``)."""
        ctx = self.ctx
        chunk = self.config.batch_size
        strength = self.strength
        outs = []
        for i in range(0, len(cameras), chunk):
            cams, images = cameras[i : i + chunk], renders[i : i + chunk].detach()
            with component_boundary("refiner", ctx.config.refiner.name):
                refined = ctx.refiner.refine(images, ctx.prompts.local, cams, strength=float(strength),
                                             generator=generator, context=ctx.context_for("local", cams))  # fmt: skip
                outs.append(check_refined_images(refined, images))
            refiner = describe_component("refiner", ctx.config.refiner)
            self.numerics.check_values(self.step, "targets", outs[-1], refiner)
        return torch.cat(outs)

    # ------------------------------------------------------------------ the loop
    def _trained(self) -> dict[str, Tensor]:
        """The tensors this stage optimises: G_e's refined attributes, or the mesh colours."""
        if self.config.route == "mesh":
            return {"color": self.color}
        return {a: self.ctx.params[a] for a in self.attributes}

    def iteration(self, k: int) -> float:
        """Refinement step ``k`` (0-based); returns its loss."""
        g = make_generator(self.ctx.config.seed, STREAM_REFINE_STEP, k)
        c = self.config
        if c.refresh_every and k > 0 and k % c.refresh_every == 0 and c.refresh_count:
            index = torch.randperm(len(self.cameras), generator=g)[: c.refresh_count]
            with torch.no_grad():
                renders = torch.cat([self.render(self.cameras, index[j : j + 1]) for j in range(len(index))])
                self.targets[index] = self.make_targets(renders, self.cameras[index], g)
        batch = torch.randint(0, len(self.cameras), (min(c.batch_size, len(self.cameras)),), generator=g)
        loss = reconstruction_loss(self.render(self.cameras, batch), self.targets[batch], c.ssim_weight)
        self.numerics.check_losses(k + 1, {"loss_reconstruction": loss}, "reconstruction")
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        trained = self._trained()
        self.numerics.check_gradients(k + 1, trained)
        self.optimizer.step()
        self.numerics.check_parameters(k + 1, trained)
        if self.config.route == "mesh":
            with torch.no_grad():
                self.color.clamp_(0.0, 1.0)
        self.step = k + 1
        value = float(loss.detach())
        self.history["step"].append(self.step)
        self.history["loss"].append(value)
        return value

    def run(self, guard: Any) -> None:
        """Run the remaining refinement steps (checkpoints every ``refine.checkpoint_every``).

        Raises:
            KeyboardInterrupt: on Ctrl-C, after writing a checkpoint (the engine turns it into EditInterrupted).
        """
        ctx, c = self.ctx, self.config
        t0 = time.perf_counter()
        bar = LoopProgress(c.iterations, start=self.step, enabled=ctx.show_progress,
                           log_every=ctx.config.edit.log_every, stage="refine")  # fmt: skip
        with bar:
            for k in range(self.step, c.iterations):
                if guard.requested:
                    raise KeyboardInterrupt
                loss = self.iteration(k)
                bar.update(self.step, loss, self.config.route, "")
                if c.checkpoint_every and self.step % c.checkpoint_every == 0 and self.step < c.iterations:
                    self.save_checkpoint()
        ctx.timer.seconds["refine"] += time.perf_counter() - t0
        self.figures.update(self._figures("after"))
        self.save_checkpoint()

    # ------------------------------------------------------------------ figures and outputs
    def _figures(self, when: str) -> dict[str, float]:
        out = {f"train_l1_{when}": l1_distance(self.render_all(self.cameras), self.targets)}
        if self.heldout is not None and self.heldout_targets is not None:
            out[f"heldout_l1_{when}"] = l1_distance(self.render_all(self.heldout), self.heldout_targets)
        return out

    def baked_mesh(self) -> Any:
        """The mesh route's refined mesh as a trimesh (vertex colours, or the UV texture)."""
        import numpy as np
        import trimesh

        from gaussedit.mesh.raster import textured_mesh

        if self.uvs is not None:
            return textured_mesh(self.vertices, self.faces, self.uvs, self.color.detach())
        rgb = (self.color.detach().clamp(0, 1).numpy() * 255 + 0.5).astype(np.uint8)
        rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, np.uint8)], axis=1)
        return trimesh.Trimesh(self.mesh.vertices, self.mesh.faces, vertex_colors=rgba, process=False)

    def report(self) -> dict[str, Any]:
        c = self.config
        out: dict[str, Any] = {
            "route": c.route, "iterations": c.iterations, "views": c.views, "heldout_views": c.heldout_views,
            "strength": self.strength, "ssim_weight": c.ssim_weight, "refresh_every": c.refresh_every,
            "loss_curve": self.history, **self.figures,
        }  # fmt: skip
        if self.mesh is not None:
            out["mesh"] = {
                "vertices": int(self.vertices.shape[0]),
                "faces": int(self.faces.shape[0]),
                "texture": c.texture,
            }
        return out

    # ------------------------------------------------------------------ checkpoints
    def checkpoint_data(self) -> ckpt.CheckpointData:
        ctx = self.ctx
        optimizer = adam_state(self.optimizer, _PREFIX)
        buffers = {_PREFIX + "targets": self.targets.detach().clone()}
        if self.heldout_targets is not None:
            buffers[_PREFIX + "heldout_targets"] = self.heldout_targets.detach().clone()
        if self.config.route == "mesh":
            buffers[_PREFIX + "color"] = self.color.detach().clone()
            buffers[_PREFIX + "mesh_vertices"] = torch.as_tensor(self.mesh.vertices, dtype=torch.float64)
            buffers[_PREFIX + "mesh_faces"] = torch.as_tensor(self.mesh.faces, dtype=torch.int64)
        state = ctx.checkpoint_state() | {
            "stage": self.name, "optimize_step": ctx.step, "refine_step": self.step,
            "refine_history": self.history, "refine_figures": self.figures,
        }  # fmt: skip
        return ckpt.CheckpointData(ctx.step + ctx.stage_offset + self.step, ctx.edited(), optimizer, buffers, state)

    def save_checkpoint(self) -> Path | None:
        """Write a refinement checkpoint (no-op without a run folder)."""
        return self.ctx.write_checkpoint(self.checkpoint_data()) if self.ctx.out_dir is not None else None

    def _restore(self, data: ckpt.CheckpointData) -> None:
        state = data.state
        self.step = int(state["refine_step"])
        self.history = {k: list(v) for k, v in state.get("refine_history", {"step": [], "loss": []}).items()}
        self.figures = dict(state.get("refine_figures", {}))
        self.targets = data.buffers[_PREFIX + "targets"].clone()
        self.heldout_targets = data.buffers.get(_PREFIX + "heldout_targets")
        if self.config.route == "mesh":
            with torch.no_grad():
                self.color.copy_(data.buffers[_PREFIX + "color"])
        load_adam_state(self.optimizer, data.optimizer, _PREFIX)
        logger.info("resuming refinement at step %d of %d", self.step, self.config.iterations)


def _refine_guard(config: Any) -> NumericalGuard:
    """The numerical guard of stage 3 for an edit pipeline ``config``."""
    lr_keys = {name: f"refine.lr.{key}" for name, key in LR_KEYS.items()} | {"color": "refine.mesh_lr"}
    return NumericalGuard("stage 3 (refinement)", describe_component("renderer", config.renderer),
                          {"reconstruction": "the reconstruction loss (L1 + D-SSIM)"}, lr_keys)  # fmt: skip
