"""The machinery of the conformance checks (:mod:`gaussedit.testing.conformance`): the checker that records
and fails checks, resolving and building a component, and the shared tensor, determinism, RNG and edit checks."""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.contracts import ContractViolation, shape_of
from gaussedit.contracts import check_tensor as tensor_contract
from gaussedit.errors import ConfigError, PluginError
from gaussedit.registry import HOOKS_GROUP, KINDS, BuildContext, ComponentSpec, Registry
from gaussedit.testing.fixtures import (
    TINY_RESOLUTION,
    demo_scene,
    tiny_edit_config,
)

logger = logging.getLogger(__name__)

UNKNOWN_KEY = "gaussedit_conformance_unknown_key"
"""The extra config key the config check expects to be rejected."""

EDIT_ITERATIONS = 2
"""Iterations of the short edit run by :func:`check_model` and :func:`check_guidance`."""

UNDER_TEST = "under-test"
"""Entry-point name a ComponentSpec passed as an object gets in the checks' registry (unless ``name=`` is given)."""


class ConformanceError(AssertionError):
    """A component broke its protocol's contract; the message is one line: ``check_x(name) [check]: what; fix``."""


@dataclass
class ConformanceReport:
    """What a passing ``check_*`` call ran.

    Attributes:
        kind: the component kind ("model", "renderer", ...).
        name: the entry-point name (or the label of a spec object).
        checks: the names of the checks that passed, in order.
    """

    kind: str
    name: str
    checks: list[str] = field(default_factory=list)

    def __contains__(self, check: str) -> bool:
        return check in self.checks

    def __str__(self) -> str:
        return f"{self.kind} {self.name}: {len(self.checks)} checks passed ({', '.join(self.checks)})"


# ---------------------------------------------------------------------------------------------- machinery
class _EntryPoint:
    """A stand-in entry point that hands the registry a spec object (for specs passed directly)."""

    def __init__(self, kind: str, name: str, spec: Any) -> None:
        self.name, self.group, self.value, self.dist = name, KINDS[kind], f"<spec object {name}>", None
        self._spec = spec

    def load(self) -> Any:
        return self._spec


def _entry_points_of(registry: Registry | None) -> list[Any]:
    """The entry points a registry was made from (its private table when it has one; else the installed ones)."""
    entries = getattr(registry, "_entries", None) if registry is not None else None
    if isinstance(entries, Mapping):
        return [ep for eps in entries.values() for ep in eps]
    from importlib import metadata

    return [ep for group in (*KINDS.values(), HOOKS_GROUP) for ep in metadata.entry_points(group=group)]


def registry_with(spec: ComponentSpec, name: str, base: Registry | None = None) -> Registry:
    """A :class:`Registry` holding everything ``base`` (default: the installed plugins) holds, plus ``spec`` under
    ``name`` (shadowing an entry point of the same kind and name)."""
    kind = spec.kind
    eps = [ep for ep in _entry_points_of(base) if not (ep.group == KINDS[kind] and ep.name == name)]
    return Registry(entry_points=[*eps, _EntryPoint(kind, name, spec)])


@dataclass
class _Target:
    kind: str
    label: str
    name: str  # the entry-point name in ``registry``
    spec: ComponentSpec
    registry: Registry
    params: dict[str, Any]


