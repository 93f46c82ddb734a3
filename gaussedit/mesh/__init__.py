"""Meshes from Gaussian scenes, for GaussEdit's stage 3 (texture refinement) and for export.

* :mod:`gaussedit.mesh.extract`: the edited Gaussians -> an opacity-density grid -> marching cubes -> a
  watertight, vertex-coloured :class:`trimesh.Trimesh` in world coordinates (:func:`extract_mesh`), optionally
  decimated; :func:`save_mesh` writes it atomically as ``.glb``, ``.obj`` or ``.ply``.
* :mod:`gaussedit.mesh.raster`: a fixed-geometry rasterizer (face ids and perspective-correct barycentrics per
  pixel, computed once per view) with differentiable vertex-colour and texture shading, and a per-face grid UV
  atlas, so a texture can be optimised against rendered targets without an external unwrapper.

Every user-caused failure raises :class:`MeshError` (a :class:`~gaussedit.errors.GaussEditError`) whose message is
one line saying what is wrong and how to fix it; the CLI turns it into exit code 2.

The submodules are imported lazily by their users (``from gaussedit.mesh.extract import extract_mesh``), so that
importing :mod:`gaussedit.mesh` for :class:`MeshError` stays cheap.
"""

from __future__ import annotations

from gaussedit.errors import GaussEditError


class MeshError(GaussEditError):
    """Mesh extraction, rasterization or export failed because of the input (one-line message)."""


__all__ = ["MeshError"]
