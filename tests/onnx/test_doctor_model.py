"""``gaussedit doctor --model``: a tiny export's layout, fingerprint, dtype, twin ops and memory estimate; a broken
export folder is one line and exit 2."""

from __future__ import annotations

import json
import shutil

from gaussedit.cli.main import main


def test_a_tiny_export_is_checked_and_estimated(tiny_export, capsys) -> None:
    made = tiny_export()
    assert main(["doctor", "--model", str(made.folder), "--json"]) in (0, 1)
    findings = {f["check"]: f for f in json.loads(capsys.readouterr().out)}
    for check in ("model layout", "model fingerprint", "model dtype", "model opset", "memory"):
        assert findings[check]["status"] in ("ok", "warning"), findings[check]
    assert findings["model dtype"]["detail"].startswith("float32")
    twins = [f for name, f in findings.items() if name.startswith("twin (")]
    assert len(twins) == 3 and all(f["status"] == "ok" and "every op converts" in f["detail"] for f in twins)
    assert "GiB free" in findings["memory"]["detail"] and "Gaussians" in findings["memory"]["detail"]


def test_a_broken_export_folder_is_one_line_and_exit_2(tiny_export, tmp_path, capsys) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(tiny_export().folder, broken)
    shutil.rmtree(broken / "unet")
    assert main(["doctor", "--model", str(broken)]) == 2
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert out == "" and len(lines) == 1 and "missing unet/model.onnx" in lines[0], err
