"""``gaussedit ui``: a local web editor on viser (docs/ui.md).

* :mod:`gaussedit.ui.paths`: the folders the browser may name files in, and the checks that keep it there.
* :mod:`gaussedit.ui.roi_model`: the ROI the user drags (box, rotated box, sphere), its spec string and count.
* :mod:`gaussedit.ui.splats`: Gaussians -> viser's splat arrays.
* :mod:`gaussedit.ui.worker`: ``gaussedit edit`` in a subprocess; Stop (SIGINT), Resume, progress from checkpoints.
* :mod:`gaussedit.ui.state`: the editor's state and actions, without web code (unit-tested).
* :mod:`gaussedit.ui.app`: the viser page (the only module importing viser: ``pip install gaussedit[ui]``).

Importing this package imports neither viser nor torch.
"""

DEFAULT_UP = "auto"
"""``--up`` when not given: the scene's cameras, else an estimate from the scene
(:func:`gaussedit.io.scene_source.detect_scene_up`), as ``gaussedit edit`` and ``render`` do."""
