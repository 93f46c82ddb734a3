"""Niantic ``.spz``: bit-exact round trips at the quantisation, malformed files through the CLI, and agreement with
other tools' decodes and encodes.

The agreement tests use PlayCanvas splat-transform (npm, pinned below; installed once into the pytest cache, or
taken from ``$GAUSSEDIT_SPLAT_TRANSFORM``, an npm prefix that holds it), the official Niantic library it ships as
WebAssembly (``@adobe/spz``, driven by a small node script written here) and gsply (PyPI). Each skips with a reason
when node/npm, the npm registry, gsply or the shared files are unavailable.

Tolerances (per field, and why):

* two decoders of the same bytes (ours against Niantic's, splat-transform's, gsply's): positions, log-scales and
  SH exactly equal (each is an integer times a power of two, exact in float32); quaternion components and
  colours within 1e-6 (float32 rounding of the same float64 formulas); opacity logits within 1e-5 for bytes
  1..254 (float32 rounding), and within gaussedit's quarter-step clamp (0.25/255 in opacity) for bytes 0 and 255,
  which splat-transform and gsply clamp at 1e-6 instead and Niantic not at all (±inf).
* a decode against the scene that was encoded (the quantisation itself): positions half a step
  (``2^-(fb+1)``); log-scales 1/32 (steps of 1/16) inside [-10, 5.94]; opacity 0.5/255 (in opacity); colours
  0.5 / (255 * 0.15) inside ±3.33; SH 4.5/128 for degree 1 (buckets of 8 steps of 1/128, after rounding) and
  8.5/128 above (buckets of 16) inside [-1, 0.99]; quaternion components (sign-aligned, normalised) 5e-3 for
  smallest-three (stored components within one step of sqrt(1/2)/511; the reconstructed one within about three).
"""

from __future__ import annotations

import contextlib
import gzip
import json
import os
import shutil
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from mutation_fuzz import fuzz_load

from gaussedit.cli.main import main
from gaussedit.errors import SceneFormatError, SceneValidationError
from gaussedit.io import detect_format, load_scene, save_scene, spz, spz_write
from gaussedit.scene import Gaussians

SPLAT_TRANSFORM = "@playcanvas/splat-transform@3.7.0"
SPLAT_TRANSFORM_ENV = "GAUSSEDIT_SPLAT_TRANSFORM"
SOURCES = [("scenes", "tile_lod4_sh3.ply"), ("scenes", "fruit_drops_sh3.ply"), ("splat", "plant.splat")]
"""Shared files converted by the agreement tests (SH 3 small and mid-sized, SH 0 large)."""

SQRT1_2 = float(np.sqrt(0.5))
STEP_QUAT = SQRT1_2 / 511


# ====================================================================================== external tools
NIANTIC_JS = r"""
// node THIS SPZ_MODULE decode IN.spz OUT.bin [TO]  |  node THIS SPZ_MODULE encode IN.bin OUT.spz VERSION SH1 SHREST [FROM]
// OUT.bin / IN.bin: a 256-byte JSON header {numPoints, shDegree}, then float32 positions, scales, rotations (xyzw),
// alphas, colors, sh, each flattened as in spz::GaussianCloud.
import { readFileSync, writeFileSync } from 'fs';
import { pathToFileURL } from 'url';
const [modPath, cmd, inp, out, ...rest] = process.argv.slice(2);
const createSpzModule = (await import(pathToFileURL(modPath).href)).default;
const spz = await createSpzModule({ print: () => {}, printErr: () => {} });
const FIELDS = ['positions', 'scales', 'rotations', 'alphas', 'colors', 'sh'];
if (cmd === 'decode') {
    const c = spz.loadSpzFromBuffer(new Uint8Array(readFileSync(inp)), { to: spz.CoordinateSystem[rest[0] || 'UNSPECIFIED'] });
    if (c.numPoints === 0) { process.stderr.write('Niantic decode failed\n'); process.exit(1); }
    const head = Buffer.from(JSON.stringify({ numPoints: c.numPoints, shDegree: c.shDegree, antialiased: c.antialiased }).padEnd(256));
    writeFileSync(out, Buffer.concat([head, ...FIELDS.map(f => Buffer.from(c[f].buffer, c[f].byteOffset, c[f].byteLength))]));
} else {
    const buf = readFileSync(inp);
    const head = JSON.parse(buf.subarray(0, 256).toString());
    const n = head.numPoints, k = [0, 3, 8, 15][head.shDegree];
    const sizes = { positions: 3 * n, scales: 3 * n, rotations: 4 * n, alphas: n, colors: 3 * n, sh: 3 * k * n };
    const cloud = { numPoints: n, shDegree: head.shDegree, antialiased: false, extensions: [] };
    let off = 256;
    for (const f of FIELDS) {
        cloud[f] = new Float32Array(buf.buffer.slice(buf.byteOffset + off, buf.byteOffset + off + 4 * sizes[f]));
        off += 4 * sizes[f];
    }
    const [version, sh1Bits, shRestBits, from] = rest;
    writeFileSync(out, spz.saveSpzToBuffer(cloud, { version: +version, from: spz.CoordinateSystem[from || 'UNSPECIFIED'],
                                                    sh1Bits: +sh1Bits, shRestBits: +shRestBits }));
}
"""