class _Checker:
    """Runs named checks; turns a failure into a one-line :class:`ConformanceError`."""

    def __init__(self, function: str, kind: str, label: str) -> None:
        self.where = f"{function}({label})"
        self.report = ConformanceReport(kind=kind, name=label)

    def fail(self, check: str, message: str) -> None:
        raise ConformanceError(f"{self.where} [{check}]: {message}")

    def holds(self, contract: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        """Run one of :mod:`gaussedit.contracts`' checks (the ones a run makes too); a violation fails the check it
        names with its line."""
        try:
            return contract(*args, **kwargs)
        except ContractViolation as violation:
            self.fail(violation.check, violation.message)

    def passed(self, check: str) -> None:
        if check not in self.report.checks:
            self.report.checks.append(check)

    @contextmanager
    def check(self, name: str, doing: str = "") -> Iterator[None]:
        """A check: a ConformanceError passes through, any other exception fails it with its first line."""
        try:
            yield
        except ConformanceError:
            raise
        except ContractViolation as violation:
            self.fail(violation.check, violation.message)
        except Exception as exc:  # noqa: BLE001 - the component raised: report it as this check's failure
            what = f" while {doing}" if doing else ""
            self.fail(name, f"raised {type(exc).__name__}{what}: {_first_line(exc)}")
        self.passed(name)

    @contextmanager
    def global_rng(self, name: str, what: str) -> Iterator[None]:
        """Fail ``name`` when the block changes the global torch or numpy RNG (checked from a fixed state, which is
        restored afterwards so the kit itself leaves the caller's RNG as it was)."""
        with torch.random.fork_rng(devices=[]):
            np_state = np.random.get_state()
            try:
                torch.manual_seed(0x5EED)
                torch.rand(1)
                np.random.seed(0x5EED)
                before, np_before = torch.random.get_rng_state(), np.random.get_state()[1].copy()
                yield
                after, np_after = torch.random.get_rng_state(), np.random.get_state()[1]
            finally:
                np.random.set_state(np_state)
        if not torch.equal(before, after) or not np.array_equal(np_before, np_after):
            self.fail(name, f"{what} changed the global RNG state (torch or numpy); draw from the passed "
                            "torch.Generator (or one of your own, torch.Generator().manual_seed(seed)), never "
                            "torch.manual_seed / torch.rand without generator= / np.random")  # fmt: skip
        self.passed(name)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else "no message"


_shape = shape_of


def _resolve(c: _Checker | None, kind: str, spec_or_name: Any, params: Mapping[str, Any] | None,
             registry: Registry | None, name: str | None, function: str) -> tuple[_Checker, _Target]:  # fmt: skip
    params = dict(params or {})
    if isinstance(spec_or_name, str):
        label = entry = spec_or_name
        c = _Checker(function, kind, label)
        reg = registry if registry is not None else Registry()
        with c.check("spec", f"loading the {kind} entry point"):
            try:
                spec = reg.spec(kind, spec_or_name)
            except PluginError as exc:
                c.fail("spec", f"{_first_line(exc)}; fix the entry point in the distribution's pyproject.toml")
        return c, _Target(kind, label, entry, spec, reg, params)
    spec = spec_or_name
    label = name or _spec_label(spec)
    c = _Checker(function, kind, label)
    with c.check("spec"):
        if not isinstance(spec, ComponentSpec):
            c.fail("spec", f"got a {type(spec).__name__}; export a gaussedit.registry.ComponentSpec (or pass an "
                           "entry-point name and a registry)")  # fmt: skip
        if spec.kind != kind:
            c.fail("spec", f"the spec's kind is {spec.kind!r}, not {kind!r}; use check_{spec.kind} or fix kind=")
        if not callable(spec.build):
            c.fail("spec", f"build is a {type(spec.build).__name__}; it must be a callable build(config, context)")
    reg = registry_with(spec, name or UNDER_TEST, registry)
    return c, _Target(kind, label, name or UNDER_TEST, spec, reg, params)


def _spec_label(spec: Any) -> str:
    build = getattr(spec, "build", None)
    module = getattr(build, "__module__", None) or type(spec).__module__
    return f"{module}:{getattr(build, '__qualname__', 'build')}"


def _check_config(c: _Checker, t: _Target) -> Any:
    """Config checks; returns the validated config instance."""
    from gaussedit.config.validate import config_to_dict, validate_dataclass

    cls = t.spec.config
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        c.fail("config-dataclass", f"the spec's config is {cls!r}, not a dataclass type; declare the parameters as "
                                   "a @dataclass with defaults so pipeline files can be validated against it")
    c.passed("config-dataclass")
    try:
        config = validate_dataclass(cls, dict(t.params), where=t.kind)
    except ConfigError as exc:
        c.fail("config-valid", f"the params {t.params!r} were rejected ({_first_line(exc)}); pass params the config "
                               "accepts")  # fmt: skip
    except Exception as exc:  # noqa: BLE001 - any other error type is the finding
        c.fail("config-valid", f"validating {t.params!r} raised {type(exc).__name__}: {_first_line(exc)}; a config's "
                               "__post_init__ must raise gaussedit.errors.ConfigError (one line naming the key)")
    c.passed("config-valid")
    try:
        validate_dataclass(cls, {**t.params, UNKNOWN_KEY: 1}, where=t.kind)
    except ConfigError:
        c.passed("config-rejects-unknown-key")
    except Exception as exc:  # noqa: BLE001 - any other error type is the finding
        c.fail("config-rejects-unknown-key", f"an unknown key raised {type(exc).__name__} ({_first_line(exc)}), not "
                                             "ConfigError; validate with gaussedit.config.validate_dataclass")
    else:
        c.fail("config-rejects-unknown-key", f"the config accepted the unknown key {UNKNOWN_KEY!r}; config fields "
                                             "must be plain dataclass fields (no **extra catch-all)")
    try:
        again = validate_dataclass(cls, config_to_dict(config), where=t.kind)
    except Exception as exc:  # noqa: BLE001 - any error is the finding
        c.fail("config-round-trip", f"the validated config does not survive config_to_dict -> validate_dataclass "
                                    f"({type(exc).__name__}: {_first_line(exc)}); run reports and checkpoints store "
                                    "configs as JSON, so use JSON-friendly field types")
    if config_to_dict(again) != config_to_dict(config):
        c.fail("config-round-trip", "the config changes when rebuilt from its own JSON (config_to_dict); make "
                                    "__post_init__ idempotent")
    c.passed("config-round-trip")
    return config


def _build(c: _Checker, t: _Target, config: Any, check: str = "build") -> Any:
    """Build through the spec with a fresh CPU BuildContext, watching the global RNG."""
    context = BuildContext(registry=t.registry)
    with c.global_rng("build-leaves-global-rng", "building"), c.check(check, "building"):
        component = t.spec.build(config, context)
    return component


def _snapshot(obj: Any, depth: int = 4) -> dict[str, Tensor]:
    """Clones of the tensors reachable from ``obj`` (module state, attributes, containers), keyed by path."""
    out: dict[str, Tensor] = {}
    seen: set[int] = set()

    def walk(value: Any, path: str, level: int) -> None:
        if id(value) in seen or level > depth:
            return
        seen.add(id(value))
        if isinstance(value, Tensor):
            out[path] = value.detach().clone()
        elif isinstance(value, torch.nn.Module):
            for k, v in value.state_dict(keep_vars=True).items():
                out[f"{path}.{k}"] = v.detach().clone()
        elif isinstance(value, Mapping):
            for k, v in list(value.items())[:64]:
                walk(v, f"{path}[{k!r}]", level + 1)
        elif isinstance(value, (list, tuple)):
            for i, v in enumerate(value[:64]):
                walk(v, f"{path}[{i}]", level + 1)
        elif hasattr(value, "__dict__") and not isinstance(value, type) and type(value).__module__ != "builtins":
            for k, v in vars(value).items():
                walk(v, f"{path}.{k}", level + 1)

    walk(obj, "model", 0)
    return out


def _check_unchanged(c: _Checker, check: str, before: dict[str, Tensor], obj: Any, what: str) -> None:
    after = _snapshot(obj)
    for path, old in before.items():
        new = after.get(path)
        if new is not None and (new.shape != old.shape or not torch.equal(new, old)):
            c.fail(check, f"{path} changed while {what}; components must be immutable after build (return new "
                          "objects instead of updating weights or buffers in place)")
    c.passed(check)


def _check_tensor(c: _Checker, check: str, value: Any, what: str, shape: tuple[int, ...] | None = None, *,
                  floating: bool = True, fix: str = "") -> Tensor:  # fmt: skip
    c.holds(tensor_contract, check, value, what, shape, floating=floating, fix=fix)
    if floating and not bool(torch.isfinite(value).all()):
        c.fail(f"{check}-finite", f"{what} has NaN or inf values; outputs must be finite (check divisions by "
                                  "1 - alpha_bar, logs and normalisations)")
    return value


def _equal(a: Any, b: Any) -> bool:
    if isinstance(a, Tensor) and isinstance(b, Tensor):
        return a.shape == b.shape and a.dtype == b.dtype and torch.equal(a, b)
    if isinstance(a, Mapping) and isinstance(b, Mapping):
        return a.keys() == b.keys() and all(_equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, Cameras) and isinstance(b, Cameras):
        return _equal((a.viewmats, a.Ks, a.width), (b.viewmats, b.Ks, b.width)) and a.height == b.height
    return a == b


def _check_same(c: _Checker, check: str, first: Any, second: Any, what: str) -> None:
    if not _equal(first, second):
        c.fail(check, f"{what} gave different bytes; with equal inputs and equally seeded generators a component "
                      "must be bit-for-bit deterministic (seed everything from the config or the passed generator)")
    c.passed(check)


def _check_rebuilt(
    c: _Checker, t: _Target, config: Any, expected: Any, call: Callable[[Any], Any], what: str
) -> None:
    """Check "build-deterministic": a second build of the same config gives ``expected`` from ``call``."""
    _check_same(c, "build-deterministic", expected, call(_build(c, t, config, "build-twice")), what)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _run_edit(c: _Checker, t: _Target, mapping: dict[str, Any], what: str) -> None:
    """A 2-iteration in-memory edit of the small demo scene with ``mapping`` (a tiny pipeline mapping)."""
    from gaussedit.edit import EditEngine

    mapping["renderer"] = {"name": "torch"}  # the core reference renderer: no JIT warm-up, fast at 32 px
    mapping.pop("refiner", None)  # stage 3 is off in the tiny edit; not building its model saves a second
    with c.check("edit", f"running a {EDIT_ITERATIONS}-iteration mock edit with {what}"):
        config = tiny_edit_config(mapping=mapping, iterations=EDIT_ITERATIONS)
        engine = EditEngine(demo_scene(small=True).gaussians, config, registry=t.registry)
        result = engine.run()
        edited = result.edited
        for name in ("means", "log_scales", "quats", "opacity_logits", "sh_dc"):
            value = getattr(edited, name)
            if not bool(torch.isfinite(value).all()):
                c.fail("edit", f"the edited Gaussians' {name} are not finite after {EDIT_ITERATIONS} iterations with "
                               f"{what}; the loss terms or their gradients are NaN/inf")  # fmt: skip
        losses = [float(v) for v in engine.ctx.loss_curve.get("loss", [])]
        if not losses or not all(np.isfinite(losses)):
            c.fail("edit", f"the edit's loss curve {losses} is empty or not finite with {what}")


def _multiview_edit(mapping: dict[str, Any], frames: int) -> None:
    """Batches of ``frames`` ring cameras, for a component with ``frames`` > 1."""
    if frames > 1:
        mapping["edit"]["batch_size"] = frames
        mapping["view_sampler"] = {"name": "ring", "frames": frames, "width": TINY_RESOLUTION,
                                   "height": TINY_RESOLUTION}  # fmt: skip
