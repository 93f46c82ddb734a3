"""The ``compose`` guidance: several guidance terms, each with its own weight, evaluated on the same step.

A pipeline lists the terms as a TOML array of tables under its guidance section::

    [guidance]
    name = "compose"

    [[guidance.terms]]            # term 0: SDS with the mock denoiser
    name = "sds"
    model = "mock-shape"
    cfg_scale = 1.0
    [guidance.terms.model_params]
    renderer = "cpu"

    [[guidance.terms]]            # term 1: a colour prior, half weight, doubled from iteration 300
    name = "color-prior"
    weight = 0.5
    weight_schedule = { milestones = [300], values = [0.5, 1.0] }
    color = [1.0, 0.0, 0.0]

Each term table holds ``name`` (an entry point of ``gaussedit.guidance``), the optional keys of
:data:`TERM_KEYS` and, beside them, that guidance's own parameters, validated against its config through the
registry (an error names the path, e.g. ``guidance.terms.1.color``). The terms are built with the pipeline's
:class:`~gaussedit.registry.BuildContext`, so an ``sds`` term shares its diffusion model with any other
component naming the same model with the same parameters.

One call evaluates every term, in the listed order, on the same images, prompt, cameras, timestep range and
context and with the SAME generator: term 0 makes its draws first (SDS: timesteps, then noise), term 1
continues from where term 0 left the generator, and so on. A term's draws therefore depend on the terms before
it, and a weight of 0 still evaluates its term so that changing a weight never shifts any draw.

Returned keys, for a term with key K (``key`` or its name with "-" as "_", made unique with ``_2``, ``_3``...):

* ``loss_K``: weight x (the sum of the term's ``loss_*`` values); the engine optimises the sum of all of them;
* ``K.<name>``: each of the term's values, unweighted and detached (its ``loss_*`` ones included; every term's
  output keeps the Guidance contract, :func:`gaussedit.contracts.check_guidance_output`, or the run stops naming
  that term's guidance);
* ``weight.K``: the weight used on this step.

so the per-term curves land in the run report's ``loss_curve["terms"]``.
"""

from __future__ import annotations

import bisect
import inspect
import itertools
import logging
import math
import re
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.config.validate import validate_dataclass
from gaussedit.contracts import check_guidance_output, component_boundary
from gaussedit.errors import ConfigError
from gaussedit.protocols import Prompt
from gaussedit.registry.spec import BuildContext, ComponentSpec

logger = logging.getLogger(__name__)

TERM_KEYS = ("name", "weight", "weight_schedule", "key")
"""Keys of a term table that belong to ``compose``; every other key is a parameter of the term's guidance."""

_KEY_RE = re.compile(r"^[A-Za-z0-9_]+$")
_FORBID_EXTRA = {"extra": "forbid"}  # unknown keys of a weight_schedule are errors


@dataclass
class WeightSchedule:
    """A piecewise-constant weight over 0-based iterations: ``values[k]`` from ``milestones[k-1]`` up to
    ``milestones[k]`` (the layout of ``edit.p_local_schedule``)."""

    __pydantic_config__ = _FORBID_EXTRA

    milestones: list[int] = field(default_factory=list)
    values: list[float] = field(default_factory=lambda: [1.0])

    def at(self, iteration: int) -> float:
        """The weight at 0-based ``iteration``."""
        return float(self.values[bisect.bisect_right(self.milestones, iteration)])


@dataclass
class ComposeConfig:
    """Parameters of the ``compose`` guidance.

    Attributes:
        terms: one table per term: ``name`` (a guidance entry point), optional ``weight`` (default 1.0),
            ``weight_schedule`` (``{milestones, values}``, replacing ``weight``) and ``key`` (the label of its
            outputs), plus the term guidance's own parameters.
    """

    terms: list[dict[str, Any]] = field(default_factory=list)


@dataclass
class Term:
    """One built term of a :class:`ComposeGuidance`.

    Attributes:
        key: label of its outputs (``loss_<key>``, ``<key>.<name>``, ``weight.<key>``).
        name: the guidance's entry-point name.
        guidance: the built guidance.
        weight: constant weight (used when ``schedule`` is None).
        schedule: optional piecewise weight over iterations.
    """

    key: str
    name: str
    guidance: Any
    weight: float = 1.0
    schedule: WeightSchedule | None = None

    def weight_at(self, iteration: int) -> float:
        """The weight on 0-based ``iteration``."""
        return self.schedule.at(iteration) if self.schedule is not None else self.weight