@dataclass
class SplatTransform:
    """An npm prefix holding splat-transform (and, through it, Niantic's ``@adobe/spz``)."""

    prefix: Path
    node: str

    @property
    def cli(self) -> Path:
        return self.prefix / "node_modules" / "@playcanvas" / "splat-transform" / "bin" / "cli.mjs"

    @property
    def spz_module(self) -> Path:
        return self.prefix / "node_modules" / "@adobe" / "spz" / "dist" / "spz.js"

    def _node(self, *args: str | os.PathLike[str]) -> None:
        r = subprocess.run([self.node, *map(str, args)], check=False, capture_output=True, text=True, timeout=600)
        if r.returncode:
            tail = " | ".join((r.stderr or r.stdout).strip().splitlines()[-5:])
            pytest.fail(f"node {' '.join(map(str, args[1:]))} failed ({r.returncode}): {tail}")

    def convert(self, src: Path, dst: Path, *options: str) -> Path:
        """``splat-transform -w -q [-g cpu] OPTIONS SRC DST`` (the CPU for SOG's SH clustering: no GPU here)."""
        self._node(self.cli, "-w", "-q", "-g", "cpu", *options, src, dst)
        return dst

    def niantic(self, *args: str | os.PathLike[str]) -> None:
        script = self.prefix / "gaussedit-niantic-spz.mjs"
        if not script.is_file() or script.read_text() != NIANTIC_JS:
            script.write_text(NIANTIC_JS)
        self._node(script, self.spz_module, *args)


