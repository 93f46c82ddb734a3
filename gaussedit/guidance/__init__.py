"""Guidance: the one SDS implementation, prompt templates, and the deterministic mock diffusion models.

* :mod:`gaussedit.guidance.sds`: :class:`ScoreDistillation` (the ``sds`` guidance) over any
  :class:`~gaussedit.protocols.DiffusionModel`;
* :mod:`gaussedit.guidance.prompts`: ``OBJECT``/``CATEGORY`` templates and the category prompt of the
  category-guided regulariser;
* :mod:`gaussedit.guidance.mock`: ``mock-shape``, ``mock-janus``, ``mock-multiview`` and ``mock-random``.
"""

from gaussedit.guidance.prompts import (
    DEFAULT_CONCEPT_TOKEN,
    PromptTemplate,
    category_prompt,
    expand_template,
    to_category_prompt,
)
from gaussedit.guidance.sds import ScoreDistillation, SDSConfig, SDSOutput

__all__ = [
    "DEFAULT_CONCEPT_TOKEN",
    "PromptTemplate",
    "SDSConfig",
    "SDSOutput",
    "ScoreDistillation",
    "category_prompt",
    "expand_template",
    "to_category_prompt",
]