def frames_of(guidance: Any) -> int:
    """The ``frames`` attribute of a guidance (1 when it has none)."""
    return int(getattr(guidance, "frames", 1) or 1)


class ComposeGuidance:
    """A weighted sum of guidance terms (implements :class:`gaussedit.protocols.Guidance`); see the module docs.

    Args:
        terms: the built terms, in evaluation order (unique keys).
        where: config path of this guidance, for messages ("guidance", "regularizer").

    Attributes:
        multiview: True when any term is multi-view.
        frames: the largest ``frames`` of the terms (every term's must divide it).
        model: the first term's ``model`` attribute (e.g. the SDS term's diffusion model), or None.

    Raises:
        ConfigError: no terms, duplicate keys, or ``frames`` that do not all divide the largest.
    """

    def __init__(self, terms: list[Term], where: str = "guidance") -> None:
        if not terms:
            raise ConfigError(f"{where}.terms: compose needs at least one term, e.g. [[{where}.terms]] name = \"sds\"")
        keys = [t.key for t in terms]
        if len(set(keys)) != len(keys):
            raise ConfigError(f"{where}.terms: the term keys {keys} are not unique; give the terms distinct 'key's")
        self.terms = list(terms)
        self.where = where
        self.multiview = any(bool(getattr(t.guidance, "multiview", False)) for t in terms)
        self.context_keys = tuple(dict.fromkeys(k for t in terms for k in getattr(t.guidance, "context_keys", ())))
        frames = [frames_of(t.guidance) for t in terms]
        self.frames = max(frames)
        if any(self.frames % f for f in frames):
            raise ConfigError(
                f"{where}.terms: the terms take {frames} views per sample (frames); every term's frames must divide "
                f"the largest ({self.frames}): combine models whose frames do"
            )
        self.model = next((m for t in terms if (m := getattr(t.guidance, "model", None)) is not None), None)

    def with_concept(self, concept: Any) -> ComposeGuidance:
        """A copy whose terms that take concepts (a ``with_concept`` method) use ``concept``; the others are kept.

        Raises:
            ConfigError: no term takes concept tokens.
        """
        if not any(hasattr(t.guidance, "with_concept") for t in self.terms):
            raise ConfigError(
                f"{self.where}: no term of the compose guidance takes concept tokens; add an sds term with a model "
                "that does (or remove [concept])"
            )
        terms = [
            Term(t.key, t.name, t.guidance.with_concept(concept) if hasattr(t.guidance, "with_concept") else t.guidance,
                 t.weight, t.schedule)
            for t in self.terms
        ]  # fmt: skip
        return ComposeGuidance(terms, self.where)

    def __call__(
        self,
        images: Tensor,
        prompt: Prompt,
        cameras: Cameras,
        *,
        timestep_range: tuple[float, float],
        generator: torch.Generator,
        context: dict[str, Any] | None = None,
    ) -> dict[str, Tensor]:
        """Evaluate every term in order with the same arguments and generator; see the module docstring for the
        keys. The weights are read at ``context["iteration"]`` (0 without a context)."""
        iteration = int((context or {}).get("iteration", 0))
        out: dict[str, Tensor] = {}
        for term in self.terms:
            with component_boundary("guidance", term.name):  # the term's own output contract, blamed on it
                values = check_guidance_output(term.guidance(
                    images, prompt, cameras, timestep_range=timestep_range, generator=generator, context=context
                ))  # fmt: skip
            losses = [v.reshape(()) for k, v in values.items() if k.startswith("loss_")]
            weight = term.weight_at(iteration)
            total = torch.stack(losses).sum()
            out[f"loss_{term.key}"] = total * weight
            for name, value in values.items():
                out[f"{term.key}.{name}"] = value.detach().reshape(())
            out[f"weight.{term.key}"] = torch.tensor(weight, dtype=total.dtype)
        return out


