"""Deterministic mock diffusion models, public and documented (``docs/mock-denoisers.md``).

Entry points in ``gaussedit.models``:

=================  =====================================================================================
``mock-shape``     text-conditioned, 3D-consistent: the prompt's shape and colour, in the ROI, from each
                   sample's camera (:class:`~gaussedit.guidance.mock_shape.MockShapeDenoiser`, marker "none")
``mock-janus``     the same object plus a marker on whichever side faces each camera (Janus-prone)
``mock-multiview`` camera-conditioned twin (``multiview=True``): the marker on the ROI's +x side only
``mock-random``    seeded random network (+ optional random VAE), for shape/dtype/export tests
=================  =====================================================================================

Plugin authors can build them without a registry: :func:`build_shape_model` takes a renderer object,
:func:`build_random_model` nothing but its config.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from gaussedit.errors import ConfigError
from gaussedit.guidance.mock_random import (
    HashTokenizer,
    RandomCodec,
    RandomDenoiser,
    RandomEpsNet,
    RandomTextEmbedder,
    RandomTextEncoder,
    seeded_init_,
)
from gaussedit.guidance.mock_shape import (
    ALT_MARKER_RGB,
    MARKER_ANGLE_DEG,
    MARKER_RGB,
    MockShapeDenoiser,
    RegionOfInterest,
    TargetObject,
    marker_fraction,
    marker_rgb_for,
)
from gaussedit.guidance.mock_vocab import (
    CODE_DIM,
    CODE_LAYOUT,
    COLOURS,
    DEFAULT_RGB,
    DEFAULT_SHAPE,
    MESH_SUFFIXES,
    SHAPE_WORDS,
    SHAPES,
    MeshLibrary,
    MockTextEncoder,
    parse_prompt,
)
from gaussedit.protocols import RENDERED_CONTEXT_KEYS, DiffusionModel, Renderer
from gaussedit.registry.spec import BuildContext, ComponentSpec
from gaussedit.samplers.schedule import STABLE_DIFFUSION_SCHEDULE, NoiseSchedule

MOCK_SCHEDULE = {k: v for k, v in STABLE_DIFFUSION_SCHEDULE.items() if k != "num_train_timesteps"}
"""``DiffusionModel.schedule`` of every mock: Stable Diffusion's (scaled_linear, 0.00085 to 0.012, T = 1000)."""


def _resolution(value: object) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in value)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ConfigError(f"resolution is {value!r}; give [height, width] in pixels") from None
    if h <= 0 or w <= 0:
        raise ConfigError(f"resolution is {value!r}; both sizes must be positive")
    return h, w


def _check_frames(frames: int) -> None:
    if frames < 1:
        raise ConfigError(f"frames is {frames}; it must be at least 1 (views per sample of the model)")


@dataclass
class MockShapeConfig:
    """Config of ``mock-shape``, ``mock-janus`` and ``mock-multiview``.

    Attributes:
        resolution: (H, W) of the model's images; renders are resized to it by SDS.
        num_points: Gaussians in the target object.
        seed: surface-sampling seed.
        renderer: entry-point name (``gaussedit.renderers``) of the renderer drawing the target.
        point_scale: target Gaussian std relative to the mean point spacing.
        opacity: target Gaussian opacity.
        eps2d: low-pass dilation (pixels²) when drawing the target; 0 keeps its silhouette the mesh's (see
            :class:`~gaussedit.guidance.mock_shape.MockShapeDenoiser`; the ``mock`` pipeline sets 0).
        background_rgb: background when the call's context gives neither images nor a colour.
        marker_angle_deg: half-angle of the marker cap (janus / multiview).
        frames: ``DiffusionModel.frames``: consecutive views per sample sharing one SDS timestep (an MVDream-like
            model has 4); the images themselves are still denoised one by one.
    """

    resolution: tuple[int, int] = (64, 64)
    num_points: int = 4096
    seed: int = 0
    renderer: str = "torch"
    point_scale: float = 0.75
    opacity: float = 0.99
    eps2d: float = 0.3
    background_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    marker_angle_deg: float = MARKER_ANGLE_DEG
    frames: int = 1

    def __post_init__(self) -> None:
        self.resolution = _resolution(self.resolution)
        _check_frames(self.frames)
        self.background_rgb = tuple(float(v) for v in self.background_rgb)  # type: ignore[assignment]
        if len(self.background_rgb) != 3:
            raise ConfigError(f"background_rgb is {self.background_rgb!r}; give three values in [0, 1]")
        if self.num_points < 1:
            raise ConfigError(f"num_points is {self.num_points}; it must be positive")
        if not 0.0 < self.opacity < 1.0:
            raise ConfigError(f"opacity is {self.opacity}; it must be in (0, 1)")
        if not 0.0 < self.marker_angle_deg < 90.0:
            raise ConfigError(f"marker_angle_deg is {self.marker_angle_deg}; it must be in (0, 90)")


