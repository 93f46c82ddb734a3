"""The root fixes of issue 12, each at its one place: text files, devices, image-memory bounds, logs on stderr."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from gaussedit.devices import check_device
from gaussedit.errors import CameraFormatError, ConfigError, GaussEditError
from gaussedit.render.budget import available_memory_bytes, check_image_size, format_bytes, image_buffer_bytes
from gaussedit.render.errors import RenderInputError
from gaussedit.text_files import read_text_file


# ------------------------------------------------------------------------------------------------ text files
def test_text_files_are_utf8_with_the_bom_dropped(tmp_path):
    path = tmp_path / "a.toml"
    path.write_bytes(b"\xef\xbb\xbfname = \"caf\xc3\xa9\"\n")
    assert read_text_file(path) == 'name = "café"\n'


def test_not_utf8_names_the_file_the_byte_and_its_offset(tmp_path):
    path = tmp_path / "t.json"
    path.write_bytes(b'{"a": "caf\xe9"}')
    with pytest.raises(CameraFormatError) as exc:
        read_text_file(path, what="cameras file", error=CameraFormatError)
    assert str(exc.value) == f"{path}: not UTF-8 text (byte 0xe9 at offset 10 cannot be decoded); save the cameras " \
                             "file as UTF-8"  # fmt: skip
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf{\xff}")  # the offset counts from the start of the file, BOM included
    with pytest.raises(GaussEditError, match=r"byte 0xff at offset 4 "):
        read_text_file(bom)


def test_missing_folders_and_oversized_files_are_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match=r"nope\.toml: cannot read the pipeline file \(No such file"):
        read_text_file(tmp_path / "nope.toml", what="pipeline file", error=ConfigError)
    with pytest.raises(ConfigError, match=r"is a folder, expected a pipeline file"):
        read_text_file(tmp_path, what="pipeline file", error=ConfigError)
    big = tmp_path / "big.json"
    big.write_bytes(b" " * 2048)
    with pytest.raises(GaussEditError, match=r"2048 bytes is too large for a text file \(at most 1024\)"):
        read_text_file(big, max_bytes=1024)


def test_every_reader_of_user_text_goes_through_the_one_reader():
    """No module of the package reads text with ``read_text`` or ``json.load(open(...))`` on its own."""
    root = Path(__file__).resolve().parents[2]
    offenders = []
    for path in [*(root / "gaussedit").rglob("*.py"), *(root / "plugins").rglob("*.py")]:
        text = path.read_text(encoding="utf-8")
        for needle in (".read_text(", "json.load(", "tomllib.load("):
            if needle in text and path.name != "text_files.py":
                offenders.append(f"{path.relative_to(root)}: {needle}")
    # importlib.resources reads of files shipped in the package itself are not user input
    offenders = [o for o in offenders if not o.startswith("gaussedit/config/pipeline.py: .read_text(")]
    assert offenders == []


# ------------------------------------------------------------------------------------------------ devices
def test_devices_are_checked_when_the_pipeline_is_built():
    assert check_device("cpu") == torch.device("cpu")
    with pytest.raises(ConfigError, match=r"^device: expected 'cpu', 'cuda', 'cuda:N' or 'mps', got 'gpu'$"):
        check_device("gpu")
    with pytest.raises(ConfigError, match=r"expected 'cpu', got 'cpu:1'"):
        check_device("cpu:1")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match=r"^device: 'cuda:0' is not usable \(.*\); set device = 'cpu'"):
            check_device("cuda:0")
    else:
        with pytest.raises(ConfigError, match=r"does not exist; this machine has \d+ CUDA device"):
            check_device(f"cuda:{torch.cuda.device_count()}")


def test_the_engine_refuses_an_unusable_device_before_any_work():
    from dataclasses import replace

    from gaussedit.edit import load_edit_config, run_edit
    from gaussedit.scene.procedural import cube_on_ground

    small_scene = cube_on_ground(face_resolution=4, ground_spacing=0.5)
    cfg = replace(load_edit_config("mock", roi=small_scene.roi_spec, prompt="a red sphere"), device="cuda:7")
    if torch.cuda.device_count() > 7:
        pytest.skip("this machine has eight GPUs")
    with pytest.raises(ConfigError, match=r"device: 'cuda:7'"):
        run_edit(small_scene.gaussians, cfg)


# ------------------------------------------------------------------------------------------------ image memory
def test_image_sizes_are_bounded_by_the_memory_they_need():
    assert image_buffer_bytes(10, 10, cameras=2, channels=3) == 200 * (4 * 8 + 8)
    assert available_memory_bytes() is None or available_memory_bytes() > 0
    check_image_size(256, 256, cameras=4)
    with pytest.raises(RenderInputError, match=r"^--size 100000000x100000000 needs at least .*PiB of image memory "
                                               r"but .* is available; choose a smaller --size$"):  # fmt: skip
        check_image_size(10**8, 10**8, what="--size", fix="choose a smaller --size")
    assert format_bytes(1536) == "1.5 KiB" and format_bytes(3 * 1024**5) == "3 PiB"


def test_the_renderer_itself_refuses_a_size_that_cannot_fit():
    from gaussedit.registry import Registry

    renderer = Registry().create("renderer", "cpu")
    n = 4
    args = dict(
        means=torch.zeros(n, 3), quats=torch.tensor([[1.0, 0, 0, 0]]).repeat(n, 1), scales=torch.full((n, 3), 0.1),
        opacities=torch.full((n,), 0.5), colors=torch.rand(n, 3), viewmats=torch.eye(4)[None],
        Ks=torch.tensor([[[100.0, 0, 50], [0, 100.0, 50], [0, 0, 1]]]),
    )  # fmt: skip
    with pytest.raises(RenderInputError, match=r"image size 10000000x10000000 needs at least"):
        renderer.rasterize(**args, width=10**7, height=10**7)


# ------------------------------------------------------------------------------------------------ logs
def test_logs_go_to_stderr_so_json_on_stdout_parses(tmp_path):
    """A PLY with an extra element makes the reader warn; ``info --json`` must still print parseable JSON."""
    from gaussedit.io import save_scene
    from gaussedit.scene.procedural import cube_on_ground

    plain = tmp_path / "plain.ply"
    save_scene(cube_on_ground(face_resolution=2, ground_spacing=1.0).gaussians, plain)
    data = plain.read_bytes()
    head, _, body = data.partition(b"end_header\n")
    path = tmp_path / "extra.ply"
    path.write_bytes(head + b"element camera 1\nproperty float fx\nend_header\n" + body + b"\x00\x00\x80\x3f")
    env = {**os.environ, "COLUMNS": "300"}
    result = subprocess.run([sys.executable, "-m", "gaussedit", "info", "--json", str(path)], capture_output=True,
                            text=True, env=env, timeout=300)  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "ignoring PLY elements camera" in result.stderr
    assert json.loads(result.stdout)["count"] > 0
