"""The bad-input corpus (issue 12): every command, every way a user gets an input wrong.

Each case runs one command line in a workspace folder of inputs (good and bad files) and asserts the contract of
the README: exit code 2, exactly one line on stderr that says what is wrong (``gaussedit CMD: error: ...``, no
traceback), and nothing new or changed in the workspace (a snapshot of every file's bytes and modification time
before and after), so inputs are never modified and no partial output is left.

Most cases run in-process (``gaussedit.cli.main.main``) for speed; the ``render`` table also runs as real
processes (:func:`test_render_bad_inputs_as_processes`), as a user's shell would.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gaussedit.cli.main import main

REPO = Path(__file__).resolve().parents[2]
ROI = "box:-0.55,-0.55,0.025,0.55,0.55,1.1"
EDIT = ["edit", "scene.ply", "--config", "mock", "--roi", ROI, "--prompt", "a red sphere", "--iterations", "2",
        "--out", "run", "--set", "edit.resolution=[32, 32]"]  # fmt: skip
RENDER = ["render", "scene.ply", "--out", "views", "--views", "1", "--size", "16"]
LEARN = ["concept", "learn", "--images", "images", "--category", "horse", "--out", "c.safetensors",
         "--config", "mock-concept", "--steps", "1"]  # fmt: skip
EVAL = ["eval", "scene.ply", "scene.ply", "--prompt-original", "a cube", "--prompt-edit", "a ball", "--views", "1",
        "--size", "16", "--out", "eval"]  # fmt: skip
MESH = ["export-mesh", "scene.ply", "mesh.glb", "--roi", ROI, "--resolution", "8"]


def _with(base: list[str], flag: str, value: str | None) -> list[str]:
    """``base`` with ``flag``'s value replaced (or the flag dropped when ``value`` is None, or added)."""
    out = list(base)
    if flag in out:
        i = out.index(flag)
        if value is None:
            del out[i : i + 2]
        else:
            out[i + 1] = value
    elif value is not None:
        out += [flag, value]
    return out


def _set(base: list[str], item: str) -> list[str]:
    return [*base, "--set", item]


