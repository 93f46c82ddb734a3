"""Segmenters: a rendered view and clicks (or a box) -> a 2D mask (:class:`Segmenter`, group
``gaussedit.segmenters``); the built-in one is ``region-grow`` (:mod:`gaussedit.segment.region_grow`). Lifting
the masks to Gaussians is :mod:`gaussedit.select`."""

from gaussedit.segment.protocol import SegmentPrompt, Segmenter

__all__ = ["SegmentPrompt", "Segmenter"]
