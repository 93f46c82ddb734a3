"""The ``[concept]`` section of an edit: build the concept, apply it to the primary guidance, guard resumes.

With a concept (a file, ``[concept] path = ...``, or a ``gaussedit.concepts`` plugin, ``[concept] name = ...``):

* the primary guidance becomes ``guidance.with_concept(concept)`` (for ``sds``: the same SDS over
  ``model.with_concept(concept)``); a guidance without ``with_concept`` is a ConfigError;
* the local and global prompts name the concept's token in place of ``prompt.concept_token``, and the category
  word defaults to the concept's (:func:`gaussedit.edit.prompting.build_prompts`);
* the category-guided regulariser is left alone: it gets the category prompt ("a horse");
* the concept's fingerprint is stored in every checkpoint, and ``--resume`` with another concept is refused.
"""

from __future__ import annotations

from typing import Any

import torch

from gaussedit.concepts.concept import Concept
from gaussedit.errors import ConfigError, GaussEditError


def build_concept(config: Any, registry: Any, context: Any) -> Concept | None:
    """The pipeline's concept (``config.concept``, a ComponentRef of kind "concept"), or None."""
    ref = config.concept
    if ref is None:
        return None
    concept = registry.create("concept", ref.name, ref.params, context, where="concept")
    if not isinstance(concept, Concept):
        raise ConfigError(f"concept plugin {ref.name!r} built a {type(concept).__name__}, not a gaussedit Concept")
    return concept


def apply_concept(guidance: Any, concept: Concept) -> Any:
    """``guidance.with_concept(concept)``, or a ConfigError naming the guidance that cannot take one."""
    method = getattr(guidance, "with_concept", None)
    if method is None:
        raise ConfigError(
            f"guidance {type(guidance).__name__} does not take concept tokens; use the sds guidance with a model that "
            "does (or remove [concept])"
        )
    return method(concept)


def concept_summary(concept: Concept | None) -> dict[str, Any] | None:
    """What the report and checkpoints record of the concept."""
    if concept is None:
        return None
    return {
        "token": concept.token,
        "category": concept.category,
        "fingerprint": concept.fingerprint,
        "base_model": concept.base_model,
        "attention_layers": len(concept.attention),
    }


def check_resume_concept(stored: dict[str, Any] | None, concept: Concept | None) -> str | None:
    """A reason to refuse resuming, or None when the checkpoint's concept is this run's."""
    mine = concept.fingerprint if concept is not None else None
    theirs = (stored or {}).get("fingerprint")
    if mine == theirs:
        return None
    describe = lambda fp: f"concept {fp}" if fp else "no concept"  # noqa: E731
    return (
        f"the checkpoint was made with {describe(theirs)}, this run has {describe(mine)}; resume with the concept "
        "the run started with"
    )


def primary_model(pipeline: str, overrides: list[str]):
    """The primary guidance's diffusion model of a pipeline (built like the engine builds it)."""
    from gaussedit.config import load_pipeline_mapping
    from gaussedit.edit.config import edit_config_from_mapping
    from gaussedit.registry import BuildContext, Registry

    data, label = load_pipeline_mapping(pipeline, overrides)
    data.setdefault("prompt", {}).setdefault("object", "concept")  # learning needs no edit prompt
    config = edit_config_from_mapping(data, label)
    params = dict(config.guidance.params)
    if "model" not in params:
        raise GaussEditError(f"{label}: the [guidance] section names no model; concepts are learned by a model")
    registry = Registry()
    context = BuildContext(registry=registry, device=torch.device(config.device))
    return registry.create("model", params["model"], dict(params.get("model_params", {})), context,
                           where="guidance.model_params")  # fmt: skip
