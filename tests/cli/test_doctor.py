"""``gaussedit doctor``: every line ok or a warning that says why on this machine; a dependency outside its range
is an error with the pip line; --json for scripts."""

from __future__ import annotations

import json
import re
from importlib import metadata

import pytest

from gaussedit.cli.main import main
from gaussedit.diagnostics import Finding


def _findings(capsys, *args: str) -> tuple[int, list[dict]]:
    code = main(["doctor", "--json", *args])
    return code, json.loads(capsys.readouterr().out)


def test_this_machine_is_ok_or_says_why(capsys) -> None:
    code, findings = _findings(capsys)
    assert code == 0
    checks = {f["check"] for f in findings}
    assert {"python", "tokenizers", "torch", "plugins", "cpu kernels", "torch threads", "onnxruntime", "CUDA",
            "ffmpeg"} <= checks  # fmt: skip
    for f in findings:
        assert f["status"] in ("ok", "warning"), f
        if f["status"] == "warning":
            assert f["fix"], f  # a warning says what to do
    cuda = next(f for f in findings if f["check"] == "CUDA")
    import torch

    assert cuda["status"] == ("ok" if torch.cuda.is_available() else "warning")


def test_the_table_is_one_line_per_check(capsys) -> None:
    assert main(["doctor"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines and all(line.split()[0] in ("ok", "warning") for line in lines)
    assert any(line.startswith("ok") and " tokenizers: " in line for line in lines)


def test_a_dependency_outside_its_range_is_an_error_with_the_fix(capsys, monkeypatch) -> None:
    real = metadata.version
    monkeypatch.setattr(metadata, "version", lambda name: "0.10.0" if name == "tokenizers" else real(name))
    code, findings = _findings(capsys)
    assert code == 1
    tok = next(f for f in findings if f["check"] == "tokenizers")
    assert tok["status"] == "error" and re.match(r"0\.10\.0, but gaussedit(-onnx)? needs >=0\.15", tok["detail"])
    assert tok["fix"] == "pip install 'tokenizers>=0.15'"


def test_bad_flags_are_one_line(capsys) -> None:
    assert main(["doctor", "--gaussians", "0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--gaussians 0" in err[0]


def test_a_finding_line_and_its_status() -> None:
    assert Finding("ffmpeg", "warning", "not found", "pip install imageio-ffmpeg").line() == (
        "warning  ffmpeg: not found -> pip install imageio-ffmpeg"
    )
    assert Finding("python", "ok", "3.11", "never shown").line() == "ok       python: 3.11"
    with pytest.raises(ValueError):
        Finding("x", "fine", "")  # type: ignore[arg-type]
