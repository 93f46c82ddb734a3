"""Rerunning an edit from its recipe (``gaussedit edit --recipe layer.safetensors [SCENE]``, issue 26).

A layer's recipe (:func:`gaussedit.edit.outputs.edit_recipe`) holds the resolved pipeline as
:func:`gaussedit.config.config_to_dict` wrote it, the scene's path and fingerprint and the fingerprints of the
models. A rerun validates that pipeline again, reads the scene (SCENE, else the recorded path; it must be the
layer's source), gives the region as the layer recorded it (the rows it removed, as a selection, when the
recipe's ``select:`` file is gone or changed), and checks the models' fingerprints once they are loaded. Edits are
deterministic on the CPU, so the rerun writes the same ``edited.ply`` bytes.
"""

from __future__ import annotations

import contextlib
import logging
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from gaussedit.errors import ConfigError

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RecipeRun:
    """What a recipe gives a run: the config, the scene file, the layer and the models it expects."""

    config: Any
    scene: Path
    layer: Any
    models: dict[str, dict[str, str]]


def recipe_run(layer_file: str | Path, scene: str | None, out: str | Path) -> RecipeRun:
    """Read a layer's recipe and check it against ``scene`` (or the recorded scene).

    Raises:
        ConfigError: not a layer file, a layer without a recipe, a missing scene, a scene other than the layer's
            source; one line.
    """
    from gaussedit.edit.config import edit_config_from_dict
    from gaussedit.io import load_scene
    from gaussedit.io.layer_file import load_layer
    from gaussedit.scene.fingerprint import scene_fingerprint

    layer = load_layer(layer_file)
    recipe = layer.recipe
    if not isinstance(recipe.get("config"), dict):
        raise ConfigError(f"{str(layer_file)!r} has no recipe (made by a gaussedit without recipes); rerun its edit "
                          "with gaussedit edit")  # fmt: skip
    config = edit_config_from_dict(recipe["config"], f"{layer_file} recipe")
    recorded = (recipe.get("scene") or {}).get("path")
    path = Path(scene or recorded or "")
    if not path.is_file():
        raise ConfigError(f"the recipe's scene {str(path)!r} is not there; pass the scene: gaussedit edit --recipe "
                          f"{layer_file} SCENE --out DIR")  # fmt: skip
    gaussians = load_scene(path)
    if scene_fingerprint(gaussians) != layer.source_fingerprint:
        raise ConfigError(f"{str(path)!r} is not the scene the layer was made on ({layer.source_count} Gaussians, "
                          f"fingerprint {layer.source_fingerprint[:12]}); pass that scene")  # fmt: skip
    config = replace(config, roi=_region(config.roi, layer, gaussians, Path(out)))
    return RecipeRun(config, path, layer, dict(recipe.get("models") or {}))


def _region(roi: Any, layer: Any, gaussians: Any, out: Path) -> Any:
    """The recipe's ROI, or, for a ``select:`` file that is gone or no longer selects the layer's rows, the
    layer's own rows written as a selection into ``out``."""
    from gaussedit.scene.roi import parse_roi

    if isinstance(roi, str) and roi.startswith("select:"):
        try:
            same = bool((parse_roi(roi).select_rows(gaussians.means, layer.source_fingerprint) ==
                         layer.removed_mask()).all())  # fmt: skip
        except ConfigError:
            same = False
        if not same:
            from gaussedit.io.selection_file import save_selection
            from gaussedit.scene.selection import Selection

            out.mkdir(parents=True, exist_ok=True)
            selection = Selection.from_mask(layer.removed_mask(), gaussians, description=f"recipe of {roi}")
            from gaussedit.run.folder import RECIPE_SELECTION_FILE

            path = save_selection(selection, out / RECIPE_SELECTION_FILE)
            logger.info("the recipe's %s is gone or changed: the layer's own %d rows (%s)", roi, selection.count, path)
            return f"select:{path}"
    return roi


@contextlib.contextmanager
def held_logs():
    """Hold every log record emitted inside the block; let them out when it ends normally, drop them when it
    raises. A recipe's model check can only run once the models are built, and building them logs: a refused
    recipe must print its one line and nothing before it."""
    held: list[logging.LogRecord] = []

    class _Hold(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            held.append(record)

    hold = _Hold()
    loggers = [logging.getLogger(), *(log for log in logging.root.manager.loggerDict.values()
                                      if isinstance(log, logging.Logger) and log.handlers)]  # fmt: skip
    saved = [(log, log.handlers[:]) for log in loggers]
    for log in loggers:  # every logger with handlers (gaussedit's CLI gives its own and each plugin's one)
        log.handlers[:] = [hold]
    try:
        yield
    finally:
        for log, handlers in saved:
            log.handlers[:] = handlers
    for record in held:  # the block ended normally: out they go, each through its own logger's handlers
        logging.getLogger(record.name).handle(record)


def model_fingerprints(guidance: Any, regularizer: Any = None) -> dict[str, dict[str, str]]:
    """role -> {name, fingerprint} of the diffusion models a run's guidance and regulariser use ("" where a model
    does not identify its weights, as the mocks)."""
    out = {}
    for role, component in (("guidance", guidance), ("regularizer", regularizer)):
        model = getattr(component, "model", None)
        if model is not None:
            out[role] = {"name": str(getattr(model, "name", "")), "fingerprint": str(getattr(model, "fingerprint", ""))}
    return out


def check_recipe_models(expected: dict[str, dict[str, str]], actual: dict[str, dict[str, str]]) -> None:
    """The loaded models are the recipe's: the same roles, names and fingerprints.

    Raises:
        ConfigError: a model missing or changed; one line naming it.
    """
    for role, want in expected.items():
        have = actual.get(role)
        if have is None:
            raise ConfigError(f"the recipe's {role} model {want.get('name')!r} is not in this run; rerun with the "
                              "recipe's pipeline")  # fmt: skip
        if have.get("fingerprint") != want.get("fingerprint") or have.get("name") != want.get("name"):
            raise ConfigError(f"the {role} model {have.get('name')!r} is not the recipe's (fingerprint "
                              f"{str(have.get('fingerprint'))[:16]!r}, the recipe has {want.get('name')!r} "
                              f"{str(want.get('fingerprint'))[:16]!r}); restore its files to rerun the edit")  # fmt: skip


__all__ = ["RecipeRun", "check_recipe_models", "held_logs", "model_fingerprints", "recipe_run"]
