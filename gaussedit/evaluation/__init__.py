"""Measure edits as the paper does: CLIP directional similarity and DINO similarity over orbit renders.

>>> from gaussedit.evaluation import evaluate_scenes                                  # doctest: +SKIP
>>> report = evaluate_scenes("scene.ply", "run/edited.ply", prompt_original="a blue cube",
...                          prompt_edit="a red cube", out_dir="run/eval")
>>> report["clip_directional"]["mean"], report["dino"]["mean"]

* :mod:`gaussedit.evaluation.metrics`: the two metrics, each one function with its formula;
* :mod:`gaussedit.evaluation.encoders`: the ``mock-clip`` and ``mock-dino`` encoders (known colour functions);
* :mod:`gaussedit.evaluation.evaluate`: rendering both scenes, the report, ``eval.json``, the contact sheet and
  the turntable GIF (``gaussedit eval``).

See ``docs/evaluation.md``.
"""

from __future__ import annotations

from gaussedit.evaluation.encoders import MockClipConfig, MockClipEncoder, MockDinoConfig, MockDinoEncoder
from gaussedit.evaluation.evaluate import (
    DEFAULT_ENCODERS,
    EVAL_FILES,
    EvalEncoders,
    evaluate_scenes,
    load_encoders,
    load_reference_image,
    roi_orbit,
)
from gaussedit.evaluation.metrics import (
    DinoSimilarity,
    DirectionalSimilarity,
    clip_directional_similarity,
    dino_similarity,
    directional_similarity,
    embedding_similarity,
    l2_normalize,
)

__all__ = [
    "DEFAULT_ENCODERS",
    "EVAL_FILES",
    "DinoSimilarity",
    "DirectionalSimilarity",
    "EvalEncoders",
    "MockClipConfig",
    "MockClipEncoder",
    "MockDinoConfig",
    "MockDinoEncoder",
    "clip_directional_similarity",
    "dino_similarity",
    "directional_similarity",
    "embedding_similarity",
    "evaluate_scenes",
    "l2_normalize",
    "load_encoders",
    "load_reference_image",
    "roi_orbit",
]
