"""The protocols every component implements. This module is the bottom of the architecture: it imports nothing
from gaussedit but the data types, and everything else (engine, plugins, CLI) is written against it.

Each protocol is small on purpose. A plugin implements one and exports a :class:`~gaussedit.registry.ComponentSpec`
under the matching entry-point group (see ``docs/plugins.md``):

=====================  ==========================  ===========================================================
protocol               entry-point group            what it does
=====================  ==========================  ===========================================================
:class:`Renderer`      ``gaussedit.renderers``      Gaussians + cameras -> images (gsplat ``rasterization()``)
:class:`Guidance`      ``gaussedit.guidance``       rendered images + prompt -> loss terms (e.g. SDS)
:class:`DiffusionModel` ``gaussedit.models``        denoiser (+ text encoder, + latent codec) used by SDS
:class:`Sampler`       ``gaussedit.samplers``       noise schedule, timestep sampling, reverse step
:class:`Refiner`       ``gaussedit.refiners``       img2img refinement of rendered views
:class:`ViewSampler`   ``gaussedit.view_samplers``  random training cameras around a centre
:class:`Encoder`       ``gaussedit.encoders``       image/text embeddings for metrics (CLIP, DINOv2)
:class:`Stage`         ``gaussedit.stages``         one step of a run's sequence, on a :class:`RunContext`
=====================  ==========================  ===========================================================

Conventions shared by all of them: images are (B, H, W, 3) float in [0, 1] (channel last, like gsplat's
renders); cameras are :class:`~gaussedit.cameras.Cameras` (OpenCV, world-to-camera); quaternions are wxyz;
renderers take *activated* scales and opacities (like gsplat), while :class:`~gaussedit.scene.Gaussians` stores
log-scales and opacity logits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, TypedDict, runtime_checkable

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError

if TYPE_CHECKING:
    from gaussedit.concepts.concept import Concept, ConceptTrainingParts
    from gaussedit.scene.gaussians import Gaussians

RENDER_MODES = ("RGB", "D", "ED", "RGB+D", "RGB+ED")

SCENE_CONTEXT_KEYS: dict[str, str] = {
    "object_center": "(3,) float tensor: centre of the edit's region of interest (ROI), world coordinates",
    "object_half_extents": "(3,) float tensor: the ROI's half sizes along its own axes (scene units)",
    "object_rotation": "(3, 3) float tensor: the ROI's local-to-world rotation; its columns are the ROI's local "
    "x, y, z axes in world coordinates (identity for an axis-aligned box or a sphere)",
    "up_axis": 'str: the world up axis of the view samplers ("+z", "-z", "+y", "-y", "+x" or "-x"); '
    "elevations are measured from the plane normal to it",
    "iteration": "int: the 0-based iteration of the edit loop (for guidance terms with weight schedules)",
    "background_color": "(3,) float tensor in [0, 1]: the solid background behind the renders; local steps, and "
    "global steps without edit.scene_context (mocks)",
    "background_images": "(B, H, W, 3) float tensor in [0, 1]: global steps with edit.scene_context, for a "
    "guidance or model whose context_keys name it: renders of the untouched Gaussians alone from the same cameras "
    "(mocks)",
    "background_depths": "(B, H, W, 1) float tensor: their expected depth, 0 where they cover under half a pixel "
    "(mocks)",
}
"""The keys of the ``context`` dict the edit engine passes to :class:`Guidance` and on to :class:`Denoiser`.

