"""The three prompts of an edit, built from :class:`~gaussedit.edit.config.PromptConfig`.

* local: ``local_template`` with OBJECT/CATEGORY expanded, for renders of the edited Gaussians alone;
* global: ``global_template`` expanded, for renders of the whole scene;
* regularizer: ``regularizer_template`` (default: the local template) expanded, then the concept token replaced
  by the category word (``"a V* horse" -> "a horse"``), for the category-guided multi-view regulariser.

Example: object "V* horse", category "horse", local "a OBJECT", global "a OBJECT stands on a stone" give
"a V* horse", "a V* horse stands on a stone" and "a horse".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from gaussedit.errors import ConfigError
from gaussedit.guidance.prompts import PromptTemplate, category_prompt, with_concept_token
from gaussedit.protocols import Prompt

if TYPE_CHECKING:
    from gaussedit.concepts.concept import Concept


@dataclass
class PromptConfig:
    """The prompts, written as templates with ``OBJECT``/``CATEGORY`` placeholders (gaussedit.guidance.prompts).

    Attributes:
        object: the object description that replaces ``OBJECT`` ("red sphere", "V* horse"); ``--prompt`` sets it
            (a leading "a"/"an" is dropped, the templates supply the article).
        category: the category word replacing ``CATEGORY`` and the concept token in the regulariser's prompt
            ("horse"); empty: the last word of ``object`` that is not the concept token.
        concept_token: the personalised token ("V*") the category-guided regulariser does not know.
        local_template: prompt for renders of G_e alone.
        global_template: prompt for renders of the whole scene (describe the surroundings here).
        regularizer_template: template of the regulariser's prompt; empty: the local template. The concept token
            is then replaced by the category word ("a V* horse" -> "a horse").
        negative: negative prompt (placeholders work here too).
    """

    __pydantic_config__ = {"extra": "forbid"}

    object: str = ""
    category: str = ""
    concept_token: str = "V*"
    local_template: str = "a OBJECT"
    global_template: str = "a OBJECT in a scene"
    regularizer_template: str = ""
    negative: str = ""


@dataclass(frozen=True)
class EditPrompts:
    """The prompts of one edit (see the module docstring)."""

    local: Prompt
    global_: Prompt
    regularizer: Prompt
    category: str

    def for_step(self, mode: str, guidance: str) -> Prompt:
        """The prompt of a step: the regulariser's for regulariser steps, else local or global by ``mode``."""
        if guidance == "regularizer":
            return self.regularizer
        return self.local if mode == "local" else self.global_

    def as_dict(self) -> dict[str, dict[str, str]]:
        return {
            name: {"text": p.text, "negative": p.negative}
            for name, p in (("local", self.local), ("global", self.global_), ("regularizer", self.regularizer))
        } | {"category": {"text": self.category, "negative": ""}}


def default_category(object_text: str, concept_token: str) -> str:
    """The category word when none is configured: the last word of the object text that is not the concept
    token ("V* horse" -> "horse", "red sphere" -> "sphere"); "" for an empty object."""
    words = [w for w in object_text.split() if w != concept_token]
    return words[-1].strip(".,;:!?") if words else ""


def build_prompts(config: PromptConfig, concept: "Concept | None" = None) -> EditPrompts:
    """Expand the templates of ``config``.

    With a learned ``concept`` the local and global prompts name its token instead of ``prompt.concept_token``
    ("a V* horse" -> "a <v1> horse"), and its category is the default category word; the regulariser's prompt
    has the category word either way.

    Raises:
        ConfigError: no object description (``prompt.object`` / ``--prompt``) while a template uses OBJECT, or an
            empty local template.
    """
    if not config.local_template.strip():
        raise ConfigError("prompt.local_template is empty; set it, e.g. \"a OBJECT\"")
    object_text = " ".join(config.object.split())
    if not object_text and "OBJECT" in config.local_template + config.global_template:
        raise ConfigError("no prompt given: pass --prompt TEXT (e.g. --prompt \"a red sphere\") or set prompt.object")
    category = config.category.strip() or (concept.category if concept is not None else "")
    category = category or default_category(object_text, config.concept_token)
    local = PromptTemplate(config.local_template, config.negative).expand(object_text, category)
    global_ = PromptTemplate(config.global_template or config.local_template, config.negative).expand(
        object_text, category
    )
    if concept is not None:
        local = with_concept_token(local, config.concept_token, concept.token)
        global_ = with_concept_token(global_, config.concept_token, concept.token)
    reg_template = PromptTemplate(config.regularizer_template or config.local_template, config.negative)
    regularizer = category_prompt(reg_template.expand(object_text, category), config.concept_token, category)
    return EditPrompts(local=local, global_=global_, regularizer=regularizer, category=category)
