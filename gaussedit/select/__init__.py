"""Selections from views: clicks or a box on one view (a segmenter, :mod:`gaussedit.segment`) or masks on several,
lifted to Gaussians (:mod:`gaussedit.select.lifting`) and finished in 3D (:mod:`gaussedit.select.cleanup`)."""

from gaussedit.select.lifting import LiftConfig, LiftedSelection, render_views, select_from_masks, select_from_prompt

__all__ = ["LiftConfig", "LiftedSelection", "render_views", "select_from_masks", "select_from_prompt"]
