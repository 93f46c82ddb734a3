"""Niantic ``.spz``: agreement with other tools' decodes and encodes (round trips and malformed files:
test_spz.py).

The agreement tests use PlayCanvas splat-transform (npm, pinned below; installed once into the pytest cache, or
taken from ``$GAUSSEDIT_SPLAT_TRANSFORM``, an npm prefix that holds it), the official Niantic library it ships as
WebAssembly (``@adobe/spz``, driven by a small node script written here) and gsply (PyPI). Each skips with a reason
when node/npm, the npm registry, gsply or the shared files are unavailable.

The tolerances are spz_compare.py's.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch
from spz_compare import (
    STEP_QUAT,
    aligned_unit,
    assert_same_decode,
    assert_within_quantisation,
    from_niantic,
    host,
    report,
)

from gaussedit.io import load_scene, spz, spz_write
from gaussedit.scene import Gaussians

SPLAT_TRANSFORM = "@playcanvas/splat-transform@3.7.0"
SPLAT_TRANSFORM_ENV = "GAUSSEDIT_SPLAT_TRANSFORM"
SOURCES = [("scenes", "tile_lod4_sh3.ply"), ("scenes", "fruit_drops_sh3.ply"), ("splat", "plant.splat")]
"""Shared files converted by the agreement tests (SH 3 small and mid-sized, SH 0 large)."""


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


# ====================================================================================== agreement with other tools
@pytest.mark.parametrize("version", [3, 4])
@pytest.mark.parametrize("folder,name", SOURCES, ids=[n for _, n in SOURCES])
def test_splat_transform_spz_files(conversions, tmp_path, folder, name, version):
    """splat-transform's .spz of a shared file: our decode equals its own decode (its .spz -> .ply) and the
    source within the quantisation; Niantic's reference decodes it the same."""
    path = conversions(folder, name, f"spz{version}")
    assert spz.read_spz_packed(path).version == version
    ours = load_scene(path)
    theirs = host(load_scene(conversions(folder, name, f"spz{version}.ply")))
    report(f"{name} v{version}: ours vs splat-transform", assert_same_decode(ours, theirs, "splat-transform decode"))
    source = load_scene(conversions(folder, name, "ply"))  # splat-transform's reading of the shared file
    report(f"{name} v{version}: ours vs source", assert_within_quantisation(ours, source, 12, "vs source"))


@pytest.mark.parametrize("version", [3, 4])
@pytest.mark.parametrize("folder,name", SOURCES[:2], ids=[n for _, n in SOURCES[:2]])
def test_other_tools_read_our_spz(splat_transform, shared_data, tmp_path, folder, name, version):
    """Our .spz, read back by splat-transform (to .ply) and by Niantic's library: the same values as ours."""
    g = load_scene(_shared(shared_data, folder, name))
    path = tmp_path / f"ours.v{version}.spz"
    spz_write.write_spz(g, path, version=version)
    ours = load_scene(path)
    st = host(load_scene(splat_transform.convert(path, tmp_path / "st.ply")))
    report(f"{name} v{version}: splat-transform reads ours", assert_same_decode(ours, st, "splat-transform"))
    ref = from_niantic(niantic_decode(splat_transform, path, tmp_path))
    report(f"{name} v{version}: Niantic reads ours", assert_same_decode(ours, ref, "Niantic"))
    report(f"{name} v{version}: ours vs source", assert_within_quantisation(ours, g, 12, "vs source"))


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
    assert np.max(np.abs(aligned_unit(q1, q2) - q2), initial=0.0) <= 3 * STEP_QUAT + 1e-6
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
    report(f"gsply reads ours v{version}", assert_same_decode(ours, _from_gsply(gsply.read_spz(ours_path)), "gsply"))
    data = gsply.GSData.from_arrays(
        means=g.means.numpy(), scales=g.log_scales.numpy(), quats=g.quats.numpy(), opacities=g.opacity_logits.numpy(),
        sh0=g.sh_dc.numpy(), shN=g.sh_rest.numpy(), format="ply",
    )  # fmt: skip
    theirs_path = tmp_path / "gsply.spz"
    gsply.write_spz(theirs_path, data, version=version)
    theirs = load_scene(theirs_path)
    report(f"we read gsply v{version}", assert_same_decode(theirs, _from_gsply(gsply.read_spz(theirs_path)), "gsply"))
    assert_within_quantisation(theirs, g, 12, "gsply vs source", sh_bits=(8, 8))
