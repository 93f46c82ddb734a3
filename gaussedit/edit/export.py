"""The export stage: the edited object as a mesh (``[export] mesh = true``, or the ``mesh`` refinement route).

The mesh is made before any output file is written, so a degenerate edit (no opaque Gaussians, no surface) fails
with its one-line error and leaves no partial outputs; then it is written as ``edited_mesh.<format>`` beside
``edited.ply``.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from gaussedit.run.folder import MESH_FILE

if TYPE_CHECKING:
    from gaussedit.edit.context import EditContext

logger = logging.getLogger(__name__)


@dataclass
class ExportConfig:
    """Mesh export of the edited object at the end of the run (``edited_mesh.<format>``; ``docs/refine.md``).

    Attributes:
        mesh: export a mesh (the ``mesh`` refinement route writes its refined mesh either way).
        format: ``"glb"``, ``"obj"`` or ``"ply"`` (vertex colours in all three).
        resolution: density-grid resolution of the extraction.
        faces: simplify to about this many faces (None: as extracted).
        min_opacity: Gaussians below this opacity are ignored.
    """

    __pydantic_config__ = {"extra": "forbid"}

    mesh: bool = False
    format: Literal["glb", "obj", "ply"] = "glb"
    resolution: int = 128
    faces: int | None = None
    min_opacity: float = 0.05


def prepare_mesh(ctx: "EditContext") -> tuple[Any, str] | None:
    """(trimesh mesh, format) to write for this edit, or None when no mesh is asked for.

    Raises:
        MeshError: the edited Gaussians give no surface (one line).
    """
    stage = ctx.refine_stage
    if stage is not None and stage.config.route == "mesh":
        return stage.baked_mesh(), stage.config.format
    export = ctx.config.export
    if not export.mesh:
        return None
    from gaussedit.mesh.extract import extract_mesh

    mesh = extract_mesh(
        ctx.edited(), resolution=export.resolution, min_opacity=export.min_opacity, target_faces=export.faces
    )
    return mesh, export.format


def write_mesh(prepared: tuple[Any, str] | None, out_dir: Path) -> Path | None:
    """Write a :func:`prepare_mesh` result into the run folder; returns its path."""
    if prepared is None:
        return None
    from gaussedit.mesh.extract import save_mesh

    mesh, fmt = prepared
    path = Path(out_dir) / f"{MESH_FILE}.{fmt}"
    save_mesh(mesh, path)
    logger.info("mesh of the edited object: %s (%d vertices, %d faces)", path, len(mesh.vertices), len(mesh.faces))
    return path
