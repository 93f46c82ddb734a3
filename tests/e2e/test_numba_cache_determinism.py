"""Same seed, same bytes, whether the cpu renderer's numba kernels are compiled in the process or loaded from the cache.

Two fresh processes run the same short ``gaussedit edit``: the first with an empty ``NUMBA_CACHE_DIR`` (every
kernel is compiled in that process and written to the cache), the second with that now warm cache (every kernel is
loaded from it). Their outputs must be byte-identical. This used to fail every time: the backward pass's gradient
sums allowed reassociation, and numba runs a differently optimised copy of a called kernel in the two cases (see
the module docstring of ``gaussedit_cpu.kernels``); ``make setup`` only hid it by warming the cache once.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

# The settings of tests/e2e/test_cli_edit.py (32 px everywhere), and enough iterations for backward passes of
# both prompt modes and of several batches.
SETTINGS = [
    "edit.resolution=[32, 32]", "view_sampler.width=32", "view_sampler.height=32",
    "guidance.model_params.resolution=[32, 32]", "guidance.model_params.num_points=1024",
    "edit.preview.views=2", "edit.preview.width=32", "edit.preview.height=32", "edit.batch_size=2",
    "edit.log_every=0",
]  # fmt: skip
COMPARED = ("edited.ply", "before.png", "after.png")
# One torch thread in both processes (CPU reductions in torch split by threads), as in tests/conftest.py.
LAUNCHER = (
    "import sys, torch; torch.set_num_threads(1); "
    "from gaussedit.cli.main import main; sys.exit(main(sys.argv[1:]))"
)


def _edit(scene: Path, roi: str, out: Path, cache: Path) -> None:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    sets = [arg for item in SETTINGS for arg in ("--set", item)]
    cmd = [sys.executable, "-c", LAUNCHER, "--quiet", "edit", str(scene), "--config", "mock", "--roi", roi,
           "--prompt", "a red sphere", "--iterations", "6", "--seed", "3", "--out", str(out), *sets]  # fmt: skip
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]


def _cache_files(cache: Path) -> dict[str, int]:
    """Every numba cache file (index .nbi and data .nbc) with its modification time in ns."""
    return {str(p.relative_to(cache)): p.stat().st_mtime_ns for p in cache.rglob("*.nb[ic]")}


@pytest.mark.slow
def test_cold_and_warm_numba_cache_give_the_same_bytes(demo_scene, demo_scene_file, tmp_path):
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    cold, warm = tmp_path / "cold", tmp_path / "warm"

    _edit(demo_scene_file, demo_scene.roi_spec, cold, cache)  # compiles every kernel it runs, fills the cache
    written = _cache_files(cache)
    kernels = {name.split("/")[-1].split("-")[0] for name in written}
    assert {"backward.rasterize_bwd", "backward._bwd_sums_rgb", "projection.project_bwd"} <= kernels, sorted(kernels)

    _edit(demo_scene_file, demo_scene.roi_spec, warm, cache)  # loads them all
    assert _cache_files(cache) == written, "the warm run compiled kernels again instead of loading them"

    for name in COMPARED:
        assert (cold / name).read_bytes() == (warm / name).read_bytes(), name
    a, b = (json.loads((d / "report.json").read_text()) for d in (cold, warm))
    assert a["loss_curve"] == b["loss_curve"] and len(a["loss_curve"]) > 0
    # and the edit did something: the scene changed
    from gaussedit.io import load_scene

    before, after = load_scene(demo_scene_file), load_scene(cold / "edited.ply")
    assert len(before) != len(after) or not torch.equal(before.sh_dc, after.sh_dc)
