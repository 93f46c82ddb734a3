"""Write the scene of the example jobs file: the demo's blue cube on a checkerboard ground plane, as scene.ply here.

    python examples/batch/make_scene.py
    gaussedit batch examples/batch/jobs.toml --out batch-output --workers 2
"""

from __future__ import annotations

from pathlib import Path

from gaussedit.io import save_scene
from gaussedit.scene.procedural import cube_on_ground

if __name__ == "__main__":
    demo = cube_on_ground()
    path = Path(__file__).resolve().parent / "scene.ply"
    save_scene(demo.gaussians, path)
    print(f"wrote {path}: {len(demo.gaussians)} Gaussians; the cube is {demo.roi_spec}")
