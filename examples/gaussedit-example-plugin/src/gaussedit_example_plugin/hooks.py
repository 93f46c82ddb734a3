"""Example hook plugin: log the loss every N iterations and save the loss curve at the end of an edit.

Its parameters come from the pipeline's ``[hooks.example-loss-logger]`` section (``every = 10``; ``enabled =
false`` switches it off), validated against :class:`CONFIG` and handed over by ``gaussedit_configure``.
Everything else it needs arrives as hook arguments. Its log lines go through the ``gaussedit_example_plugin``
logger, which the gaussedit CLI shows with its own formatting.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

from gaussedit.registry import hookimpl

logger = logging.getLogger(__name__)

LOG_EVERY = 50


@dataclass
class LossLoggerConfig:
    """Parameters of ``[hooks.example-loss-logger]``."""

    every: int = LOG_EVERY
    """Log the loss every this many iterations (and at iteration 1)."""


CONFIG = LossLoggerConfig
_settings = {"every": LOG_EVERY}


@hookimpl
def gaussedit_configure(config: LossLoggerConfig) -> None:
    """Take this run's validated parameters."""
    _settings["every"] = max(1, config.every)


@hookimpl
def gaussedit_iteration_end(step, losses, mode, guidance) -> None:
    if step == 1 or step % _settings["every"] == 0:
        loss = losses.get("loss", float("nan"))
        logger.info("example-loss-logger: step %d (%s, %s) loss %.5f", step, mode, guidance, loss)


@hookimpl
def gaussedit_edit_end(scene, report, out_dir) -> None:
    if out_dir is None:
        return
    curve = list(report.get("loss_curve", {}).get("loss", []))  # the curve is a table of columns
    (out_dir / "example-losses.json").write_text(json.dumps({"losses": curve, "gaussians": len(scene)}))
