"""Niantic ``.spz``: bit-exact round trips at the quantisation and malformed files through the CLI (agreement with
other tools' decodes and encodes: test_spz_other_tools.py; the tolerances: spz_compare.py).
"""

from __future__ import annotations

import gzip
import shutil
import struct

import numpy as np
import pytest
import torch
from mutation_fuzz import fuzz_load
from spz_compare import SQRT1_2, aligned_unit, assert_within_quantisation, sigmoid

from gaussedit.cli.main import main
from gaussedit.errors import SceneFormatError, SceneValidationError
from gaussedit.io import detect_format, load_scene, save_scene, spz, spz_write
from gaussedit.scene import Gaussians


# ====================================================================================== round trips (no tools)
@pytest.mark.parametrize("version", [3, 4])
@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_round_trip_is_bit_exact_at_the_quantisation(tmp_path, random_scene, version, degree):
    g = random_scene(n=400, degree=degree, seed=degree)
    a, b = tmp_path / "a.spz", tmp_path / "b.spz"
    spz_write.write_spz(g, a, version=version)
    back = spz.read_spz(a)
    assert len(back) == len(g) and back.sh_degree == degree and back.dtype == torch.float32
    # the values read are the decoded quantised values, and writing them again gives the same bytes
    packed = spz.read_spz_packed(a)
    assert packed.version == version and packed.fractional_bits == 12
    expected = spz.unpack(packed)
    for name, t in back.tensors():
        np.testing.assert_array_equal(t.numpy(), expected[name].astype(np.float32), err_msg=name)
    save_scene(back, b)  # by suffix: version 3
    if version == 3:
        assert b.read_bytes() == a.read_bytes()
    spz_write.write_spz(back, b, version=version)
    assert b.read_bytes() == a.read_bytes()
    assert spz.read_spz(b).equal(back)
    assert_within_quantisation(back, g, 12, f"v{version} degree {degree}")


