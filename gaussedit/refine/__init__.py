"""GaussEdit stage 3, texture refinement: SDEdit targets of renders (:mod:`gaussedit.refine.sdedit`, entry point
``sdedit`` in ``gaussedit.refiners``) and the reconstruction against them (``docs/refine.md``).

Importing this package stays light (the entry point loads it); the submodules are imported where used.
"""

from __future__ import annotations

from gaussedit.refine.sdedit import SPEC, SDEditConfig, SDEditRefiner

__all__ = ["SPEC", "SDEditConfig", "SDEditRefiner"]