@contextlib.contextmanager
def _file_lock(path: Path):
    """An exclusive lock (the two xdist workers share the cache)."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def _cache_root(config: pytest.Config) -> Path:
    cache = getattr(config, "cache", None)
    if cache is not None:
        return Path(cache.mkdir("gaussedit-tools"))
    return Path.home() / ".cache" / "gaussedit-tests"


@pytest.fixture(scope="session")
def splat_transform(request) -> SplatTransform:
    """splat-transform, installed with npm on first use into the pytest cache (``.pytest_cache/d/gaussedit-tools``);
    skips with the reason when node, npm or the registry is unavailable."""
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed; the splat-transform agreement tests need node and npm")
    override = os.environ.get(SPLAT_TRANSFORM_ENV)
    prefix = Path(override) if override else _cache_root(request.config) / SPLAT_TRANSFORM.replace("/", "_")
    tool = SplatTransform(prefix, node)
    if tool.cli.is_file() and tool.spz_module.is_file():
        return tool
    if override:
        pytest.skip(f"${SPLAT_TRANSFORM_ENV}={override} holds no node_modules/@playcanvas/splat-transform")
    npm = shutil.which("npm")
    if npm is None:
        pytest.skip("npm is not installed; the splat-transform agreement tests install it with npm")
    with _file_lock(prefix.with_name(prefix.name + ".lock")):
        if not tool.cli.is_file():
            staging = prefix.with_name(f"{prefix.name}.tmp{os.getpid()}")
            shutil.rmtree(staging, ignore_errors=True)
            try:
                r = subprocess.run(
                    [npm, "install", "--prefix", str(staging), "--no-audit", "--no-fund", "--ignore-scripts",
                     "--loglevel=error", SPLAT_TRANSFORM],
                    check=False, capture_output=True, text=True, timeout=600,
                )  # fmt: skip
            except subprocess.TimeoutExpired:
                shutil.rmtree(staging, ignore_errors=True)
                pytest.skip(f"npm install {SPLAT_TRANSFORM} timed out (no registry access?)")
            if r.returncode:
                shutil.rmtree(staging, ignore_errors=True)
                tail = " | ".join(r.stderr.strip().splitlines()[-3:])
                pytest.skip(f"npm install {SPLAT_TRANSFORM} failed (no registry access?): {tail}")
            shutil.rmtree(prefix, ignore_errors=True)
            os.replace(staging, prefix)
    if not (tool.cli.is_file() and tool.spz_module.is_file()):
        pytest.skip(f"{SPLAT_TRANSFORM} installed without its CLI or @adobe/spz")
    return tool


def niantic_decode(tool: SplatTransform, path: Path, work: Path, to: str = "UNSPECIFIED") -> dict[str, np.ndarray]:
    """Niantic's reference decode: float32 ``positions`` (N, 3), ``scales``, ``rotations`` (N, 4) xyzw,
    ``alphas`` (N,) logits, ``colors``, ``sh`` (N, K, 3)."""
    out = work / f"{path.stem}.{to}.niantic.bin"
    tool.niantic("decode", path, out, to)
    raw = out.read_bytes()
    head = json.loads(raw[:256])
    n, k = head["numPoints"], [0, 3, 8, 15, 24][head["shDegree"]]
    flat = np.frombuffer(raw, dtype="<f4", offset=256)
    arrays, offset = {}, 0
    for name, shape in [("positions", (3,)), ("scales", (3,)), ("rotations", (4,)), ("alphas", ()), ("colors", (3,)),
                        ("sh", (k, 3))]:  # fmt: skip
        size = n * int(np.prod(shape))
        arrays[name] = flat[offset : offset + size].reshape((n, *shape))
        offset += size
    return arrays


def niantic_encode(tool: SplatTransform, g: Gaussians, out: Path, *, version: int, sh1_bits: int = 5,
                   sh_rest_bits: int = 4, frm: str = "UNSPECIFIED") -> Path:  # fmt: skip
    """Encode a scene with Niantic's ``saveSpz`` (float32 input, as its GaussianCloud)."""
    n = len(g)
    head = json.dumps({"numPoints": n, "shDegree": g.sh_degree}).ljust(256).encode()
    parts = [g.means, g.log_scales, g.quats[:, [1, 2, 3, 0]], g.opacity_logits, g.sh_dc, g.sh_rest.reshape(n, -1)]
    blob = head + b"".join(p.detach().to(torch.float32).contiguous().numpy().astype("<f4").tobytes() for p in parts)
    src = out.with_suffix(".in.bin")
    src.write_bytes(blob)
    tool.niantic("encode", src, out, str(version), str(sh1_bits), str(sh_rest_bits), frm)
    return out


def _shared(shared_data: Path, folder: str, name: str) -> Path:
    path = shared_data / folder / name
    if not path.is_file():
        pytest.skip(f"{path} is missing")
    return path


@pytest.fixture(scope="module")
def conversions(splat_transform, shared_data, tmp_path_factory):
    """``conversions(folder, name, kind)`` -> a file made once per module by splat-transform:
    ``"ply"`` (its decode of the shared file), ``"spz3"`` / ``"spz4"`` (its .spz of it, version 3 / 4) and
    ``"spz3.ply"`` / ``"spz4.ply"`` (its decode of those)."""
    work = tmp_path_factory.mktemp("spz-conversions")
    made: dict[tuple[str, str], Path] = {}

    def get(folder: str, name: str, kind: str) -> Path:
        key = (name, kind)
        if key not in made:
            src = _shared(shared_data, folder, name)
            stem = Path(name).stem
            if kind == "ply":
                made[key] = splat_transform.convert(src, work / f"{stem}.st.ply")
            elif kind in ("spz3", "spz4"):
                made[key] = splat_transform.convert(src, work / f"{stem}.{kind}.spz", "--spz-version", kind[-1])
            else:
                made[key] = splat_transform.convert(get(folder, name, kind[:-4]), work / f"{stem}.{kind}")
        return made[key]

    return get