The first four are the **scene frame**, present on every step: camera-conditioned models use it to express the
cameras relative to the object (e.g. an MVDream plugin measures azimuth and elevation around ``object_center``
with ``up_axis`` as up). The ``background_*`` keys are scene facts for the mock denoisers, which composite their
target over them; they are rendered only for a guidance (or model) that names them in ``context_keys``
(:data:`RENDERED_CONTEXT_KEYS`). Per-sample tensors keep the batch size B (classifier-free guidance
doubles the denoiser's batch; a model that uses them tiles them). Consumers must skip keys they do not know and
must not assume every value is a tensor (``up_axis`` is a string).
"""


class GuidanceContext(TypedDict, total=False):
    """The typed form of the ``context`` dict (:data:`SCENE_CONTEXT_KEYS` documents each key). The scene frame
    (``object_center``, ``object_half_extents``, ``object_rotation``, ``up_axis``) is on every step; the others
    where :data:`SCENE_CONTEXT_KEYS` says. Consumers read it like any dict and skip keys they do not know."""

    object_center: Tensor
    object_half_extents: Tensor
    object_rotation: Tensor
    up_axis: str
    iteration: int
    background_color: Tensor
    background_images: Tensor
    background_depths: Tensor


RENDERED_CONTEXT_KEYS = ("background_images", "background_depths")
"""Context keys that cost a render (of the untouched Gaussians, no grad; composited from the step's projection of
them where the renderer has ``rasterize_with_prefix``) on every global step: given only to a guidance or model that
asks for them in its ``context_keys``."""


FROZEN_ROWS = "frozen_rows"
"""Renderer capability: :meth:`Renderer.rasterize` takes ``frozen_rows`` (see :class:`Renderer`)."""

PREFIX_RENDER = "prefix_render"
"""Renderer capability: the renderer has ``rasterize_with_prefix`` (see :class:`Renderer`)."""

MASK_WEIGHTS = "mask_weights"
"""Renderer capability: the renderer has ``mask_weights`` (see :class:`Renderer`)."""

RENDERER_CAPABILITIES = (FROZEN_ROWS, PREFIX_RENDER, MASK_WEIGHTS)
"""The optional extras a renderer may declare in its ``capabilities`` attribute."""


def renderer_capabilities(renderer: Any) -> frozenset[str]:
    """The known capabilities ``renderer`` declares (its ``capabilities`` attribute, a set of
    :data:`RENDERER_CAPABILITIES`; none when absent). ``prefix_render`` and ``mask_weights`` count only with a
    callable method of that name."""
    declared = frozenset(getattr(renderer, "capabilities", ()) or ()) & frozenset(RENDERER_CAPABILITIES)
    for capability, method in ((PREFIX_RENDER, "rasterize_with_prefix"), (MASK_WEIGHTS, "mask_weights")):
        if capability in declared and not callable(getattr(renderer, method, None)):
            declared -= {capability}
    return declared


@runtime_checkable
class Renderer(Protocol):
    """A differentiable Gaussian rasterizer with gsplat 1.5's ``rasterization()`` arguments and conventions.

    Three optional extras let a renderer save work (docs/renderers.md). A renderer declares the ones it has in a
    ``capabilities`` attribute (a set of :data:`RENDERER_CAPABILITIES`; read by :func:`renderer_capabilities`); a
    renderer without it keeps working unchanged, and every :class:`~gaussedit.render.core.TileRasterizer`
    declares all three:

    * ``frozen_rows: int = 0``, an extra keyword of :meth:`rasterize`: the first K of the N Gaussians need no
      gradients (the edit engine's untouched part, placed first on global steps). A renderer may skip their
      gradient work and leave their gradients zero or absent; renders and the other rows' gradients must not
      change. Declared by ``"frozen_rows"`` in ``capabilities``; the engine passes it to no other renderer.
    * ``rasterize_with_prefix(means, ..., height, *, frozen_rows, <rasterize's keywords>, prefix_backgrounds=None,
      prefix_render_mode="RGB+ED")``: returns ``((renders, alphas, meta), (prefix_renders, prefix_alphas,
      prefix_meta))``, the render of all N with ``frozen_rows`` and the render without gradients of the first
      ``frozen_rows`` alone in their own mode and backgrounds, from one projection of those rows; each must
      equal what its own :meth:`rasterize` call gives. Declared by ``"prefix_render"``; without it the engine
      makes the two calls.
    * ``mask_weights(means, quats, scales, opacities, viewmats, Ks, width, height, masks, *, near_plane=0.01,
      far_plane=1e10, eps2d=0.3)`` with ``masks`` (C, H, W) float32 in [0, 1]: returns ``(weights, meta)``,
      ``weights`` (C, N, 2) float64, each Gaussian's blending weight ``alpha T`` summed over a camera's pixels
      times the mask and times one minus the mask (what :meth:`rasterize`'s colours are blended with), and
      ``meta`` holding that projection's ``conics`` (C, N, 3), ``means2d`` (C, N, 2) and ``radii`` (C, N, 2).
      No autograd. Declared by ``"mask_weights"``; without it mask lifting
      (:mod:`gaussedit.render.mask_lifting`) gets the weights as a colour gradient of :meth:`rasterize`.
    """

    def rasterize(
        self,
        means: Tensor,
        quats: Tensor,
        scales: Tensor,
        opacities: Tensor,
        colors: Tensor,
        viewmats: Tensor,
        Ks: Tensor,
        width: int,
        height: int,
        *,
        sh_degree: int | None = None,
        backgrounds: Tensor | None = None,
        render_mode: str = "RGB",
        near_plane: float = 0.01,
        far_plane: float = 1e10,
        eps2d: float = 0.3,
    ) -> tuple[Tensor, Tensor, dict[str, Any]]:
        """Render N Gaussians into C cameras.

        Args:
            means: (N, 3) world-space centres.
            quats: (N, 4) wxyz rotations, normalised by the renderer.
            scales: (N, 3) linear standard deviations (``exp`` of log-scales).
            opacities: (N,) opacities in [0, 1] (``sigmoid`` of logits).
            colors: (N, D) colours, or (N, K, 3) SH coefficients when ``sh_degree`` is given
                (K >= (sh_degree + 1)², DC first; colour = ``max(sum_k c_k Y_k(dir) + 0.5, 0)``).
            viewmats: (C, 4, 4) world-to-camera, OpenCV axes.
            Ks: (C, 3, 3) pinhole intrinsics.
            width, height: image size in pixels.
            sh_degree: SH degree to evaluate, or None when ``colors`` are plain colours.
            backgrounds: (C, D) colour composited behind the Gaussians, or None for black.
            render_mode: "RGB", "D" (accumulated depth), "ED" (expected depth), "RGB+D" or "RGB+ED".
            near_plane, far_plane: depth range; Gaussians outside are culled.
            eps2d: low-pass dilation added to the projected 2D covariance diagonal (pixels²).
            frozen_rows: optional extra keyword, not in the signature above (see the class docstring): the first
                K Gaussians need no gradients; renderers that do not know it may leave it out.

        Returns:
            renders: (C, H, W, D') colours (and depth as the last channel for the +D modes).
            alphas: (C, H, W, 1) accumulated opacity.
            meta: implementation-specific extras (e.g. ``radii`` (C, N, 2), ``means2d`` (C, N, 2)).
        """
        ...


@dataclass
class Prompt:
    """What a guidance is asked to make the render look like.

    ``text`` is the full prompt ("a V* horse stands on a stone"); ``negative`` the negative prompt. A guidance
    that understands concept tokens sees them in ``text``; the category-guided regulariser gets a prompt with
    the token replaced by the category word.
    """

    text: str
    negative: str = ""


@runtime_checkable
class Guidance(Protocol):
    """Turns rendered images into loss terms that pull them towards a prompt.

    Attributes:
        multiview: True when the guidance uses the camera poses (an MVDream-like model); the engine then passes
            cameras of one consistent batch, and may choose to alternate this guidance with a single-view one.
        frames: optional (read with ``getattr(guidance, "frames", 1)``): the number of consecutive images that
            form one sample of the underlying model (MVDream: 4 views of one object); the engine refuses a batch
            size that is not a multiple of it.
        context_keys: optional (read with ``getattr(guidance, "context_keys", ())``): the costly context keys the
            guidance reads (:data:`RENDERED_CONTEXT_KEYS`); the engine renders the untouched Gaussians for a
            global step only when its guidance names one. The scene frame and ``background_color`` are always
            passed.
    """

    multiview: bool

    def __call__(
        self,
        images: Tensor,
        prompt: Prompt,
        cameras: Cameras,
        *,
        timestep_range: tuple[float, float],
        generator: torch.Generator,
        context: GuidanceContext | None = None,
    ) -> dict[str, Tensor]:
        """Loss terms for a batch of renders.

        Args:
            images: (B, H, W, 3) float in [0, 1], differentiable.
            prompt: the prompt for this batch.
            cameras: the B cameras the images were rendered from.
            timestep_range: (lo, hi) fractions of the model's training timesteps to sample from.
            generator: seeded generator; the only source of randomness.
            context: scene facts (keys in :data:`SCENE_CONTEXT_KEYS`): the scene frame (ROI centre, half
                extents, rotation, up axis), which camera-conditioned models use to express the cameras relative
                to the object, and the mocks' backgrounds. Unknown keys must be ignored.

        Returns:
            A dict of scalar tensors. Keys starting with ``loss_`` are summed (with config weights) into the
            optimised loss; other keys are logged.
        """
        ...


@runtime_checkable
class TextEncoder(Protocol):
    """Prompt text -> conditioning tensor."""

    def encode(self, texts: list[str]) -> Tensor:
        """(B, ...) float conditioning for B prompts; the empty string is the unconditional prompt."""
        ...


@runtime_checkable
class ImageCodec(Protocol):
    """Images <-> latents (a VAE). A pixel-space model has none."""

    def encode(self, images: Tensor) -> Tensor:
        """(B, 3, H, W) in [-1, 1] -> (B, c, h, w) scaled latents."""
        ...

    def decode(self, latents: Tensor) -> Tensor:
        """(B, c, h, w) scaled latents -> (B, 3, H, W) in [-1, 1]."""
        ...


@runtime_checkable
class SceneAdaptiveCodec(Protocol):
    """An optional codec capability: fit something to the scene before the loop (e.g. distil a tiny encoder).

    The edit engine calls ``adapt_to_scene`` once at the start of every run and resume (after the components are
    built, before the first step), with renders of the input scene from seeded views; a codec that caches what
    it fitted by ``scene_key`` makes a resumed run read the same weights, so a resume stays byte-exact.
    """

    def adapt_to_scene(self, images: Tensor, scene_key: str) -> dict[str, Any]:
        """(N, 3, H, W) renders in [-1, 1] at the model's resolution; ``scene_key``: a digest of those renders.
        Returns JSON-able figures for ``report.json`` (under ``adaptation``)."""
        ...


@runtime_checkable
class Denoiser(Protocol):
    """The noise-prediction network of a diffusion model."""

    def predict_noise(
        self,
        noisy: Tensor,
        timesteps: Tensor,
        conditioning: Tensor,
        *,
        cameras: Cameras | None = None,
        context: GuidanceContext | None = None,
    ) -> Tensor:
        """ε-prediction.

        Args:
            noisy: (B, c, h, w) noisy latents or images x_t.
            timesteps: (B,) int64 training timesteps in [0, num_train_timesteps).
            conditioning: (B, ...) output of the model's :class:`TextEncoder`.
            cameras: the B cameras, for camera-conditioned (multi-view) models.
            context: the guidance's scene facts, unchanged (:data:`SCENE_CONTEXT_KEYS`): camera-conditioned
                models use the scene frame (``object_center``, ``object_rotation``, ``up_axis``) to express the
                cameras relative to the object; the ``background_*`` keys are for the mocks. Per-sample tensors
                have the guidance's batch size, which divides B.

        Returns:
            (B, c, h, w) predicted noise ε.
        """
        ...


@runtime_checkable
class ConceptSupport(Protocol):
    """How a model takes personalised concept tokens (:mod:`gaussedit.concepts`); optional for model plugins."""

    def apply(self, model: "DiffusionModel", concept: "Concept") -> "DiffusionModel":
        """A new model that knows ``concept.token`` (tokenizer and embedding table) and uses its attention weights;
        prompts without the token must give bit-identical conditioning."""
        ...

    def training_parts(self, model: "DiffusionModel", token: str, rows: int) -> "ConceptTrainingParts":
        """Differentiable pieces for learning a concept with ``rows`` embedding rows under ``token``."""
        ...


@dataclass
class DiffusionModel:
    """A diffusion model as SDS and SDEdit see it: what every model plugin (mock, ONNX, torch) builds.

    Attributes:
        denoiser: the ε-prediction network.
        text_encoder: prompt encoder.
        codec: latent codec (VAE) or None for pixel-space models.
        resolution: (H, W) the model expects its *images* at; renders are resized to it.
        num_train_timesteps: length of the training noise schedule (1000 for Stable Diffusion).
        schedule: keyword arguments of :class:`gaussedit.samplers.NoiseSchedule` matching the model's training
            (beta range and spacing).
        multiview: camera-conditioned (MVDream-like).
        name: for logs and run reports.
        frames: number of consecutive images that form one sample and share one timestep (MVDream: 4 views of
            one object); SDS needs a batch that is a multiple of it. 1 for single-image models.
        fingerprint: identifies the base weights (e.g. a hash of the export's files); concepts record it.
        concepts: the model's :class:`ConceptSupport`, or None when it takes no concept tokens.
        concept: the concept applied to this instance (None for a base model).
        context_keys: the costly context keys the denoiser reads (:data:`RENDERED_CONTEXT_KEYS`; the mocks that
            composite over the untouched scene); empty for real models, which then cost no extra render.
    """

    denoiser: Denoiser
    text_encoder: TextEncoder
    codec: ImageCodec | None = None
    resolution: tuple[int, int] = (64, 64)
    num_train_timesteps: int = 1000
    schedule: dict[str, Any] = field(default_factory=dict)
    multiview: bool = False
    name: str = "model"
    frames: int = 1
    fingerprint: str = ""
    concepts: ConceptSupport | None = field(default=None, repr=False)
    concept: "Concept | None" = field(default=None, repr=False)
    context_keys: tuple[str, ...] = ()

    def with_concept(self, concept: "Concept") -> "DiffusionModel":
        """A new model that understands ``concept.token`` (see :class:`ConceptSupport`).

        Raises:
            ConfigError: the model takes no concept tokens, or the concept was learned on another model.
        """
        if self.concepts is None:
            raise ConfigError(f"model {self.name!r} does not support concept tokens; use a model that does "
                              "(sd-onnx, a torch-module model, mock-concept)")  # fmt: skip
        concept.check_base(self.fingerprint, self.name)
        return self.concepts.apply(self, concept)


@dataclass
class SamplerOutput:
    """Result of one reverse step: ``prev_sample`` is x_{t-1}, ``pred_original_sample`` the x_0 estimate."""

    prev_sample: Tensor
    pred_original_sample: Tensor


@runtime_checkable
class Sampler(Protocol):
    """A diffusers-style scheduler: a noise schedule plus a reverse ``step``. It knows nothing about the model."""

    num_train_timesteps: int
    alphas_cumprod: Tensor  # (T,) float64 ᾱ_t

    def add_noise(self, original: Tensor, noise: Tensor, timesteps: Tensor) -> Tensor:
        """x_t = sqrt(ᾱ_t) x_0 + sqrt(1 − ᾱ_t) ε, timesteps (B,) int64."""
        ...

    def set_timesteps(self, num_inference_steps: int, *, strength: float = 1.0) -> Tensor:
        """Prepare a descending inference schedule; return the (S,) int64 timesteps to visit. ``strength`` < 1
        keeps only the last fraction of the schedule (SDEdit/img2img)."""
        ...

    def step(
        self, model_output: Tensor, timestep: int, sample: Tensor, *, generator: torch.Generator | None = None
    ) -> SamplerOutput:
        """One reverse step from x_t (``sample``) given the ε-prediction ``model_output``."""
        ...


@runtime_checkable
class Refiner(Protocol):
    """Img2img refinement of rendered views (GaussEdit stage 3, SDEdit-style: noise the renders part of the way,
    then denoise them towards the prompt). The core one is :class:`gaussedit.refine.sdedit.SDEditRefiner`.

    Attributes (optional, read with ``getattr``):
        frames: consecutive images per sample of the underlying model (MVDream: 4); the batch must be a multiple.
        multiview: True when the refiner uses the camera poses.
    """

    def refine(
        self,
        images: Tensor,
        prompt: Prompt,
        cameras: Cameras,
        *,
        strength: float,
        generator: torch.Generator,
        context: GuidanceContext | None = None,
    ) -> Tensor:
        """Refined versions of a batch of renders.

        Args:
            images: (B, H, W, 3) float renders in [0, 1] (channel last); they need no gradient.
            prompt: what the refined images should show (``negative`` is the unconditional prompt).
            cameras: the B cameras the images were rendered from.
            strength: noise level in (0, 1]: the fraction of the denoising schedule that is run (0 would return
                the input, 1 starts from pure noise).
            generator: seeded generator; the only source of randomness (same seed, same bytes).
            context: scene facts (keys in :data:`SCENE_CONTEXT_KEYS`), as :class:`Guidance` and
                :class:`Denoiser` get them: the scene frame and the mocks' ROI and backgrounds. Unknown keys must
                be ignored.

        Returns:
            (B, H, W, 3) float refined images in [0, 1], same size, dtype and device as ``images``, no gradient.
        """
        ...


@runtime_checkable
class Encoder(Protocol):
    """An image (and optionally text) embedding model for evaluation metrics (CLIP, DINOv2); entry-point group
    ``gaussedit.encoders``.

    Preprocessing (resize, centre crop, normalisation) is the encoder's own. CLIP-like encoders embed images and
    texts into one space; image-only encoders (DINO) have ``has_text = False`` and raise on :meth:`embed_texts`.

    Attributes:
        name: for reports ("clip-onnx:clip-vit-b32").
        fingerprint: identifies the weights (reports record it).
        has_text: whether :meth:`embed_texts` is available.
    """

    name: str
    fingerprint: str
    has_text: bool

    def embed_images(self, images: Tensor) -> Tensor:
        """(B, H, W, 3) float in [0, 1] -> (B, D) float32 embeddings (not normalised), no gradient."""
        ...

    def embed_texts(self, texts: list[str]) -> Tensor:
        """B texts -> (B, D) float32 embeddings in the image space (not normalised), no gradient."""
        ...


@runtime_checkable
class ViewSampler(Protocol):
    """Random training cameras."""

    def sample(
        self, batch: int, *, center: Tensor, radius_scale: float, generator: torch.Generator
    ) -> Cameras:
        """``batch`` cameras looking at ``center`` (3,), distances scaled by ``radius_scale`` (scene units)."""
        ...


@dataclass
class StageState:
    """What a :class:`Stage` needs to continue where it stopped: its progress, tensors and JSON-ready facts.

    Attributes:
        step: units of work done (the stage's own count; checkpoint files are numbered by the run's total).
        tensors: named tensors (stored in the checkpoint as ``buffers/stage/<stage name>/<name>``).
        data: JSON-ready values (numbers, strings, lists, dicts).
    """

    step: int = 0
    tensors: dict[str, Tensor] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)


@runtime_checkable
class RunContext(Protocol):
    """What a :class:`Stage` may read and change of the run it is part of.

    Attributes:
        seed: the run's seed (draw from :meth:`generator`, never from global state).
        device, dtype: where the scene's tensors live.
        renderer: the run's :class:`Renderer`.
        view_sampler: the run's :class:`ViewSampler` (training views around the ROI).
        roi_center: (3,) the ROI's centre; ``roi_radius``: its bounding radius (scene units).
        up_axis: the scene's up axis ("+z", "-y", ...).
        out_dir: the run folder, or None for an in-memory run.
    """

    seed: int
    device: torch.device
    dtype: torch.dtype
    renderer: Any
    view_sampler: Any
    roi_center: Tensor
    roi_radius: float
    up_axis: str
    out_dir: Any

    def edited(self) -> "Gaussians":
        """A detached copy of the edited Gaussians G_e as they are now."""
        ...

    def set_edited(self, gaussians: "Gaussians") -> None:
        """Replace G_e (any count; the untouched Gaussians G_n stay as they are)."""
        ...

    def untouched(self) -> "Gaussians":
        """The untouched Gaussians G_n (constant through the run)."""
        ...

    def render(self, gaussians: "Gaussians", cameras: Cameras) -> tuple[Tensor, Tensor]:
        """(C, H, W, 3) renders and (C, H, W, 1) alphas of ``gaussians`` over the edit background, no gradient."""
        ...

    def generator(self, *keys: int) -> torch.Generator:
        """A generator seeded from the run's seed, this stage and ``keys`` (the same keys give the same draws,
        also after a resume)."""
        ...

    def checkpoint(self, state: StageState) -> Any:
        """Write a checkpoint that resumes this stage at ``state`` (a no-op without a run folder); the path or
        None."""
        ...

    def should_stop(self) -> bool:
        """True once the user asked the run to stop (Ctrl-C): return from :meth:`Stage.run` at once, with
        :meth:`Stage.state` describing where it stopped; the run then checkpoints it and stops."""
        ...


@runtime_checkable
class Stage(Protocol):
    """One step of a run's sequence (``[stages] order``), between or after the built-in ``initialize``,
    ``optimize`` (the adaptive global-local SDS loop) and ``refine`` (texture refinement).

    A stage gets its config from ``[stages.<name>]`` through its :class:`~gaussedit.registry.ComponentSpec`
    (kind ``"stage"``). The run calls :meth:`restore` (when resuming inside this stage) then :meth:`run` once.
    """

    def run(self, context: RunContext) -> None:
        """Do the stage's work on ``context`` (check :meth:`RunContext.should_stop` between units of work)."""
        ...

    def state(self) -> StageState:
        """Where the stage is now (called for every checkpoint the run writes during or after it)."""
        ...

    def restore(self, state: StageState) -> None:
        """Continue from ``state`` (a checkpoint's), before :meth:`run`."""
        ...

    def report(self) -> dict[str, Any]:
        """JSON-ready facts for ``report.json``'s ``stages`` section."""
        ...

