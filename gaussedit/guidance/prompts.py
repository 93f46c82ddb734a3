"""Prompt templates and the category prompt of the category-guided regulariser.

GaussEdit edits with two prompts per view: a *local* one for renders of the edited object alone and a *global*
one for renders of the whole scene, written as templates with placeholders:

* ``OBJECT`` -> the object description, e.g. "V* horse" or "red sphere";
* ``CATEGORY`` -> the category word, e.g. "horse".

Placeholders are whole upper-case words (``OBJECT`` in "a OBJECT." matches, "OBJECTS" does not). An article
right before a placeholder is fixed to the substituted word ("a OBJECT" with "orange sphere" -> "an orange
sphere").

The category-guided regulariser (an MVDream-like multi-view model that does not know the concept token) gets the
prompt with the concept token replaced by the category word, see :func:`to_category_prompt`.

All functions here are pure.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from gaussedit.errors import ConfigError
from gaussedit.protocols import Prompt

PLACEHOLDERS = ("OBJECT", "CATEGORY")
"""Placeholder words a template may use."""

DEFAULT_CONCEPT_TOKEN = "V*"
"""The concept token of a personalised (DreamBooth-style) prompt."""

_PLACEHOLDER_RE = re.compile(
    r"(?<![A-Za-z0-9_])(?:(?P<article>\b(?:a|an|A|An)\s+))?(?P<name>OBJECT|CATEGORY)(?![A-Za-z0-9_])"
)
_VOWEL_SOUND = re.compile(r"^[aeiouAEIOU]")


def indefinite_article(word: str, *, capital: bool = False) -> str:
    """"a" or "an" for the word that follows (first letter a vowel -> "an"; a simple spelling rule)."""
    article = "an" if _VOWEL_SOUND.match(word.lstrip()) else "a"
    return article.capitalize() if capital else article


def _fix_article(article: str, following: str) -> str:
    """The indefinite article ``article`` ("a ", "An  ", ...) agreeing with ``following``, spacing kept."""
    word = article.rstrip()
    spacing = article[len(word) :]
    return indefinite_article(following, capital=word[0].isupper()) + spacing


def placeholders(template: str) -> set[str]:
    """The placeholder words used in ``template``."""
    return {m.group("name") for m in _PLACEHOLDER_RE.finditer(template)}


def expand_template(template: str, object: str, category: str | None = None) -> str:
    """Substitute ``OBJECT`` and ``CATEGORY`` in one pass (a substituted value is never expanded again).

    Args:
        template: e.g. "a OBJECT stands on a stone".
        object: the object description, e.g. "V* horse".
        category: the category word, e.g. "horse"; required when the template uses ``CATEGORY``.

    Returns:
        The prompt, e.g. "a V* horse stands on a stone". A template without placeholders is returned unchanged.

    Raises:
        ConfigError: when a used placeholder has an empty value.
    """
    values = {"OBJECT": object, "CATEGORY": category}

    def substitute(match: re.Match[str]) -> str:
        name = match.group("name")
        value = (values[name] or "").strip()
        if not value:
            raise ConfigError(
                f"prompt template {template!r} uses {name} but no {name.lower()} is set; set it or remove the "
                "placeholder"
            )
        article = match.group("article")
        return (_fix_article(article, value) if article else "") + value

    return _PLACEHOLDER_RE.sub(substitute, template)


@dataclass(frozen=True)
class PromptTemplate:
    """A prompt with ``OBJECT``/``CATEGORY`` placeholders and an optional negative prompt.

    Attributes:
        text: e.g. "a OBJECT stands on a stone".
        negative: negative prompt; placeholders work there too.
    """

    text: str
    negative: str = ""

    @property
    def placeholders(self) -> set[str]:
        return placeholders(self.text) | placeholders(self.negative)

    def expand(self, object: str, category: str | None = None) -> Prompt:
        """The :class:`~gaussedit.protocols.Prompt` for one object (see :func:`expand_template`)."""
        return Prompt(
            text=expand_template(self.text, object, category),
            negative=expand_template(self.negative, object, category),
        )


def _token_pattern(concept_token: str) -> re.Pattern[str]:
    # An optional preceding indefinite article, the token as a whole word, and the following word if any.
    return re.compile(
        r"(?P<article>(?<![A-Za-z0-9_])(?:a|an|A|An)\s+)?"
        r"(?<![A-Za-z0-9_*])" + re.escape(concept_token) + r"(?![A-Za-z0-9_*])"
        r"(?P<space>\s*)(?P<next>[A-Za-z][A-Za-z\-]*)?"
    )


def to_category_prompt(text: str, concept_token: str = DEFAULT_CONCEPT_TOKEN, category: str | None = None) -> str:
    """Replace the concept token by the category word (the category-guided regulariser's prompt).

    * token followed by the category word: the token is dropped ("a V* horse" -> "a horse");
    * otherwise the token becomes the category ("a V* stands on a stone" -> "a horse stands on a stone");
    * without a category the token is dropped ("a V* horse" -> "a horse");
    * an indefinite article before the token agrees with the new next word ("a V* elephant" -> "an elephant");
    * text without the token is returned unchanged; runs of spaces left behind are collapsed.

    Args:
        text: the full prompt.
        concept_token: the token to remove, matched case-sensitively as a whole word ("V*", "sks").
        category: the category word ("horse"), or None.
    """
    if not concept_token:
        raise ConfigError("concept_token is empty; set the token the prompt uses (e.g. 'V*')")
    category = (category or "").strip() or None

    def substitute(match: re.Match[str]) -> str:
        article, space, nxt = match.group("article"), match.group("space"), match.group("next") or ""
        if category is None or nxt.lower() == category.lower():
            replacement = nxt
            tail = ""
        else:
            replacement = category
            tail = (space or "") + nxt
        if not replacement:  # token at the end of the text with no category: drop it and its article
            return ""
        prefix = _fix_article(article, replacement) if article else ""
        return prefix + replacement + tail

    out = _token_pattern(concept_token).sub(substitute, text)
    if out == text:
        return text
    out = re.sub(r"[ \t]{2,}", " ", out)
    out = re.sub(r"\s+([,.;:!?])", r"\1", out)
    return out.strip()


def category_prompt(prompt: Prompt, concept_token: str = DEFAULT_CONCEPT_TOKEN, category: str | None = None) -> Prompt:
    """:func:`to_category_prompt` applied to both the text and the negative prompt."""
    return Prompt(
        text=to_category_prompt(prompt.text, concept_token, category),
        negative=to_category_prompt(prompt.negative, concept_token, category),
    )


def with_concept_token(prompt: Prompt, concept_token: str, token: str) -> Prompt:
    """The prompt with the placeholder ``concept_token`` ("V*", a whole word) replaced by a learned concept's token
    ("<v1>"), in the text and the negative prompt."""
    if not concept_token or concept_token == token:
        return prompt
    pattern = re.compile(r"(?<![A-Za-z0-9_*])" + re.escape(concept_token) + r"(?![A-Za-z0-9_*])")
    return Prompt(
        text=pattern.sub(lambda _: token, prompt.text), negative=pattern.sub(lambda _: token, prompt.negative)
    )
