"""INRIA PLY: bit-exact round trips, extras, normals, property order, ASCII / big-endian / float64 input."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import torch
from plyfile import PlyData, PlyElement

from gaussedit.errors import SceneFormatError
from gaussedit.io import load_scene, save_scene
from gaussedit.io.ply import read_ply, vertex_records, write_ply
from gaussedit.scene import VALID_SH_REST, Gaussians

STANDARD_HEAD = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
STANDARD_TAIL = ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]


def _header_names(path) -> list[str]:
    data = path.read_bytes()
    header = data[: data.index(b"end_header")].decode("ascii").splitlines()
    return [line.split()[-1] for line in header if line.startswith("property")]


def _write_plain(path, columns: dict[str, np.ndarray], *, text: bool = False, byte_order: str = "<") -> None:
    """Write a vertex element with exactly the given columns (order and dtypes) using plyfile."""
    n = len(next(iter(columns.values())))
    records = np.empty(n, dtype=[(k, v.dtype) for k, v in columns.items()])
    for k, v in columns.items():
        records[k] = v
    PlyData([PlyElement.describe(records, "vertex")], text=text, byte_order=byte_order).write(str(path))


def _columns(g: Gaussians) -> dict[str, np.ndarray]:
    """Scene fields as INRIA columns (no normals), float32."""
    cols = {}
    for i, a in enumerate("xyz"):
        cols[a] = g.means[:, i].numpy()
    for i in range(3):
        cols[f"f_dc_{i}"] = g.sh_dc[:, i].numpy()
    k = g.sh_rest.shape[1]
    for c in range(3):
        for j in range(k):
            cols[f"f_rest_{c * k + j}"] = g.sh_rest[:, j, c].numpy()
    cols["opacity"] = g.opacity_logits.numpy()
    for i in range(3):
        cols[f"scale_{i}"] = g.log_scales[:, i].numpy()
    for i in range(4):
        cols[f"rot_{i}"] = g.quats[:, i].numpy()
    return cols


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_round_trip_is_bit_exact_for_every_sh_degree(tmp_path, random_scene, degree):
    g = random_scene(n=64, degree=degree, seed=degree)
    path = tmp_path / f"sh{degree}.ply"
    save_scene(g, path)
    g2 = load_scene(path)
    assert g2.sh_degree == degree
    assert g.equal(g2)
    again = tmp_path / "again.ply"
    save_scene(g2, again)
    assert again.read_bytes() == path.read_bytes()


def test_standard_header_layout(tmp_path, random_scene):
    g = random_scene(n=5, degree=1)
    g.extras["zz_label"] = np.arange(5, dtype=np.int32)
    g.extras["aa_weight"] = np.linspace(0, 1, 5).astype(np.float64)
    path = tmp_path / "layout.ply"
    save_scene(g, path)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty float x\n")
    expected = STANDARD_HEAD + [f"f_rest_{i}" for i in range(9)] + STANDARD_TAIL + ["zz_label", "aa_weight"]
    assert _header_names(path) == expected
    header = path.read_bytes().split(b"end_header\n")[0].decode()
    assert "property int zz_label" in header and "property double aa_weight" in header


def test_sh_rest_uses_channel_major_f_rest(tmp_path):
    """f_rest_0..K-1 are the R channel of coefficients 1..K, then G, then B."""
    n, k = 3, VALID_SH_REST[2]
    g = Gaussians.from_rgb(torch.zeros(n, 3), torch.full((n, 3), 0.5), sh_degree=2)
    cols = _columns(g)
    for j in range(3 * k):
        cols[f"f_rest_{j}"] = np.full(n, j, dtype=np.float32)
    path = tmp_path / "layout.ply"
    _write_plain(path, cols)
    g2 = read_ply(path)
    for c in range(3):
        for j in range(k):
            assert g2.sh_rest[:, j, c].tolist() == [float(c * k + j)] * n


def test_extras_of_several_dtypes_round_trip_with_their_dtype(tmp_path, random_scene, rng):
    g = random_scene(n=40, degree=3, seed=3)
    extras = {
        "u8": rng.integers(0, 256, 40).astype(np.uint8),
        "i8": rng.integers(-128, 128, 40).astype(np.int8),
        "i16": rng.integers(-30000, 30000, 40).astype(np.int16),
        "u16": rng.integers(0, 65535, 40).astype(np.uint16),
        "i32": rng.integers(-(2**31), 2**31 - 1, 40).astype(np.int32),
        "u32": rng.integers(0, 2**32 - 1, 40, dtype=np.uint64).astype(np.uint32),
        "f32": rng.standard_normal(40).astype(np.float32),
        "f64": rng.standard_normal(40),
    }
    g.extras.update(extras)
    path = tmp_path / "extras.ply"
    save_scene(g, path)
    g2 = load_scene(path)
    assert list(g2.extras) == list(extras)
    for key, value in extras.items():
        assert g2.extras[key].dtype == value.dtype
        assert g2.extras[key].tobytes() == value.tobytes()
    assert g.equal(g2)


def test_extras_are_converted_when_ply_cannot_hold_the_dtype(tmp_path, random_scene):
    g = random_scene(n=4)
    g.extras["flag"] = np.array([True, False, True, True])
    g.extras["id"] = np.array([0, 1, 2**31 - 1, -(2**31)], dtype=np.int64)
    g.extras["half"] = np.array([0.5, 1.0, -2.0, 3.0], dtype=np.float16)
    path = tmp_path / "converted.ply"
    save_scene(g, path)
    g2 = load_scene(path)
    assert g2.extras["flag"].dtype == np.uint8 and g2.extras["flag"].tolist() == [1, 0, 1, 1]
    assert g2.extras["id"].dtype == np.int32 and g2.extras["id"].tolist() == g.extras["id"].tolist()
    assert g2.extras["half"].dtype == np.float32 and g2.extras["half"].tolist() == [0.5, 1.0, -2.0, 3.0]


@pytest.mark.parametrize(
    "name,value,phrase",
    [
        ("big", np.array([2**40, 0, 0, 0], dtype=np.int64), "outside the int32 range"),
        ("cplx", np.zeros(4, dtype=np.complex64), "which PLY cannot store"),
        ("two words", np.zeros(4, dtype=np.float32), "cannot be written to PLY"),
        ("f_rest_99", np.zeros(4, dtype=np.float32), "clashes with a standard PLY property"),
        ("opacity", np.zeros(4, dtype=np.float32), "clashes with a standard PLY property"),
    ],
)
def test_unwritable_extras_raise_and_leave_no_file(tmp_path, random_scene, name, value, phrase):
    g = random_scene(n=4)
    g.extras[name] = value
    path = tmp_path / "bad.ply"
    with pytest.raises(SceneFormatError, match=phrase) as info:
        save_scene(g, path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)
    assert list(tmp_path.iterdir()) == []


def test_normals_kept_when_meaningful_and_written_in_place(tmp_path, random_scene, rng):
    g = random_scene(n=10)
    g.extras["tag"] = np.arange(10, dtype=np.uint8)
    g.extras["nz"] = rng.standard_normal(10).astype(np.float32)
    g.extras["nx"] = np.full(10, -0.0, dtype=np.float32)  # -0.0 is not the zero placeholder: kept
    path = tmp_path / "normals.ply"
    save_scene(g, path)
    assert _header_names(path)[:6] == ["x", "y", "z", "nx", "ny", "nz"]
    assert _header_names(path)[-1] == "tag"
    g2 = load_scene(path)
    assert set(g2.extras) == {"nx", "nz", "tag"}  # ny was written as +0.0 zeros and is dropped again
    assert g2.extras["nz"].tobytes() == g.extras["nz"].tobytes()
    assert g2.extras["nx"].tobytes() == g.extras["nx"].tobytes()
    assert g.equal(g2)


def test_zero_normals_are_dropped_on_read(tmp_path, random_scene):
    g = random_scene(n=6)
    cols = _columns(g)
    cols = {"x": cols.pop("x"), "nx": np.zeros(6, np.float32), "ny": np.zeros(6, np.float32), **cols}
    path = tmp_path / "zeros.ply"
    _write_plain(path, cols)
    g2 = read_ply(path)
    assert g2.extras == {}
    assert g.equal(g2)


def test_shuffled_property_order_reads_by_name(tmp_path, random_scene, rng):
    g = random_scene(n=30, degree=2, seed=7)
    cols = _columns(g)
    cols["extra_a"] = np.arange(30, dtype=np.float32)
    keys = list(cols)
    order = [keys[i] for i in rng.permutation(len(keys))]
    path = tmp_path / "shuffled.ply"
    _write_plain(path, {k: cols[k] for k in order})
    g2 = read_ply(path)
    assert list(g2.extras) == ["extra_a"]
    g.extras["extra_a"] = cols["extra_a"]
    assert g.equal(g2)


def test_ascii_ply_is_read(tmp_path, random_scene):
    g = random_scene(n=12, degree=1, seed=11)
    cols = {k: v.astype(np.float64) for k, v in _columns(g).items()}  # ASCII floats written as doubles
    path = tmp_path / "ascii.ply"
    _write_plain(path, cols, text=True)
    assert path.read_bytes().startswith(b"ply\nformat ascii 1.0\n")
    g2 = load_scene(path)
    assert g.equal(g2)  # float32 -> %.18g text -> float64 -> float32 is exact


def test_big_endian_binary_is_read(tmp_path, random_scene):
    g = random_scene(n=9, degree=3, seed=5)
    path = tmp_path / "big.ply"
    _write_plain(path, _columns(g), byte_order=">")
    assert b"binary_big_endian" in path.read_bytes()[:64]
    assert g.equal(read_ply(path))


def test_float64_properties_convert_to_requested_dtype(tmp_path, random_scene):
    g64 = random_scene(n=20, degree=1, seed=2, dtype=torch.float64)
    cols = {k: v.astype(np.float64) for k, v in _columns(g64).items()}
    path = tmp_path / "double.ply"
    _write_plain(path, cols)
    as64 = read_ply(path, dtype=torch.float64)
    assert as64.dtype == torch.float64 and as64.equal(g64)
    as32 = read_ply(path)
    assert as32.dtype == torch.float32 and as32.equal(g64.to(dtype=torch.float32))


def test_float64_scene_is_written_as_float32(tmp_path, random_scene):
    g = random_scene(n=8, dtype=torch.float64)
    path = tmp_path / "from64.ply"
    write_ply(g, path)
    assert b"property double" not in path.read_bytes()[:2000]
    assert read_ply(path).equal(g.to(dtype=torch.float32))


def test_nan_payloads_survive_a_read_without_validation(tmp_path, random_scene):
    g = random_scene(n=8)
    g.means[2, 1] = float("nan")
    g.log_scales[3, 0] = float("-inf")
    path = tmp_path / "nan.ply"
    PlyData([PlyElement.describe(vertex_records(g), "vertex")]).write(str(path))  # save_scene refuses NaN
    g2 = load_scene(path, validate=False)
    assert g.equal(g2)


def test_empty_scene_round_trips(tmp_path):
    g = Gaussians.empty(sh_degree=3)
    path = tmp_path / "empty.ply"
    save_scene(g, path)
    g2 = load_scene(path)
    assert len(g2) == 0 and g2.sh_degree == 3


def test_vertex_records_are_little_endian_and_ordered(random_scene):
    rec = vertex_records(random_scene(n=3, degree=0))
    assert list(rec.dtype.names) == STANDARD_HEAD + STANDARD_TAIL
    assert all(rec.dtype[name].str == "<f4" for name in rec.dtype.names)


def test_ignored_elements_are_logged(tmp_path, random_scene, caplog):
    g = random_scene(n=3)
    records = vertex_records(g)
    face = np.zeros(1, dtype=[("vertex_indices", "O")])
    face["vertex_indices"][0] = np.array([0, 1, 2], dtype=np.int32)
    elements = [PlyElement.describe(records, "vertex"), PlyElement.describe(face, "face")]
    path = tmp_path / "mesh.ply"
    PlyData(elements, byte_order="<").write(str(path))
    with caplog.at_level(logging.WARNING, logger="gaussedit.io.ply"):
        g2 = load_scene(path)
    assert g.equal(g2)
    assert "ignoring PLY elements face" in caplog.text


def test_integer_standard_properties_are_converted(tmp_path, random_scene):
    g = random_scene(n=4)
    cols = _columns(g)
    cols["x"] = np.array([0, 1, 2, 65535], dtype=np.uint16)
    cols["y"] = np.array([-5, 0, 5, 7], dtype=np.int32)
    path = tmp_path / "ints.ply"
    _write_plain(path, cols)
    g2 = read_ply(path)
    assert g2.means[:, 0].tolist() == [0.0, 1.0, 2.0, 65535.0]
    assert g2.means[:, 1].tolist() == [-5.0, 0.0, 5.0, 7.0]
    assert g2.dtype == torch.float32
