"""Test helper: the ``--set`` overrides of a tiny ``sd-mvdream`` edit on tiny exports (32 px renders, 300 initial
points, the timestep milestone after 2 steps), importable from every test as scene_turns is."""

from __future__ import annotations

from pathlib import Path

TINY = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "regularizer_views.width=64", "regularizer_views.height=64", "edit.regularizer.resolution=[64, 64]",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "init.num_points=300",
    "edit.checkpoint_every=2", "edit.timesteps.milestones=[2]",
    "guidance.model_params.intra_op_threads=1", "regularizer.model_params.intra_op_threads=1",
]  # fmt: skip


def edit_overrides(sd_folder: Path, mvdream_folder: Path) -> list[str]:
    """TINY plus the two models' folders: an ``sd-onnx`` export and a 64 px multi-view ``mvdream-onnx`` one."""
    paths = [f"guidance.model_params.path={str(sd_folder)!r}", f"regularizer.model_params.path={str(mvdream_folder)!r}",
             "regularizer.model_params.resolution=[64, 64]"]  # fmt: skip
    return TINY + paths
