"""Shared settings of the web editor's tests."""

from __future__ import annotations

# The tiny mock edit of tests/e2e/test_cli_edit.py (TINY): 32 px renders, two views per step.
TINY = (
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
    "edit.log_every=0",
)  # fmt: skip
