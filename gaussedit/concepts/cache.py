"""Learned concepts cached by what they were learned from, for ``gaussedit edit --image``.

The key is a SHA-256 over the reference images' bytes, the model's fingerprint, the category and every learning
parameter, so the same images with the same model and settings are learned once. The cache folder is
``$GAUSSEDIT_CACHE_DIR/concepts`` (default ``$XDG_CACHE_HOME/gaussedit`` or ``~/.cache/gaussedit``); files are
written atomically, so an interrupted learn leaves nothing half-written.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Sequence

from gaussedit.concepts.learn import LearnConfig, image_files, images_digest, learn_concept, load_image
from gaussedit.protocols import DiffusionModel

logger = logging.getLogger(__name__)


def cache_dir() -> Path:
    """The cache root (see the module docstring)."""
    root = os.environ.get("GAUSSEDIT_CACHE_DIR")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "gaussedit"


def concept_cache_key(image_paths: Sequence[Path], model: DiffusionModel, category: str, config: LearnConfig) -> str:
    """The cache key (24 hex characters) of a learned concept."""
    settings = json.dumps(dataclasses.asdict(config), sort_keys=True, default=str)
    text = "\n".join([images_digest(image_paths), model.fingerprint or model.name, category, settings])
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:24]


def learn_cached(
    model: DiffusionModel,
    images: str | Path,
    category: str,
    config: LearnConfig,
    *,
    progress: bool = False,
    root: Path | None = None,
) -> Path:
    """The concept file for these images, model, category and settings: from the cache, or learned and cached."""
    from gaussedit.concepts.files import save_concept

    paths = image_files(images, "--image")
    key = concept_cache_key(paths, model, category, config)
    path = (root or cache_dir()) / "concepts" / f"{key}.safetensors"
    if path.is_file():
        logger.info("concept for %s: cached %s", images, path)
        return path
    concept = learn_concept(
        model, [load_image(p) for p in paths], category, config, progress=progress, source=images_digest(paths)
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    save_concept(concept, path)
    logger.info("learned concept %s for %r from %s; cached as %s", concept.token, category, images, path)
    return path