def test_decode_formulas_from_the_bytes(tmp_path, random_scene):
    """The documented decode, checked independently of the module: fixed-point positions, s/16 - 10, colour scale
    0.15, (b - 128) / 128, and the smallest-three layout."""
    g = random_scene(n=64, degree=1, seed=7)
    path = tmp_path / "f.spz"
    spz_write.write_spz(g, path, sh1_bits=8, sh_rest_bits=8)
    raw = gzip.decompress(path.read_bytes())
    magic, version, n, degree, fb, flags, reserved = struct.unpack_from("<IIIBBBB", raw)
    assert (magic, version, n, degree, fb, flags, reserved) == (0x5053474E, 3, 64, 1, 12, 0, 0)
    body = np.frombuffer(raw, np.uint8, offset=16)
    pos, body = body[: 9 * n].reshape(n, 3, 3).astype(np.int64), body[9 * n :]
    alphas, body = body[:n], body[n:]
    colors, body = body[: 3 * n].reshape(n, 3), body[3 * n :]
    scales, body = body[: 3 * n].reshape(n, 3), body[3 * n :]
    rot, body = body[: 4 * n].reshape(n, 4).astype(np.uint64), body[4 * n :]
    sh = body.reshape(n, 3, 3)
    fixed = pos[..., 0] + 256 * pos[..., 1] + 65536 * pos[..., 2]
    fixed = np.where(fixed >= 1 << 23, fixed - (1 << 24), fixed)
    back = spz.read_spz(path, dtype=torch.float64)
    np.testing.assert_array_equal(back.means.numpy(), fixed / 4096.0)
    np.testing.assert_array_equal(back.log_scales.numpy(), scales / 16.0 - 10.0)
    np.testing.assert_allclose(back.sh_dc.numpy(), (colors / 255.0 - 0.5) / 0.15, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(back.sh_rest.numpy(), (sh.astype(np.float64) - 128) / 128)
    np.testing.assert_allclose(torch.sigmoid(back.opacity_logits).numpy(), np.clip(alphas / 255.0, 0.25 / 255, 1 - 0.25 / 255),
                               rtol=0, atol=1e-12)  # fmt: skip
    word = rot[:, 0] | (rot[:, 1] << 8) | (rot[:, 2] << 16) | (rot[:, 3] << 24)
    q_xyzw = back.quats.numpy()[:, [1, 2, 3, 0]]
    for i in range(n):
        largest = int(word[i] >> 30)
        assert q_xyzw[i, largest] >= 0
        others = [j for j in range(4) if j != largest]
        for slot, shift in zip(others, (20, 10, 0)):
            bits = int(word[i] >> shift) & 1023
            value = (bits & 511) / 511 * SQRT1_2 * (-1 if bits & 512 else 1)
            assert abs(q_xyzw[i, slot] - value) < 1e-12
    np.testing.assert_allclose(np.linalg.norm(q_xyzw, axis=1), 1.0, atol=1e-12)


def test_near_tie_rotations_round_trip(tmp_path):
    """Quaternions whose largest components (nearly) tie: the bytes survive a read and a second write."""
    rng = np.random.default_rng(3)
    base = [[1, 0, 0, 0], [0.5, 0.5, 0.5, 0.5], [SQRT1_2, SQRT1_2, 0, 0], [0, SQRT1_2, -SQRT1_2, 0], [1, 1, 1, 0]]
    ties = rng.normal(size=(3000, 4))
    ties[:, 1] = ties[:, 0] * (1 + rng.normal(scale=3e-3, size=3000))  # |w| ~ |x|
    ties[1000:, 2] = ties[1000:, 0] * (1 + rng.normal(scale=3e-3, size=2000))  # and |y|
    quats = torch.tensor(np.concatenate([base, -np.asarray(base, float), ties]), dtype=torch.float32)
    n = quats.shape[0]
    g = Gaussians(torch.zeros(n, 3), torch.full((n, 3), -3.0), quats, torch.zeros(n), torch.zeros(n, 3),
                  torch.zeros(n, 0, 3))  # fmt: skip
    a, b = tmp_path / "a.spz", tmp_path / "b.spz"
    spz_write.write_spz(g, a)
    back = spz.read_spz(a)
    spz_write.write_spz(back, b)
    assert a.read_bytes() == b.read_bytes()
    err = np.abs(aligned_unit(back.quats.numpy().astype(np.float64), quats.numpy().astype(np.float64))
                 - aligned_unit(quats.numpy().astype(np.float64), quats.numpy().astype(np.float64)))  # fmt: skip
    assert err.max() <= 5e-3
    np.testing.assert_allclose(back.quats[:5].numpy(), np.asarray(base, np.float32) / np.linalg.norm(base, axis=1)[:, None],
                               atol=1.5e-3)  # fmt: skip


def test_version_2_files_are_read(tmp_path):
    """Version 2 stores x, y, z as bytes b / 127.5 - 1 (w reconstructed); built by hand here (current writers
    only write 3 and 4; the agreement test below has Niantic's library write one)."""
    n = 3
    positions = np.zeros((n, 3, 3), np.uint8)
    positions[1, 0] = [0x00, 0x10, 0x00]  # x = 4096 / 4096 = 1.0
    positions[2, 1] = [0x00, 0xF0, 0xFF]  # y = -4096 / 4096 = -1.0
    alphas = np.array([0, 128, 255], np.uint8)
    colors = np.full((n, 3), 128, np.uint8)
    scales = np.array([[160, 160, 160], [0, 255, 96], [80, 80, 80]], np.uint8)
    rotations = np.array([[128, 128, 128], [255, 128, 128], [64, 200, 10]], np.uint8)
    raw = struct.pack("<IIIBBBB", 0x5053474E, 2, n, 0, 12, 0, 0) + b"".join(
        a.tobytes() for a in (positions, alphas, colors, scales, rotations)
    )
    path = tmp_path / "v2.spz"
    path.write_bytes(gzip.compress(raw))
    g = load_scene(path, dtype=torch.float64)
    np.testing.assert_array_equal(g.means.numpy(), [[0, 0, 0], [1, 0, 0], [0, -1, 0]])
    np.testing.assert_array_equal(g.log_scales.numpy(), scales / 16.0 - 10.0)
    xyz = rotations / 127.5 - 1
    w = np.sqrt(np.maximum(0, 1 - np.sum(xyz**2, axis=1)))
    np.testing.assert_allclose(g.quats.numpy(), np.column_stack([w, xyz]), atol=1e-12)
    assert g.opacity_logits[0] == pytest.approx(-6.93, abs=0.01) and g.opacity_logits[2] == pytest.approx(6.93, abs=0.01)


def test_degree_4_files_keep_degree_3(tmp_path, caplog):
    n = 2
    sh = np.arange(n * 24 * 3, dtype=np.uint8).reshape(n, 24, 3)
    raw = struct.pack("<IIIBBBB", 0x5053474E, 3, n, 4, 12, 0, 0) + bytes(n * 20) + sh.tobytes()
    path = tmp_path / "d4.spz"
    path.write_bytes(gzip.compress(raw))
    g = load_scene(path, dtype=torch.float64)
    assert g.sh_degree == 3
    np.testing.assert_array_equal(g.sh_rest.numpy(), (sh[:, :15].astype(np.float64) - 128) / 128)
    assert "dropping the SH degree-4 coefficients" in caplog.text


def test_large_scenes_use_fewer_fractional_bits(tmp_path, random_scene):
    g = random_scene(n=50)
    g.means[0] = torch.tensor([5000.0, -3.0, 0.25])
    path = tmp_path / "big.spz"
    spz_write.write_spz(g, path)
    assert spz.read_spz_packed(path).fractional_bits == 10  # 5000 * 2^10 < 2^23 <= 5000 * 2^11
    back = spz.read_spz(path)
    assert_within_quantisation(back, g, 10, "large scene")
    spz_write.write_spz(back, tmp_path / "again.spz")
    assert (tmp_path / "again.spz").read_bytes() == path.read_bytes()
    with pytest.raises(SceneFormatError, match=r"positions reach 5000, beyond the ±2048"):
        spz_write.write_spz(g, tmp_path / "x.spz", fractional_bits=12)
    g.means[0, 0] = 1e7
    with pytest.raises(SceneFormatError, match=r"^\S+huge\.spz: cannot write \.spz: positions reach 1e\+07"):
        save_scene(g, tmp_path / "huge.spz")
    assert not (tmp_path / "huge.spz").exists()


def test_rub_coordinate_system(tmp_path, random_scene):
    """``coordinate_system="rub"``: the file holds (x, -y, -z), quats (w, x, -y, -z), SH times the basis signs."""
    g = random_scene(n=100, degree=3, seed=11)
    path = tmp_path / "rub.spz"
    spz_write.write_spz(g, path, coordinate_system="rub", sh1_bits=8, sh_rest_bits=8)
    raw, rub = spz.read_spz(path, dtype=torch.float64), spz.read_spz(path, coordinate_system="rub", dtype=torch.float64)
    np.testing.assert_array_equal(raw.means.numpy() * [1, -1, -1], rub.means.numpy())
    np.testing.assert_array_equal(raw.quats.numpy() * [1, 1, -1, -1], rub.quats.numpy())
    signs = np.array([-1, -1, 1, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1, 1])  # y z x xy yz 3z²-1 xz x²-y² ...
    np.testing.assert_array_equal(raw.sh_rest.numpy() * signs[:, None], rub.sh_rest.numpy())
    assert_within_quantisation(rub.to(dtype=torch.float32), g, 12, "rub", sh_bits=(8, 8))


def test_dispatch_suffix_and_content(tmp_path, random_scene):
    g = random_scene(n=20, degree=2)
    save_scene(g, tmp_path / "a.SPZ")
    spz_write.write_spz(g, tmp_path / "b.spz", version=4)
    assert detect_format(tmp_path / "a.SPZ") == "spz"
    assert (tmp_path / "b.spz").read_bytes()[:4] == b"NGSP"
    for name in ("a.SPZ", "b.spz"):
        renamed = tmp_path / f"{name}.bin"
        shutil.copy(tmp_path / name, renamed)
        assert detect_format(renamed) == "spz"  # by content: a gzip stream starting with NGSP, or NGSP itself
        assert load_scene(renamed).equal(load_scene(tmp_path / name))
    assert save_scene(g, tmp_path / "c.bin", format="spz") is None and detect_format(tmp_path / "c.bin") == "spz"


def test_empty_scene_and_extras(tmp_path, random_scene, caplog):
    empty = Gaussians.empty(1)
    for version in (3, 4):
        spz_write.write_spz(empty, tmp_path / f"e{version}.spz", version=version)
        back = load_scene(tmp_path / f"e{version}.spz")
        assert len(back) == 0 and back.sh_degree == 1
    g = random_scene(n=5)
    g.extras["tag"] = np.arange(5)
    spz_write.write_spz(g, tmp_path / "x.spz")
    assert ".spz cannot store extras tag; dropped" in caplog.text


def test_non_finite_scenes_are_refused(tmp_path, random_scene):
    g = random_scene(n=5)
    g.log_scales[2, 1] = float("nan")
    with pytest.raises(SceneValidationError, match=r"n\.spz: cannot write \.spz: log_scales has non-finite"):
        save_scene(g, tmp_path / "n.spz")
    assert not (tmp_path / "n.spz").exists()


def test_flags_are_reported(tmp_path, caplog):
    raw = struct.pack("<IIIBBBB", 0x5053474E, 3, 1, 0, 12, 0x3, 0) + bytes(20) + b"extension bytes"
    (tmp_path / "f.spz").write_bytes(gzip.compress(raw))
    assert len(load_scene(tmp_path / "f.spz")) == 1
    assert "antialiased" in caplog.text and "skipping the file's .spz extensions" in caplog.text


# ====================================================================================== malformed files (CLI)
def _valid(version: int) -> bytes:
    g = Gaussians.from_rgb(torch.rand(20, 3, generator=torch.Generator().manual_seed(0)), torch.rand(20, 3), sh_degree=1)
    return spz_write.serialize(spz_write.pack(g, version=version))


def _gz_header(version=3, n=1, degree=0, fb=12, flags=0, body=b"") -> bytes:
    return gzip.compress(struct.pack("<IIIBBBB", 0x5053474E, version, n, degree, fb, flags, 0) + body)


def _v4_edit(offset: int, value: bytes) -> bytes:
    data = bytearray(_valid(4))
    data[offset : offset + len(value)] = value
    return bytes(data)


def _corrupt_first_stream() -> bytes:
    data = bytearray(_valid(4))
    toc_end = 32 + 16 * data[15]
    data[toc_end : toc_end + 4] = b"\x00\x00\x00\x00"  # the zstd frame magic
    return bytes(data)


MALFORMED = {
    # name: (bytes, phrase in the message)
    "empty": (b"", "file is empty (0 bytes)"),
    "not spz": (b"hello, world" * 4, "not a .spz file (neither a gzip stream"),
    "bad gzip": (b"\x1f\x8b\x08\x00" + bytes(range(200)), "corrupt gzip stream"),
    "gzip of something else": (gzip.compress(b"x" * 100), "not a .spz file (magic 0x78787878 inside the gzip stream"),
    "short header": (gzip.compress(b"NGSP"), "inside the 16-byte .spz header"),
    "version 1": (_gz_header(version=1), ".spz version 1 is not supported (version 1, with float16 positions"),
    "version 9": (_gz_header(version=9), ".spz version 9 is not supported"),
    "version 4 in gzip": (_gz_header(version=4), "inside a gzip stream"),
    "sh degree 7": (_gz_header(degree=7), "SH degree 7; expected 0-4"),
    "fractional bits 30": (_gz_header(fb=30), "30 fractional bits"),
    "truncated": (_valid(3)[: len(_valid(3)) // 2], "data ends after"),
    "no gzip trailer": (_valid(3)[:-4], "gzip stream ends without its end marker (truncated?)"),
    "bad crc": (_valid(3)[:-8] + b"\x00\x00\x00\x00" + _valid(3)[-4:], "corrupt gzip stream (Error -3"),
    "count larger than data": (_gz_header(n=1000, body=bytes(40)), "data ends after 40 of 20000 bytes (2 of 1000"),
    "impossible count": (_gz_header(n=2**31 - 1), "more than a"),
    "count beyond int32": (_gz_header(n=2**32 - 1), "more than 2^31 - 1"),
    "v4 header cut": (_valid(4)[:20], "inside the 32-byte .spz header"),
    "v4 version 5": (_v4_edit(4, b"\x05"), ".spz version 5 is not supported"),
    "v4 toc cut": (_valid(4)[:40], "table of contents at byte 32 lies outside"),
    "v4 stream count": (_v4_edit(15, b"\x03"), "header lists 3 data streams; 6 expected"),
    "v4 stream size": (_v4_edit(32 + 8, struct.pack("<Q", 7)), "stream 0 (positions) holds 7 bytes; 180 expected"),
    "v4 stream past end": (_valid(4)[:-10], "runs past the end of the file (truncated?)"),
    "v4 corrupt zstd": (_corrupt_first_stream(), "stream 0 (positions) is not valid zstd data"),
    "v4 trailing bytes": (_valid(4) + b"junk", "4 bytes after the last data stream"),
    "v4 impossible count": (_v4_edit(8, struct.pack("<I", 2**31 - 1)), "more than a"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_files_give_one_line_and_exit_2(tmp_path, capsys, case):
    data, phrase = MALFORMED[case]
    path = tmp_path / "bad.spz"
    path.write_bytes(data)
    code = main(["info", str(path)])
    out, err = capsys.readouterr()
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"gaussedit info: error: {path}: "), lines[0]
    assert phrase in lines[0], lines[0]
    assert "Traceback" not in err and out == ""
    out_path = tmp_path / "out.ply"
    assert main(["convert", str(path), str(out_path)]) == 2
    capsys.readouterr()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.spz"]  # nothing written, no temporary left
    assert path.read_bytes() == data  # the input is never modified


@pytest.mark.parametrize("version", [3, 4])
def test_mutated_files_load_or_refuse_cleanly(tmp_path, version):
    """A light fuzz: truncations, bit flips and byte overwrites of a valid file either load (finite values) or
    raise one line that starts with the path."""
    assert fuzz_load(_valid(version), tmp_path / "m.spz", rounds=150, seed=version)["refused"] > 0
