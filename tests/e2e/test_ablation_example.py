"""examples/ablation.py prints Table 3's five rows with the mocks, and a second run reads the rows back."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "examples" / "ablation.py"
ROWS = ("full", "w/o initialization", "local-only", "w/o regularization", "w/o refinement")


@pytest.mark.slow
def test_ablation_prints_all_rows_and_resumes(tmp_path: Path) -> None:
    args = [sys.executable, str(SCRIPT), "--out", str(tmp_path / "abl"), "--iterations", "20", "--refine", "4",
            "--views", "2"]  # fmt: skip
    first = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    lines = first.stdout.splitlines()
    table = {line[:22].strip(): line[22:].split() for line in lines[2:]}
    assert tuple(table) == ROWS
    for values in table.values():
        clip, dino = values[0], float(values[1])
        assert clip == "undefined" or -100.0 <= float(clip) <= 100.0
        assert 0.0 <= dino <= 1.0
    reports = sorted(p.parent.name for p in (tmp_path / "abl").glob("*/report.json"))
    assert len(reports) == 5
    second = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert second.returncode == 0, second.stderr
    assert second.stdout == first.stdout  # rows read back from their reports: same table


@pytest.mark.slow
def test_the_local_global_ablation_example_prints_both_rows() -> None:
    """examples/ablation_local_global.py (the engine's context used from outside) runs and prints its figures."""
    script = SCRIPT.parent / "ablation_local_global.py"
    done = subprocess.run([sys.executable, str(script), "--iterations", "6"], capture_output=True, text=True,
                          timeout=600)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = done.stdout.splitlines()[1:]
    assert [row[:22].strip() for row in rows] == ["local-only (p = 1)", "adaptive (p = 0.5)"]
    for row in rows:
        psnr, iou, share, seconds = (float(v) for v in row[22:].split())
        assert psnr > 0 and 0.0 <= iou <= 1.0 and 0.0 <= share <= 1.0 and seconds > 0