# (id, argv, regex the error line must match)
CASES: list[tuple[str, list[str], str]] = [
    # ---------------------------------------------------------------- info
    ("info-missing", ["info", "nope.ply"], r"nope\.ply"),
    ("info-empty", ["info", "empty.ply"], r"empty\.ply"),
    ("info-truncated", ["info", "truncated.ply"], r"truncated\.ply"),
    ("info-lying-count", ["info", "lying.ply"], r"lying\.ply"),
    ("info-huge-count", ["info", "huge.ply"], r"huge\.ply"),
    ("info-nan", ["info", "nan.ply"], r"nan\.ply"),
    ("info-nan-json", ["info", "--json", "nan.ply"], r"nan\.ply"),
    ("info-not-ply", ["info", "notply.ply"], r"notply\.ply"),
    ("info-unknown-suffix", ["info", "scene.txt"], r"unknown scene format"),
    ("info-folder", ["info", "images"], r"images"),
    ("info-odd-splat", ["info", "odd.splat"], r"odd\.splat"),
    ("info-compressed-no-data", ["info", "nodata.compressed.ply"], r"nodata\.compressed\.ply"),
    ("info-no-args", ["info"], r"required: scene"),
    # ---------------------------------------------------------------- convert
    ("convert-exists", ["convert", "scene.ply", "other.ply"], r"already exists; pass --force"),
    ("convert-into-itself", ["convert", "scene.ply", "scene.ply"], r"is the input file"),
    ("convert-bad-suffix", ["convert", "scene.ply", "out.xyz"], r"unknown scene format"),
    ("convert-compressed-out", ["convert", "scene.ply", "out.compressed.ply"], r"compressed PLY is not supported"),
    ("convert-no-folder", ["convert", "scene.ply", "missing/out.ply"], r"does not exist"),
    ("convert-nan-input", ["convert", "nan.ply", "out.ply"], r"nan\.ply"),
    ("convert-truncated-input", ["convert", "truncated.ply", "out.splat"], r"truncated\.ply"),
    # ---------------------------------------------------------------- render
    ("render-size-huge", _with(RENDER, "--size", "100000000"), r"--size 100000000x100000000 needs at least"),
    ("render-size-small", _with(RENDER, "--size", "4"), r"--size at least 8"),
    ("render-views-zero", _with(RENDER, "--views", "0"), r"--views must be at least 1"),
    ("render-elevation-nan", _with(RENDER, "--elevation", "nan"), r"--elevation.*finite"),
    ("render-elevation-huge", _with(RENDER, "--elevation", "1e9"), r"--elevation 1e\+09: expected degrees in"),
    ("render-fov-180", _with(RENDER, "--fov", "180"), r"--fov 180: expected degrees in \(0, 180\)"),
    ("render-radius-negative", _with(RENDER, "--radius", "-1"), r"--radius -1: expected a positive distance"),
    ("render-background-range", _with(RENDER, "--background", "2,0,0"), r"--background"),
    ("render-background-word", _with(RENDER, "--background", "red"), r"--background"),
    ("render-cameras-not-utf8", _with(RENDER, "--cameras", "latin1.json"),
     r"latin1\.json: not UTF-8 text \(byte 0xe9 at offset \d+"),
    ("render-cameras-bad-json", _with(RENDER, "--cameras", "bad.json"), r"bad\.json: not valid JSON"),
    ("render-cameras-missing", _with(RENDER, "--cameras", "nope.json"), r"nope\.json"),
    ("render-renderer-unknown", _with(RENDER, "--renderer", "warp"), r"unknown renderer 'warp'"),
    ("render-scene-missing", ["render", "nope.ply", "--out", "views2"], r"nope\.ply"),
    ("render-views-exist", ["render", "scene.ply", "--out", "rendered", "--views", "1", "--size", "16"],
     r"already holds rendered views"),
    # ---------------------------------------------------------------- edit
    ("edit-config-not-utf8", _with(EDIT, "--config", "latin1.toml"),
     r"latin1\.toml: not UTF-8 text \(byte 0xe9 at offset \d+ cannot be decoded\); save the pipeline file as UTF-8"),
    ("edit-config-bad-toml", _with(EDIT, "--config", "broken.toml"), r"broken\.toml: invalid TOML"),
    ("edit-config-missing", _with(EDIT, "--config", "nope.toml"), r"nope\.toml.*does not exist"),
    ("edit-config-unknown", _with(EDIT, "--config", "nope"), r"unknown pipeline 'nope'"),
    ("edit-device-cuda", _set(EDIT, "device=cuda"), r"device: 'cuda' is not usable|device"),
    ("edit-device-unknown", _set(EDIT, "device=gpu"), r"device: expected 'cpu', 'cuda', 'cuda:N' or 'mps'"),
    ("edit-lr-nan", _set(EDIT, "edit.lr.means=nan"), r"edit\.lr\.means: must be a finite number, got nan"),
    ("edit-lr-inf", _set(EDIT, "edit.lr.opacity=inf"), r"edit\.lr\.opacity: must be a finite number, got inf"),
    ("edit-lr-overflow", _set(EDIT, "edit.lr.means=1e39"), r"edit\.lr\.means: must be in \[0, 1000\]"),
    ("edit-lr-negative", _set(EDIT, "edit.lr.scales=-1"), r"edit\.lr\.scales: must be in \[0, 1000\]"),
    ("edit-refine-lr-negative", _set(EDIT, "refine.lr.sh_dc=-0.5"), r"refine\.lr\.sh_dc: must be in"),
    ("edit-stages-no-initialize", _set(EDIT, 'stages.order=["optimize"]'), r"stages\.order must start with 'initialize'"),
    ("edit-stages-after-refine", _set(EDIT, 'stages.order=["initialize", "refine", "optimize"]'),
     r"stages\.order has the built-in stages as"),
    ("edit-stages-unknown", _set(EDIT, 'stages.order=["initialize", "optimize", "no-such-stage"]'), r"no-such-stage"),
    ("edit-stages-params-orphan", _set(EDIT, "stages.params.ghost.steps=1"), r"stages\.params\.ghost: no such stage"),
    ("edit-stages-order-type", _set(EDIT, "stages.order=3"), r"stages\.order"),
    ("edit-cfg-nan", _set(EDIT, "guidance.cfg_scale=nan"), r"guidance\.cfg_scale: must be a finite number, got nan"),
    ("edit-resolution-huge", _set(EDIT, "edit.resolution=[100000, 100000]"), r"edit\.resolution: the image size"),
    ("edit-resolution-small", _set(EDIT, "edit.resolution=[4, 4]"), r"edit\.resolution"),
    ("edit-p-local", _set(EDIT, "edit.p_local=2"), r"edit\.p_local: is a probability"),
    ("edit-background", _set(EDIT, "edit.background=[2, 0, 0]"), r"edit\.background"),
    ("edit-timesteps", _set(EDIT, "edit.timesteps.ranges=[[0.9, 0.1]]"), r"edit\.timesteps"),
    ("edit-typo-key", _set(EDIT, "edit.iteratons=5"), r"did you mean 'iterations'"),
    ("edit-set-no-equals", _set(EDIT, "edit.iterations"), r"expected KEY\.PATH=VALUE"),
    ("edit-renderer-unknown", _set(EDIT, "renderer.name=warp"), r"unknown renderer 'warp'"),
    ("edit-wrong-type", _set(EDIT, "edit.batch_size=many"), r"edit\.batch_size"),
    ("edit-iterations-negative", _with(EDIT, "--iterations", "-1"), r"iterations"),
    ("edit-roi-three-numbers", _with(EDIT, "--roi", "box:1,2,3"), r"has 3 numbers; expected 6"),
    ("edit-roi-empty", _with(EDIT, "--roi", "box:5,5,5,6,6,6"), r"contains none of the scene's"),
    ("edit-roi-nan", _with(EDIT, "--roi", "box:nan,0,0,1,1,1"), r"ROI"),
    ("edit-roi-kind", _with(EDIT, "--roi", "cone:1,2,3"), r"ROI"),
    ("edit-roi-inverted", _with(EDIT, "--roi", "box:1,1,1,0,0,0"), r"ROI"),
    ("edit-no-prompt", _with(EDIT, "--prompt", None), r"no prompt given"),
    ("edit-scene-nan", ["edit", "nan.ply", *EDIT[2:]], r"nan\.ply"),
    ("edit-scene-missing", ["edit", "nope.ply", *EDIT[2:]], r"nope\.ply"),
    ("edit-out-busy", _with(EDIT, "--out", "busy"), r"is not empty"),
    ("edit-resume-missing", ["edit", "--resume", "nothing"], r"no such folder"),
    ("edit-resume-no-checkpoint", ["edit", "--resume", "busy"], r"checkpoint"),
    ("edit-resume-damaged-file", ["edit", "--resume", "damaged/checkpoints/step-000002.safetensors"],
     r"step-000002\.safetensors"),
    ("edit-image-missing", [*EDIT, "--image", "nope.png", "--category", "ball"], r"nope\.png"),
    ("edit-missing-config", ["edit", "scene.ply", "--out", "run"], r"missing --config"),
    # issue 22: refused before any work, with nothing printed before the line
    ("edit-concept-pickle", [*_with(EDIT, "--config", "mock-concept"), "--set", 'concept.path="raw.bin"'],
     r"raw\.bin: not a torch file of tensors that loads safely"),
    ("edit-out-file", _with(EDIT, "--out", "other.ply"), r"--out 'other\.ply' is a file"),
    ("edit-out-unwritable", _with(EDIT, "--out", "/sys/gaussedit-corpus/run"), r"cannot write in '/sys'"),
    ("edit-resume-another-scene", ["edit", "another.ply", "--resume", "done"], r"different input scene"),
    ("edit-resume-changed-scene", ["edit", "changed.ply", "--resume", "done"], r"different input scene"),
    ("edit-resume-iterations-below", ["edit", "scene.ply", "--resume", "done", "--iterations", "1"],
     r"at iteration 2, past --iterations 1"),
    ("render-out-file", _with(RENDER, "--out", "other.ply"), r"--out 'other\.ply' is a file"),
    ("render-out-unwritable", _with(RENDER, "--out", "/sys/gaussedit-corpus"), r"cannot write in '/sys'"),
    ("demo-out-file", ["demo", "--out", "other.ply", "--iterations", "2"], r"--out 'other\.ply' is a file"),
    ("demo-out-unwritable", ["demo", "--out", "/sys/gaussedit-corpus", "--iterations", "2"], r"cannot write in '/sys'"),
    # ---------------------------------------------------------------- demo
    ("demo-iterations-zero", ["demo", "--out", "demo", "--iterations", "0"], r"iterations"),
    ("demo-out-busy", ["demo", "--out", "busy"], r"is not empty"),
    # ---------------------------------------------------------------- plugins, pipelines
    ("plugins-kind-unknown", ["plugins", "--kind", "no-such-kind"], r"--kind 'no-such-kind' is not a plugin kind"),
    ("plugins-kind-plural", ["plugins", "--kind", "renderers"], r"did you mean 'renderer'"),
    ("pipelines-show-unknown", ["pipelines", "show", "nope"], r"nope"),
    # ---------------------------------------------------------------- concept learn, eval, export-mesh
    ("learn-not-an-image", LEARN, r"bad\.png"),
    ("learn-no-images", _with(LEARN, "--images", "empty-folder"), r"empty-folder"),
    ("learn-steps-nan-lr", _with(LEARN, "--lr", "nan"), r"--lr"),
    ("learn-existing-out", _with(LEARN, "--out", "other.ply"), r"other\.ply"),
    ("eval-missing-edited", [*EVAL[:2], "nope.ply", *EVAL[3:]], r"nope\.ply"),
    ("eval-fov-inf", _with(EVAL, "--fov", "inf"), r"--fov"),
    ("eval-up-unknown", _with(EVAL, "--up", "sideways"), r"--up.*invalid choice"),
    ("eval-encoders-not-utf8", _with(EVAL, "--encoders", "latin1.toml"), r"latin1\.toml: not UTF-8"),
    ("mesh-resolution-tiny", _with(MESH, "--resolution", "2"), r"resolution"),
    ("mesh-level-nan", _with(MESH, "--level", "nan"), r"--level"),
    ("mesh-missing-scene", ["export-mesh", "nope.ply", "mesh.glb", "--roi", ROI], r"nope\.ply"),
    ("mesh-exists", ["export-mesh", "scene.ply", "other.ply", "--roi", ROI], r"other\.ply"),
]  # fmt: skip


