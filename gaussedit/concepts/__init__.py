"""Personalised concept tokens (V*): data, files, learning (Custom Diffusion), and use in edits.

See ``docs/concepts.md``. :class:`Concept` is the data; models apply it with ``DiffusionModel.with_concept``;
:mod:`gaussedit.concepts.files` reads and writes concept files; :mod:`gaussedit.concepts.learn` learns one.
"""

from gaussedit.concepts.concept import DEFAULT_TOKEN, Concept, ConceptTrainingParts

__all__ = ["DEFAULT_TOKEN", "Concept", "ConceptTrainingParts"]
