"""Example hook plugin: log the loss every N iterations and save the loss curve at the end of an edit.

The plugin is an object, :data:`LOSS_LOGGER`, named by the entry point ``gaussedit_example_plugin.hooks:LOSS_LOGGER``
(pluggy registers it; its methods marked ``@hookimpl`` are the hooks). Its per-run state lives on the object and is
set afresh by ``gaussedit_configure`` at the start of every run, never in module globals, so two runs in one
process (the web editor, batch workers) do not see each other's settings. ``gaussedit plugins`` shows the first
line of the object's docstring (its class's) as the plugin's description.

Its parameters come from the pipeline's ``[hooks.example-loss-logger]`` section (``every = 10``; ``enabled =
false`` switches it off), validated against :attr:`LossLogger.CONFIG`. Everything else it needs arrives as hook
arguments. Its log lines go through the ``gaussedit_example_plugin`` logger, which the gaussedit CLI shows with its
own formatting.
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


class LossLogger:
    """Logs the loss every N iterations and writes example-losses.json at the end of an edit."""

    CONFIG = LossLoggerConfig

    def __init__(self) -> None:
        self.every = LOG_EVERY

    @hookimpl
    def gaussedit_configure(self, config: LossLoggerConfig) -> None:
        """Take this run's validated parameters (called at the start of every run)."""
        self.every = max(1, config.every)

    @hookimpl
    def gaussedit_iteration_end(self, step, losses, mode, guidance) -> None:
        if step == 1 or step % self.every == 0:
            loss = losses.get("loss", float("nan"))
            logger.info("example-loss-logger: step %d (%s, %s) loss %.5f", step, mode, guidance, loss)

    @hookimpl
    def gaussedit_edit_end(self, scene, report, out_dir) -> None:
        if out_dir is None:
            return
        curve = list(report.get("loss_curve", {}).get("loss", []))  # the curve is a table of columns
        (out_dir / "example-losses.json").write_text(json.dumps({"losses": curve, "gaussians": len(scene)}))


LOSS_LOGGER = LossLogger()
"""The hook plugin the entry point names."""