def _snapshot(root: Path) -> dict[str, tuple[str, int]]:
    """Relative path -> (sha256, mtime_ns) of every file, and '<dir>/' entries for folders."""
    out: dict[str, tuple[str, int]] = {}
    for path in sorted(root.rglob("*")):
        rel = path.relative_to(root).as_posix()
        if path.is_dir():
            out[rel + "/"] = ("", 0)
        else:
            out[rel] = (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns)
    return out


def _ply_header(count: int, names: list[str], fmt: str = "binary_little_endian") -> bytes:
    props = "".join(f"property float {n}\n" for n in names)
    return f"ply\nformat {fmt} 1.0\nelement vertex {count}\n{props}end_header\n".encode()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """The workspace template: good and bad input files (copied per test)."""
    from gaussedit.io import save_scene
    from gaussedit.scene.procedural import cube_on_ground

    root = tmp_path_factory.mktemp("corpus-inputs")
    scene = cube_on_ground(face_resolution=6, ground_spacing=0.25)
    save_scene(scene.gaussians, root / "scene.ply")
    save_scene(scene.gaussians, root / "other.ply")
    good = (root / "scene.ply").read_bytes()
    (root / "empty.ply").write_bytes(b"")
    (root / "truncated.ply").write_bytes(good[: len(good) * 2 // 3])
    header_end = good.index(b"end_header\n") + len(b"end_header\n")
    count = re.search(rb"element vertex (\d+)", good[:header_end])
    assert count is not None
    n = int(count.group(1))
    (root / "lying.ply").write_bytes(good.replace(f"element vertex {n}\n".encode(), f"element vertex {n * 3}\n".encode(), 1))
    (root / "huge.ply").write_bytes(good.replace(f"element vertex {n}\n".encode(), b"element vertex 1000000000000000\n", 1))
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3"]  # fmt: skip
    row = np.full((1, len(names)), 0.5, dtype="<f4")
    row[0, 0] = np.nan
    (root / "nan.ply").write_bytes(_ply_header(1, names) + row.tobytes())
    (root / "notply.ply").write_text("this is not a scene\n")
    (root / "scene.txt").write_text("x y z\n0 0 0\n")
    (root / "odd.splat").write_bytes(b"\0" * 33)
    (root / "nodata.compressed.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement chunk 4\nproperty float min_x\nelement vertex 1024\n"
        b"property uint packed_position\nend_header\n"
    )
    (root / "latin1.json").write_bytes('{"camera_angle_x": 0.7, "note": "caf\u00e9", "frames": []}'.encode("latin-1"))
    (root / "bad.json").write_text('{"frames": [}')
    (root / "latin1.toml").write_bytes('description = "caf\u00e9"\n'.encode("latin-1"))
    (root / "broken.toml").write_text("[edit\niterations = 2\n")
    (root / "images").mkdir()
    (root / "images" / "bad.png").write_bytes(b"not a png at all")
    (root / "empty-folder").mkdir()
    (root / "busy").mkdir()
    (root / "busy" / "keep.txt").write_text("mine")
    (root / "rendered").mkdir()
    (root / "rendered" / "view_000.png").write_bytes(b"an old render")
    import dataclasses
    import pickle

    from gaussedit.edit import load_edit_config, run_edit

    with open(root / "raw.bin", "wb") as f:  # a plain pickle, not torch.save's format (torch warns on its protocol)
        pickle.dump({"<v1>": [0.1, 0.2]}, f, protocol=4)
    means = scene.gaussians.means.clone()
    means[0, 0] += 1e-3  # one coordinate of one Gaussian: a changed scene
    changed = dataclasses.replace(scene.gaussians, means=means)
    save_scene(changed, root / "changed.ply")
    save_scene(cube_on_ground(face_resolution=5, ground_spacing=0.25).gaussians, root / "another.ply")
    config = load_edit_config("mock", ["edit.resolution=[32, 32]", "refine.iterations=0"], roi=ROI, prompt="a ball",
                              iterations=2)  # fmt: skip
    run_edit(root / "scene.ply", config, out_dir=root / "done")  # a finished run with its checkpoint, to resume
    damaged = root / "damaged" / "checkpoints"
    damaged.mkdir(parents=True)
    (damaged / "step-000002.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json")
    return root


@pytest.fixture
def workspace(inputs, tmp_path, monkeypatch) -> Path:
    import shutil

    ws = tmp_path / "ws"
    shutil.copytree(inputs, ws)
    monkeypatch.chdir(ws)
    return ws


def _run_in_process(argv: list[str], capsys) -> tuple[int, str]:
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse usage errors
        code = exc.code if isinstance(exc.code, int) else 1
    return code, capsys.readouterr().err


def _check(code: int, err: str, pattern: str, before: dict, after: dict) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, f"exit code {code}, stderr:\n{err}"
    assert "Traceback" not in err, err
    assert len(lines) == 1, f"{len(lines)} stderr lines:\n{err}"
    assert re.match(r"^gaussedit [\w -]+: error: ", lines[0]), lines[0]
    assert re.search(pattern, lines[0]), f"{pattern!r} not in {lines[0]!r}"
    assert after == before, f"workspace changed: {set(after.items()) ^ set(before.items())}"


def test_the_corpus_is_large_and_covers_every_command():
    ids = [case[0] for case in CASES]
    assert len(ids) == len(set(ids)) and len(CASES) >= 60
    commands = {case[1][0] for case in CASES}
    assert commands >= {"info", "convert", "render", "edit", "demo", "plugins", "pipelines", "concept", "eval",
                        "export-mesh"}  # fmt: skip


@pytest.mark.parametrize("argv, pattern", [case[1:] for case in CASES], ids=[case[0] for case in CASES])
def test_bad_input_exits_2_with_one_line_and_changes_nothing(workspace, capsys, argv, pattern):
    if any(arg.startswith("/sys/") for arg in argv) and not Path("/sys/kernel").is_dir():
        pytest.skip("needs /sys (a folder nobody can write in, root included)")
    before = _snapshot(workspace)
    code, err = _run_in_process(argv, capsys)
    _check(code, err, pattern, before, _snapshot(workspace))


RENDER_PROCESS_CASES = [case for case in CASES if case[1][0] == "render"]


@pytest.mark.parametrize("argv, pattern", [case[1:] for case in RENDER_PROCESS_CASES],
                         ids=[case[0] for case in RENDER_PROCESS_CASES])  # fmt: skip
def test_render_bad_inputs_as_processes(workspace, argv, pattern):
    before = _snapshot(workspace)
    env = {**os.environ, "COLUMNS": "400"}
    result = subprocess.run([sys.executable, "-m", "gaussedit", *argv], capture_output=True, text=True, env=env,
                            cwd=workspace, timeout=300)  # fmt: skip
    _check(result.returncode, result.stderr, pattern, before, _snapshot(workspace))