@dataclass
class MockRandomConfig:
    """Config of ``mock-random``.

    Attributes:
        seed: weight seed (same seed -> same network and outputs).
        channels: hidden width of the ε-net (and of the codec).
        num_blocks: residual conv blocks.
        latent: latent-space model with a random 8x VAE (4 latent channels) instead of pixel space.
        resolution: (H, W) of the model's images (multiples of 8 when ``latent``).
        text_dim: text embedding width D; max_tokens: sequence length L; vocab_size: hashed vocabulary.
        multiview: declare the model camera-conditioned (the net always takes the (B, 16) camera input).
        frames: ``DiffusionModel.frames``: consecutive views per sample sharing one SDS timestep.
    """

    seed: int = 0
    channels: int = 32
    num_blocks: int = 2
    latent: bool = False
    resolution: tuple[int, int] = (64, 64)
    text_dim: int = 32
    max_tokens: int = 77
    vocab_size: int = 1024
    multiview: bool = False
    frames: int = 1

    def __post_init__(self) -> None:
        self.resolution = _resolution(self.resolution)
        _check_frames(self.frames)
        if self.latent and (self.resolution[0] % 8 or self.resolution[1] % 8):
            raise ConfigError(f"resolution {self.resolution} is not a multiple of 8; the latent mock downsamples 8x")
        for name in ("channels", "text_dim", "max_tokens"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{name} is {getattr(self, name)}; it must be positive")
        if self.vocab_size < 2:
            raise ConfigError(f"vocab_size is {self.vocab_size}; it must be at least 2")


# ---------------------------------------------------------------------------------------------- factories
_MODES = {"mock-shape": "none", "mock-janus": "facing", "mock-multiview": "fixed"}


def build_shape_model(
    config: MockShapeConfig | None = None,
    renderer: Renderer | None = None,
    *,
    name: str = "mock-shape",
    device: torch.device | str = "cpu",
) -> DiffusionModel:
    """A 3D mock diffusion model without the registry.

    Args:
        config: the mock's parameters.
        renderer: the renderer drawing the target (required).
        name: "mock-shape", "mock-janus" or "mock-multiview" (picks the marker mode; multiview for the last).
        device: where the target Gaussians live.
    """
    if name not in _MODES:
        raise ValueError(f"unknown 3D mock {name!r}; expected one of {sorted(_MODES)}")
    if renderer is None:
        raise ValueError("build_shape_model needs a renderer")
    config = config or MockShapeConfig()
    meshes = MeshLibrary()
    schedule = NoiseSchedule(**STABLE_DIFFUSION_SCHEDULE)
    denoiser = MockShapeDenoiser(
        renderer,
        meshes,
        schedule,
        marker=_MODES[name],
        num_points=config.num_points,
        seed=config.seed,
        point_scale=config.point_scale,
        opacity=config.opacity,
        eps2d=config.eps2d,
        background_rgb=config.background_rgb,
        marker_angle_deg=config.marker_angle_deg,
        device=device,
    )
    return DiffusionModel(
        denoiser=denoiser,
        text_encoder=MockTextEncoder(meshes, device=device),
        codec=None,
        resolution=config.resolution,
        num_train_timesteps=schedule.num_train_timesteps,
        schedule=dict(MOCK_SCHEDULE),
        multiview=name == "mock-multiview",
        name=name,
        frames=int(config.frames),
        context_keys=RENDERED_CONTEXT_KEYS,  # the target is composited over the untouched scene
    )


def build_random_model(
    config: MockRandomConfig | None = None,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> DiffusionModel:
    """The seeded random-network mock: same config -> same weights, bit for bit (on one device)."""
    config = config or MockRandomConfig()
    generator = torch.Generator().manual_seed(int(config.seed))
    embedder = seeded_init_(RandomTextEmbedder(config.vocab_size, config.max_tokens, config.text_dim), generator)
    codec = seeded_init_(RandomCodec(channels=max(config.channels // 2, 1)), generator) if config.latent else None
    in_channels = RandomCodec.latent_channels if config.latent else 3
    net = seeded_init_(RandomEpsNet(in_channels, config.channels, config.text_dim, config.num_blocks), generator)
    modules = [m for m in (embedder, codec, net) if m is not None]
    for m in modules:
        m.to(device=device, dtype=dtype).eval().requires_grad_(False)
    return DiffusionModel(
        denoiser=RandomDenoiser(net),
        text_encoder=RandomTextEncoder(HashTokenizer(config.vocab_size, config.max_tokens), embedder),
        codec=codec,
        resolution=config.resolution,
        num_train_timesteps=1000,
        schedule=dict(MOCK_SCHEDULE),
        multiview=bool(config.multiview),
        name="mock-random",
        frames=int(config.frames),
    )


def _shape_builder(name: str):
    def build(config: MockShapeConfig, context: BuildContext) -> DiffusionModel:
        renderer = context.registry.create("renderer", config.renderer, None, context)
        return build_shape_model(config, renderer, name=name, device=context.device)

    build.__name__ = f"build_{name.replace('-', '_')}"
    return build


def _build_random(config: MockRandomConfig, context: BuildContext) -> DiffusionModel:
    return build_random_model(config, device=context.device, dtype=context.dtype)


SHAPE_SPEC = ComponentSpec(
    kind="model",
    description="mock: the prompt's shape and colour (sphere, cube, torus, cone, cylinder or a mesh) in the ROI",
    config=MockShapeConfig,
    build=_shape_builder("mock-shape"),
)
JANUS_SPEC = ComponentSpec(
    kind="model",
    description="mock: the prompt's object with a marker on whichever side faces the camera (Janus-prone)",
    config=MockShapeConfig,
    build=_shape_builder("mock-janus"),
)
MULTIVIEW_SPEC = ComponentSpec(
    kind="model",
    description="mock: camera-conditioned twin of mock-janus, the marker on the ROI's +x side only (MVDream-like)",
    config=MockShapeConfig,
    build=_shape_builder("mock-multiview"),
)
RANDOM_SPEC = ComponentSpec(
    kind="model",
    description="mock: seeded random conv net (+ optional random VAE) for shape, dtype and export tests",
    config=MockRandomConfig,
    build=_build_random,
)

__all__ = [
    "ALT_MARKER_RGB",
    "CODE_DIM",
    "CODE_LAYOUT",
    "COLOURS",
    "DEFAULT_RGB",
    "DEFAULT_SHAPE",
    "JANUS_SPEC",
    "MARKER_ANGLE_DEG",
    "MARKER_RGB",
    "MESH_SUFFIXES",
    "MOCK_SCHEDULE",
    "MULTIVIEW_SPEC",
    "MeshLibrary",
    "MockRandomConfig",
    "MockShapeConfig",
    "MockShapeDenoiser",
    "MockTextEncoder",
    "RANDOM_SPEC",
    "RegionOfInterest",
    "SHAPES",
    "SHAPE_SPEC",
    "SHAPE_WORDS",
    "TargetObject",
    "build_random_model",
    "build_shape_model",
    "marker_fraction",
    "marker_rgb_for",
    "parse_prompt",
]