# ---------------------------------------------------------------------------------------------- building
def config_path(default: str = "guidance") -> str:
    """The ``where`` of the :meth:`Registry.create <gaussedit.registry.Registry.create>` call that is building
    this compose guidance ("guidance", "regularizer", "guidance.terms.0" for a nested one), else ``default``.

    The registry validates the config with that path but does not pass it to ``build``; reading it from the
    caller's frame keeps compose's messages in the same terms as the registry's.
    """
    from gaussedit.registry.registry import Registry

    frame = inspect.currentframe()
    try:
        while frame is not None:
            if frame.f_code is Registry.create.__code__:
                where = frame.f_locals.get("where")
                return str(where) if where else default
            frame = frame.f_back
    finally:
        del frame
    return default


def _term_weight(table: dict[str, Any], where: str) -> tuple[float, WeightSchedule | None]:
    weight = table.get("weight", 1.0)
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or not math.isfinite(weight):
        raise ConfigError(f"{where}.weight: expected a finite number, got {type(weight).__name__} {weight!r}")
    schedule = None
    if (raw := table.get("weight_schedule")) is not None:
        schedule = validate_dataclass(WeightSchedule, raw, where=f"{where}.weight_schedule")
        m, v = schedule.milestones, schedule.values
        if len(v) != len(m) + 1:
            raise ConfigError(f"{where}.weight_schedule: {len(m)} milestones need {len(m) + 1} values, got {len(v)}")
        if any(x < 1 for x in m) or any(b <= a for a, b in itertools.pairwise(m)):
            raise ConfigError(f"{where}.weight_schedule.milestones: must be positive and strictly increasing, got {m}")
        if not all(math.isfinite(x) for x in v):
            raise ConfigError(f"{where}.weight_schedule.values: must be finite numbers, got {v}")
    return float(weight), schedule


def build_terms(config: ComposeConfig, context: BuildContext, where: str) -> list[Term]:
    """Validate and build every term through ``context.registry`` (sharing ``context``'s model cache).

    Raises:
        ConfigError: a term that is not a table, lacks ``name``, has a bad weight, schedule or key, or whose own
            parameters do not validate (the message names ``<where>.terms.<i>.<key>``).
    """
    terms: list[Term] = []
    taken: set[str] = set()
    explicit = [t.get("key") for t in config.terms if isinstance(t, dict) and t.get("key") is not None]
    for i, table in enumerate(config.terms):
        path = f"{where}.terms.{i}"
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: expected a table with a 'name' key, got {type(table).__name__} {table!r}")
        name = table.get("name")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{path}.name: missing required key: the term's guidance entry point, e.g. \"sds\"")
        weight, schedule = _term_weight(table, path)
        key = table.get("key")
        if key is not None:
            if not isinstance(key, str) or not _KEY_RE.match(key):
                raise ConfigError(f"{path}.key: expected letters, digits and '_', got {key!r}")
            if key in taken:
                raise ConfigError(f"{path}.key: {key!r} is already used by another term; keys must be unique")
        else:
            base = name.replace("-", "_")
            key, n = base, 2
            while key in taken or key in explicit:
                key, n = f"{base}_{n}", n + 1
            if not _KEY_RE.match(key):
                raise ConfigError(f"{path}.key: the name {name!r} makes no valid key; set key = \"...\" (letters, "
                                  "digits, '_')")  # fmt: skip
        taken.add(key)
        params = {k: v for k, v in table.items() if k not in TERM_KEYS}
        try:
            guidance = context.registry.create("guidance", name, params, context, where=path)
        except ConfigError as exc:  # a config's own range check (__post_init__) does not know its path
            if str(exc).startswith(path):
                raise
            raise ConfigError(f"{path}: {exc}") from None
        terms.append(Term(key, name, guidance, weight, schedule))
    return terms


def _build(config: ComposeConfig, context: BuildContext) -> ComposeGuidance:
    where = config_path()
    guidance = ComposeGuidance(build_terms(config, context, where), where)
    logger.debug("compose guidance at %s: %s", where, ", ".join(f"{t.key}={t.name}" for t in guidance.terms))
    return guidance


SPEC = ComponentSpec(
    kind="guidance",
    description="Weighted sum of guidance terms (e.g. SDS + a colour prior), each with an optional weight schedule",
    config=ComposeConfig,
    build=_build,
)
