"""Lifecycle hook specifications (pluggy). The single place that declares every hook.

A hook plugin is any module or object with functions decorated by :data:`hookimpl`, declared under the
entry-point group ``gaussedit.hooks``::

    [project.entry-points."gaussedit.hooks"]
    my-logger = "my_package.hooks"

Hook implementations receive keyword arguments by name and may take any subset of them. Return values are
ignored unless a spec says otherwise. A hook that raises aborts the edit (hooks are part of the run), so
observers should catch their own errors.
"""

from __future__ import annotations

from typing import Any

import pluggy

PROJECT = "gaussedit"

hookspec = pluggy.HookspecMarker(PROJECT)
hookimpl = pluggy.HookimplMarker(PROJECT)


@hookspec
def gaussedit_edit_start(config: Any, scene: Any, edited_count: int, out_dir: Any) -> None:
    """Called once after initialization, before the first iteration.

    Args:
        config: the validated pipeline config (an ``EditPipelineConfig``).
        scene: the combined :class:`~gaussedit.scene.Gaussians` G_all the loop will optimise a part of.
        edited_count: number of Gaussians being edited (G_e).
        out_dir: :class:`pathlib.Path` of the run's output folder, or None for an in-memory run.
    """


@hookspec
def gaussedit_iteration_end(step: int, losses: dict[str, float], mode: str, guidance: str) -> None:
    """Called after each optimisation step.

    Args:
        step: the 1-based number of the iteration that just finished.
        losses: float loss terms of this step (``loss`` is the optimised total).
        mode: "local" (edited Gaussians alone) or "global" (whole scene).
        guidance: "primary" or "regularizer", whichever guidance this step used.
    """


@hookspec
def gaussedit_checkpoint(step: int, path: Any) -> None:
    """Called after a checkpoint file has been written atomically to ``path`` (a :class:`pathlib.Path`)."""


@hookspec
def gaussedit_edit_end(scene: Any, report: dict[str, Any], out_dir: Any) -> None:
    """Called once when the edit finished (not when it was interrupted), with the final scene and run report."""


@hookspec
def gaussedit_configure(config: Any) -> None:
    """Called once per run, before :func:`gaussedit_edit_start`, on each enabled hook plugin alone, with its
    validated ``[hooks.NAME]`` parameters.

    ``config`` is an instance of the plugin's ``CONFIG`` dataclass (a module attribute, or an attribute of the
    registered object) built from the section's keys other than ``enabled``; an
    :class:`~gaussedit.registry.EmptyConfig` when the plugin exports no ``CONFIG``. See docs/hooks.md.
    """
