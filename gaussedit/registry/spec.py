"""What a plugin exports: one :class:`ComponentSpec` per entry point.

A plugin distribution declares, in its ``pyproject.toml``::

    [project.entry-points."gaussedit.renderers"]
    my-renderer = "my_package.renderer:SPEC"

and ``SPEC`` is a :class:`ComponentSpec`: a config dataclass, a one-line description, and a ``build`` callable
that turns a validated config into the component. The registry checks that it got a ComponentSpec of the
right kind before using it, validates the config from the pipeline file against ``config``, and calls
``build(config, context)``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable, Generic, TypeVar

import torch

C = TypeVar("C")

KINDS: dict[str, str] = {
    "renderer": "gaussedit.renderers",
    "guidance": "gaussedit.guidance",
    "model": "gaussedit.models",
    "sampler": "gaussedit.samplers",
    "refiner": "gaussedit.refiners",
    "view_sampler": "gaussedit.view_samplers",
    "concept": "gaussedit.concepts",
    "encoder": "gaussedit.encoders",
    "stage": "gaussedit.stages",
    "segmenter": "gaussedit.segmenters",
}
"""Component kind -> entry-point group. Hook implementations use the separate group ``gaussedit.hooks``.

A ``"concept"`` component builds a :class:`~gaussedit.concepts.concept.Concept` (a personalised token V*); the
built-in ``file`` reads one from a concept file (:data:`gaussedit.concepts.files.FILE_SPEC`)."""

HOOKS_GROUP = "gaussedit.hooks"


SHARED_KINDS = ("model",)
"""Kinds whose instances :meth:`Registry.create <gaussedit.registry.Registry.create>` shares through
:attr:`BuildContext.cache`: two components naming the same model with the same parameters get one loaded model."""


@dataclass
class BuildContext:
    """What ``build`` gets besides its config.

    Attributes:
        registry: to build nested components by name (e.g. the SDS guidance builds its diffusion model).
        device: torch device the pipeline runs on.
        dtype: floating dtype of the pipeline.
        cache: components of the :data:`SHARED_KINDS` built with this context, keyed by (kind, name, device,
            dtype, canonical JSON of the validated config); filled by the registry. Share one context across the
            builds of a pipeline (the edit engine does) so SDS, the regulariser and a refiner that name the same
            model with the same parameters load it once.
    """

    registry: Any
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    dtype: torch.dtype = torch.float32
    cache: dict[tuple[str, ...], Any] = field(default_factory=dict, repr=False, compare=False)


@dataclass(frozen=True)
class ComponentSpec(Generic[C]):
    """The object a plugin exports under an entry point.

    Attributes:
        kind: one of :data:`KINDS` ("renderer", "guidance", "model", ..., "concept").
        description: one line shown by ``gaussedit plugins``.
        config: a dataclass type whose fields are the component's parameters (all with defaults unless the
            parameter is required); the pipeline file is validated against it.
        build: ``build(config, context) -> component``.
        plan: optional ``plan(config, request) -> ResourcePlan``: the memory and time the component will need,
            from its files' shapes, without loading it (:mod:`gaussedit.planning`; models only, today).
        doctor: optional ``doctor(config) -> list[Finding]``: checks of the component's files on this machine,
            without loading it (:mod:`gaussedit.diagnostics`; ``gaussedit doctor --model``); a file that cannot
            be used raises a one-line ConfigError.
    """

    kind: str
    description: str
    config: type[C]
    build: Callable[[C, BuildContext], Any]
    plan: Callable[[C, Any], Any] | None = None
    doctor: Callable[[C], Any] | None = None

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"unknown component kind {self.kind!r}; expected one of {sorted(KINDS)}")
        if not dataclasses.is_dataclass(self.config):
            raise TypeError(f"ComponentSpec.config must be a dataclass type, got {self.config!r}")


@dataclass
class EmptyConfig:
    """Config of a component that takes no parameters."""


@dataclass
class PluginInfo:
    """One entry point, as ``gaussedit plugins`` lists it.

    Attributes:
        kind: component kind ("renderer", ...) or "hooks".
        name: the entry-point name, used in pipeline configs.
        target: the ``module:attribute`` the entry point names.
        distribution, version: the installed distribution that declares it (None if unknown).
        description: the spec's one-line description ("" until loaded or when broken).
        status: "ok", or "broken" when importing or validating it failed.
        error: one line saying why it is broken.
    """

    kind: str
    name: str
    target: str
    distribution: str | None
    version: str | None
    description: str = ""
    status: str = "unloaded"
    error: str | None = None

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)