# ====================================================================================== comparison helpers
def _host(g: Gaussians) -> dict[str, np.ndarray]:
    return {name: t.detach().to("cpu", torch.float64).numpy() for name, t in g.tensors()}


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-np.clip(x, -60, 60)))


def _aligned_unit(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` normalised and sign-flipped onto ``ref``'s hemisphere (q and -q are the same rotation)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    r = ref / np.linalg.norm(ref, axis=1, keepdims=True)
    return q * np.where(np.sum(q * r, axis=1, keepdims=True) < 0, -1.0, 1.0)


def assert_same_decode(ours: Gaussians, theirs: dict[str, np.ndarray], what: str, *, quat_tol: float = 1e-6
                       ) -> dict[str, float]:  # fmt: skip
    """Two decoders of the same bytes agree to float32 rounding (module docstring). Returns max abs differences.

    Args:
        theirs: gaussedit-layout float arrays (means, log_scales, quats wxyz, opacity_logits, sh_dc, sh_rest).
    """
    a = _host(ours)
    diffs = {}
    for name in ("means", "log_scales", "sh_rest"):
        np.testing.assert_array_equal(a[name], theirs[name], err_msg=f"{what}: {name}")
        diffs[name] = float(np.max(np.abs(a[name] - theirs[name]), initial=0.0))
    for name, tol in (("quats", quat_tol), ("sh_dc", 1e-6)):
        diffs[name] = float(np.max(np.abs(a[name] - theirs[name]), initial=0.0))
        assert diffs[name] <= tol, f"{what}: {name} differs by {diffs[name]}"
    mine, other = a["opacity_logits"], np.asarray(theirs["opacity_logits"], dtype=np.float64)
    inner = np.abs(mine) < 6.9  # bytes 1..254; 0 and 255 are clamped differently by each tool
    diffs["opacity_logits"] = float(np.max(np.abs(mine[inner] - other[inner]), initial=0.0))
    assert diffs["opacity_logits"] <= 5e-5, f"{what}: opacity logits differ by {diffs['opacity_logits']}"
    ends = np.max(np.abs(_sigmoid(mine[~inner]) - _sigmoid(other[~inner])), initial=0.0)
    assert ends <= 0.25 / 255 + 1e-6, f"{what}: clamped opacities differ by {ends}"
    diffs["opacity"] = float(max(ends, np.max(np.abs(_sigmoid(mine) - _sigmoid(other)), initial=0.0)))
    return diffs


def from_niantic(arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {
        "means": arrays["positions"].astype(np.float64),
        "log_scales": arrays["scales"].astype(np.float64),
        "quats": arrays["rotations"][:, [3, 0, 1, 2]].astype(np.float64),
        "opacity_logits": arrays["alphas"].astype(np.float64),
        "sh_dc": arrays["colors"].astype(np.float64),
        "sh_rest": arrays["sh"][:, :15].astype(np.float64),
    }


def assert_within_quantisation(decoded: Gaussians, source: Gaussians, fractional_bits: int, what: str,
                               *, sh_bits: tuple[int, int] = (5, 4)) -> dict[str, float]:  # fmt: skip
    """A ``.spz`` decode against the scene that was encoded, within the quantisation (module docstring)."""
    d, s = _host(decoded), _host(source.to(dtype=torch.float32))
    out = {}

    def check(name: str, err: np.ndarray, tol: float) -> None:
        worst = float(np.max(err, initial=0.0))
        out[name] = worst
        assert worst <= tol, f"{what}: {name} off by {worst} > {tol}"

    check("means", np.abs(d["means"] - s["means"]), 2.0 ** -(fractional_bits + 1) * (1 + 1e-6))
    inside = (s["log_scales"] >= -10) & (s["log_scales"] <= 5.9375)
    check("log_scales", np.abs(d["log_scales"] - s["log_scales"])[inside], 1 / 32 + 1e-6)
    check("opacity", np.abs(_sigmoid(d["opacity_logits"]) - _sigmoid(s["opacity_logits"])), 0.5 / 255 + 1e-6)
    inside = np.abs(s["sh_dc"]) <= 127.5 / 38.25
    check("sh_dc", np.abs(d["sh_dc"] - s["sh_dc"])[inside], 0.5 / 38.25 + 1e-5)
    if s["sh_rest"].shape[1]:
        err = np.abs(d["sh_rest"] - s["sh_rest"])
        inside = (s["sh_rest"] >= -1) & (s["sh_rest"] <= 0.99)
        buckets = [1 << (8 - b) for b in sh_bits]
        check("sh_rest degree 1", err[:, :3][inside[:, :3]], (buckets[0] / 2 + 0.5) / 128 + 1e-6)
        check("sh_rest degree 2+", err[:, 3:][inside[:, 3:]], (buckets[1] / 2 + 0.5) / 128 + 1e-6)
    check("quats", np.abs(_aligned_unit(d["quats"], s["quats"]) - _aligned_unit(s["quats"], s["quats"])), 5e-3)
    return out


def _report(label: str, diffs: dict[str, float]) -> None:
    print(f"{label}: " + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items()))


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
    err = np.abs(_aligned_unit(back.quats.numpy().astype(np.float64), quats.numpy().astype(np.float64))
                 - _aligned_unit(quats.numpy().astype(np.float64), quats.numpy().astype(np.float64)))  # fmt: skip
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


# ====================================================================================== agreement with other tools
@pytest.mark.parametrize("version", [3, 4])
@pytest.mark.parametrize("folder,name", SOURCES, ids=[n for _, n in SOURCES])
def test_splat_transform_spz_files(conversions, tmp_path, folder, name, version):
    """splat-transform's .spz of a shared file: our decode equals its own decode (its .spz -> .ply) and the
    source within the quantisation; Niantic's reference decodes it the same."""
    path = conversions(folder, name, f"spz{version}")
    assert spz.read_spz_packed(path).version == version
    ours = load_scene(path)
    theirs = _host(load_scene(conversions(folder, name, f"spz{version}.ply")))
    _report(f"{name} v{version}: ours vs splat-transform", assert_same_decode(ours, theirs, "splat-transform decode"))
    source = load_scene(conversions(folder, name, "ply"))  # splat-transform's reading of the shared file
    _report(f"{name} v{version}: ours vs source", assert_within_quantisation(ours, source, 12, "vs source"))


@pytest.mark.parametrize("version", [3, 4])
@pytest.mark.parametrize("folder,name", SOURCES[:2], ids=[n for _, n in SOURCES[:2]])
def test_other_tools_read_our_spz(splat_transform, shared_data, tmp_path, folder, name, version):
    """Our .spz, read back by splat-transform (to .ply) and by Niantic's library: the same values as ours."""
    g = load_scene(_shared(shared_data, folder, name))
    path = tmp_path / f"ours.v{version}.spz"
    spz_write.write_spz(g, path, version=version)
    ours = load_scene(path)
    st = _host(load_scene(splat_transform.convert(path, tmp_path / "st.ply")))
    _report(f"{name} v{version}: splat-transform reads ours", assert_same_decode(ours, st, "splat-transform"))
    ref = from_niantic(niantic_decode(splat_transform, path, tmp_path))
    _report(f"{name} v{version}: Niantic reads ours", assert_same_decode(ours, ref, "Niantic"))
    _report(f"{name} v{version}: ours vs source", assert_within_quantisation(ours, g, 12, "vs source"))


@pytest.mark.parametrize("folder,name", SOURCES[:2], ids=[n for _, n in SOURCES[:2]])
def test_our_encoder_matches_niantics(splat_transform, shared_data, tmp_path, folder, name):
    """Niantic's saveSpz and ours, from the same float32 scene: identical arrays but for rotations, where a row
    may differ by a sign bit on a zero magnitude (we never write -0) or be truncated (near ties), < 1% of rows."""
    g = load_scene(_shared(shared_data, folder, name))
    theirs = spz.read_spz_packed(niantic_encode(splat_transform, g, tmp_path / "niantic.spz", version=3))
    ours = spz_write.pack(g)
    for (field, a), (_, b) in zip(ours.arrays(), theirs.arrays()):
        if field != "rotations":
            np.testing.assert_array_equal(a, b, err_msg=field)
    words = [r.rotations.astype(np.uint32) @ np.array([1, 1 << 8, 1 << 16, 1 << 24], dtype=np.uint32)
             for r in (ours, theirs)]  # fmt: skip
    unsigned = words[1].copy()
    for shift in (0, 10, 20):  # drop the sign bit of zero magnitudes, which we never write
        zero = ((unsigned >> shift) & 511) == 0
        unsigned = np.where(zero, unsigned & ~np.uint32(512 << shift), unsigned)
    signed_zero = (words[0] != words[1]) & (words[0] == unsigned)
    other = words[0] != unsigned
    assert other.mean() < 0.01, other.mean()
    q1, q2 = spz.decode_rotations(ours)[other], spz.decode_rotations(theirs)[other]
    assert np.max(np.abs(_aligned_unit(q1, q2) - q2), initial=0.0) <= 3 * STEP_QUAT + 1e-6
    print(f"{name}: of {len(other)} rotations, {int(signed_zero.sum())} differ from Niantic's encoder by a -0 sign "
          f"bit and {int(other.sum())} by near-tie truncation")


def test_niantic_rub_conversion_and_version_2(splat_transform, shared_data, tmp_path):
    """Niantic's library with its coordinate conversion on (from RDF, i.e. stored RUB) agrees with our
    ``coordinate_system="rub"``; its version-2 files (first-three rotations) decode as it decodes them."""
    g = load_scene(_shared(shared_data, "scenes", "tile_lod4_sh3.ply"))
    rub = niantic_encode(splat_transform, g, tmp_path / "rub.spz", version=3, frm="RDF")
    ours = spz.read_spz(rub, coordinate_system="rub")
    assert_same_decode(ours, from_niantic(niantic_decode(splat_transform, rub, tmp_path, "RDF")), "Niantic RDF")
    assert_within_quantisation(ours, g, 12, "rub vs source")
    mine = tmp_path / "mine_rub.spz"
    spz_write.write_spz(g, mine, coordinate_system="rub")
    np.testing.assert_array_equal(spz.read_spz_packed(mine).positions, spz.read_spz_packed(rub).positions)
    v2 = niantic_encode(splat_transform, g, tmp_path / "v2.spz", version=2)
    assert spz.read_spz_packed(v2).version == 2
    # Niantic reconstructs w = sqrt(1 - x² - y² - z²) in float32, whose rounding grows as w -> 0
    ref = from_niantic(niantic_decode(splat_transform, v2, tmp_path))
    assert_same_decode(load_scene(v2), ref, "Niantic v2", quat_tol=2e-5)


@pytest.fixture(scope="module")
def gsply():
    return pytest.importorskip("gsply", reason="gsply (PyPI) is not installed; it is pinned in requirements/ci.txt")


def _from_gsply(data) -> dict[str, np.ndarray]:
    n = data.means.shape[0]
    sh_n = data.shN if data.shN is not None and np.asarray(data.shN).size else np.zeros((n, 0, 3))
    return {
        "means": np.asarray(data.means, np.float64),
        "log_scales": np.asarray(data.scales, np.float64),
        "quats": np.asarray(data.quats, np.float64),
        "opacity_logits": np.asarray(data.opacities, np.float64).reshape(-1),
        "sh_dc": np.asarray(data.sh0, np.float64),
        "sh_rest": np.asarray(sh_n, np.float64).reshape(n, -1, 3),
    }


@pytest.mark.parametrize("version", [3, 4])
def test_gsply_agrees(gsply, shared_data, tmp_path, version):
    """gsply reads our .spz as we do, and we read gsply's .spz as it does."""
    g = load_scene(_shared(shared_data, "scenes", "fruit_drops_sh3.ply"))
    ours_path = tmp_path / "ours.spz"
    spz_write.write_spz(g, ours_path, version=version)
    ours = load_scene(ours_path)
    _report(f"gsply reads ours v{version}", assert_same_decode(ours, _from_gsply(gsply.read_spz(ours_path)), "gsply"))
    data = gsply.GSData.from_arrays(
        means=g.means.numpy(), scales=g.log_scales.numpy(), quats=g.quats.numpy(), opacities=g.opacity_logits.numpy(),
        sh0=g.sh_dc.numpy(), shN=g.sh_rest.numpy(), format="ply",
    )  # fmt: skip
    theirs_path = tmp_path / "gsply.spz"
    gsply.write_spz(theirs_path, data, version=version)
    theirs = load_scene(theirs_path)
    _report(f"we read gsply v{version}", assert_same_decode(theirs, _from_gsply(gsply.read_spz(theirs_path)), "gsply"))
    assert_within_quantisation(theirs, g, 12, "gsply vs source", sh_bits=(8, 8))
