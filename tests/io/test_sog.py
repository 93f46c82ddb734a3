"""PlayCanvas SOG (version 2, read only): the decode from the bytes, the bundle / meta.json / folder forms, malformed
scenes through the CLI, and agreement with splat-transform's and gsply's decodes of the shared files.

Synthetic scenes are written here with Pillow's lossless WebP encoder (``exact=True`` keeps the colour of
transparent pixels), so the unit tests need no other tool. The agreement tests use splat-transform through the
``splat_transform`` fixture of ``test_spz_other_tools.py`` (same cache, same skips) and gsply with imagecodecs (PyPI).

Tolerances (per field, and why):

* two decoders of the same files (ours against splat-transform's ``.sog -> .ply`` and gsply's): log-scales, colours
  and SH exactly equal (codebook values are float32 numbers in meta.json); positions within 1e-6 * (1 + |x|) and
  quaternion components within 1e-6 (float32 rounding of ``exp``/``sqrt``; gsply decodes in float32); opacity logits
  within 5e-5 for bytes 1..254 (float32 rounding near the ends) and within the quarter-step clamp for bytes 0 and
  255 (each tool clamps differently).
* our decode against the scene splat-transform encoded (matched by position: SOG files are in Morton order):
  positions within one 16-bit step of the log-space range (the writer truncates), plus two float32 ulps of the
  decoded position; quaternion components 0.02 (three components truncated to 8 bits of ``[-1/√2, 1/√2]``, the
  fourth reconstructed); opacity 1/255 (truncated to 8 bits); scales and colours are 256-entry k-means codebooks,
  so no fixed bound: at least 95% of values decode to the codebook entry nearest to the source value (a wrong
  channel or order would give far fewer; splat-transform assigns about 1% of outliers elsewhere); SH (a palette of
  k-means centroids, then a codebook) within an RMS of 0.02.
"""

from __future__ import annotations

import io
import json
import math
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from mutation_fuzz import fuzz_load
from PIL import Image
from spz_compare import host, sigmoid
from test_spz_other_tools import _shared, splat_transform  # noqa: F401 - the shared tool fixture

from gaussedit.cli.main import main
from gaussedit.errors import SceneFormatError
from gaussedit.io import detect_format, load_scene, save_scene
from gaussedit.scene import Gaussians

SQRT2 = math.sqrt(2.0)
SOURCES = [("scenes", "fruit_drops_sh3.ply"), ("scenes", "tile_lod4_sh3.ply"), ("splat", "bob_10k.splat")]
"""Shared files converted by the agreement tests: SH 3 with real SH (the first 500 of fruit_drops' Gaussians: the
whole file takes splat-transform's CPU k-means over ten seconds), SH 3 with zero SH (489), SH 0 (10k)."""
SUBSET = {"fruit_drops_sh3.ply": 500}


# ====================================================================================== synthetic SOG scenes
def _webp(rgba: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(rgba), "RGBA").save(buf, "WEBP", lossless=True, exact=True)
    return buf.getvalue()


def _texture(pixels: np.ndarray) -> np.ndarray:
    """(count, 4) pixels laid out as splat-transform does: W = ceil(sqrt(n) / 4) * 4, H = ceil(n / W / 4) * 4."""
    n = max(pixels.shape[0], 1)
    w = math.ceil(math.sqrt(n) / 4) * 4
    h = math.ceil(n / w / 4) * 4
    out = np.zeros((h * w, 4), np.uint8)
    out[: pixels.shape[0]] = pixels
    return out.reshape(h, w, 4)


def make_scene(count: int = 50, bands: int = 0, seed: int = 0) -> tuple[dict, dict[str, np.ndarray]]:
    """A random valid SOG scene: (meta, {image name: (H, W, 4) uint8})."""
    rng = np.random.default_rng(seed)
    px = lambda: rng.integers(0, 256, (count, 4), dtype=np.uint8)
    lo, hi, scales, sh0 = px(), px(), px(), px()
    quats = px()
    quats[:, 3] = rng.integers(252, 256, count)
    codebook = lambda: np.sort(rng.normal(size=256).astype(np.float32)).astype(float).tolist()
    meta = {
        "version": 2,
        "asset": {"generator": "gaussedit tests"},
        "count": count,
        "means": {"mins": [-2.0, -1.0, 0.5], "maxs": [2.5, 1.0, 0.5], "files": ["means_l.webp", "means_u.webp"]},
        "scales": {"codebook": codebook(), "files": ["scales.webp"]},
        "quats": {"files": ["quats.webp"]},
        "sh0": {"codebook": codebook(), "files": ["sh0.webp"]},
    }
    images = {"means_l.webp": _texture(lo), "means_u.webp": _texture(hi), "quats.webp": _texture(quats),
              "scales.webp": _texture(scales), "sh0.webp": _texture(sh0)}  # fmt: skip
    if bands:
        k = {1: 3, 2: 8, 3: 15}[bands]
        palette = 70
        labels = np.zeros((count, 4), np.uint8)
        lab = rng.integers(0, palette, count)
        labels[:, 0], labels[:, 1], labels[:, 3] = lab & 0xFF, lab >> 8, 255
        centroids = rng.integers(0, 256, (math.ceil(palette / 64), 64 * k, 4), dtype=np.uint8)
        meta["shN"] = {"count": palette, "bands": bands, "codebook": codebook(),
                       "files": ["shN_centroids.webp", "shN_labels.webp"]}  # fmt: skip
        images["shN_centroids.webp"] = centroids
        images["shN_labels.webp"] = _texture(labels)
    return meta, images


def expected_decode(meta: dict, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The documented SOG v2 decode, written out per Gaussian (independently of gaussedit.io.sog)."""
    n = meta["count"]
    flat = {name: img.reshape(-1, 4)[:n].astype(np.int64) for name, img in images.items()}
    mins, maxs = np.array(meta["means"]["mins"]), np.array(meta["means"]["maxs"])
    span = np.where(maxs - mins == 0, 1.0, maxs - mins)
    u = flat["means_l.webp"][:, :3] + 256 * flat["means_u.webp"][:, :3]
    v = mins + span * u / 65535
    out = {"means": np.sign(v) * (np.exp(np.abs(v)) - 1)}
    quats = np.zeros((n, 4))
    for i, (r, g, b, a) in enumerate(flat["quats.webp"]):
        largest = a - 252
        others = [j for j in range(4) if j != largest]
        for slot, byte in zip(others, (r, g, b)):
            quats[i, slot] = (byte / 255 * 2 - 1) / SQRT2
        quats[i, largest] = math.sqrt(max(0.0, 1 - float(np.sum(quats[i] ** 2))))
    out["quats"] = quats
    out["log_scales"] = np.array(meta["scales"]["codebook"])[flat["scales.webp"][:, :3]]
    out["sh_dc"] = np.array(meta["sh0"]["codebook"])[flat["sh0.webp"][:, :3]]
    alpha = np.clip(flat["sh0.webp"][:, 3] / 255, 0.25 / 255, 1 - 0.25 / 255)
    out["opacity_logits"] = np.log(alpha / (1 - alpha))
    if "shN" in meta:
        k = {1: 3, 2: 8, 3: 15}[meta["shN"]["bands"]]
        cb = np.array(meta["shN"]["codebook"])
        cen = images["shN_centroids.webp"]
        lab = flat["shN_labels.webp"][:, 0] + 256 * flat["shN_labels.webp"][:, 1]
        sh = np.zeros((n, k, 3))
        for i, label in enumerate(lab):
            for j in range(k):
                sh[i, j] = cb[cen[label // 64, (label % 64) * k + j, :3]]
        out["sh_rest"] = sh
    else:
        out["sh_rest"] = np.zeros((n, 0, 3))
    return out


def write_bundle(path: Path, meta: dict, images: dict[str, np.ndarray | bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as z:
        for name, img in images.items():
            z.writestr(name, img if isinstance(img, bytes) else _webp(img))
        z.writestr("meta.json", json.dumps(meta) if isinstance(meta, dict) else meta)
    return path


def write_folder(folder: Path, meta: dict, images: dict[str, np.ndarray | bytes]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for name, img in images.items():
        (folder / name).write_bytes(img if isinstance(img, bytes) else _webp(img))
    (folder / "meta.json").write_text(json.dumps(meta) if isinstance(meta, dict) else meta)
    return folder / "meta.json"


# ====================================================================================== decoding
def test_pillow_round_trips_lossless_webp_exactly():
    """The assumption behind the reader: Pillow decodes lossless WebP bit-exactly, transparent pixels included."""
    rng = np.random.default_rng(0)
    for shape in [(12, 12, 4), (2, 960, 4), (4, 4, 4)]:
        rgba = rng.integers(0, 256, shape, dtype=np.uint8)
        rgba[..., 3][rgba[..., 3] < 60] = 0
        back = np.asarray(Image.open(io.BytesIO(_webp(rgba))).convert("RGBA"))
        np.testing.assert_array_equal(back, rgba)


@pytest.mark.parametrize("bands", [0, 1, 2, 3])
def test_decode_matches_the_format(tmp_path, bands):
    meta, images = make_scene(count=300, bands=bands, seed=bands)
    want = expected_decode(meta, images)
    bundle = write_bundle(tmp_path / "s.sog", meta, images)
    g = load_scene(bundle, dtype=torch.float64)
    assert len(g) == 300 and g.sh_degree == bands and g.extras == {}
    for name, t in g.tensors():
        np.testing.assert_allclose(t.numpy(), want[name], rtol=1e-12, atol=1e-12, err_msg=name)
    # the unbundled forms: meta.json beside the images, or the folder holding them
    meta_json = write_folder(tmp_path / "unbundled", meta, images)
    assert detect_format(meta_json) == "sog" and detect_format(meta_json.parent) == "sog"
    assert load_scene(meta_json, dtype=torch.float64).equal(g)
    assert load_scene(meta_json.parent, dtype=torch.float64).equal(g)


def test_dispatch_and_no_writer(tmp_path):
    meta, images = make_scene(count=10)
    bundle = write_bundle(tmp_path / "s.sog", meta, images)
    assert detect_format(bundle) == "sog"
    renamed = tmp_path / "scene.bin"
    shutil.copy(bundle, renamed)
    assert detect_format(renamed) == "sog"  # a zip with meta.json, by content
    assert load_scene(renamed).equal(load_scene(bundle))
    g = load_scene(bundle)
    for name in ("out.sog", "meta.json"):
        with pytest.raises(SceneFormatError, match="writing SOG is not supported; save as .ply, .splat or .spz"):
            save_scene(g, tmp_path / name)


def test_model_and_empty_scene(tmp_path, caplog):
    meta, images = make_scene(count=0)
    assert len(load_scene(write_bundle(tmp_path / "e.sog", meta, images))) == 0
    meta, images = make_scene(count=5)
    meta["model"] = "antialiased"
    assert len(load_scene(write_bundle(tmp_path / "m.sog", meta, images))) == 5
    assert "splat model is 'antialiased'" in caplog.text


# ====================================================================================== malformed scenes (CLI)
def _scene(**edits) -> tuple[dict, dict]:
    meta, images = make_scene(count=40, bands=1, seed=5)
    for key, value in edits.items():
        if key == "meta":
            value(meta)
        else:
            images[key] = value(images[key]) if callable(value) else value
    return meta, images


def _set(path: str, value):
    def edit(meta: dict) -> None:
        *parents, last = path.split(".")
        target = meta
        for p in parents:
            target = target[p]
        if value is _DELETE:
            del target[last]
        else:
            target[last] = value

    return edit


_DELETE = object()


def _lossy(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img, "RGBA").save(buf, "WEBP", quality=90)
    return buf.getvalue()


def _png(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img, "RGBA").save(buf, "PNG")
    return buf.getvalue()


def _bad_tag(img: np.ndarray) -> np.ndarray:
    img = img.copy()
    img.reshape(-1, 4)[7, 3] = 17
    return img


def _bad_label(img: np.ndarray) -> np.ndarray:
    img = img.copy()
    img.reshape(-1, 4)[3, :2] = [200, 0]  # label 200 > the 70-entry palette
    return img


SCENE_CASES = {
    # name: (meta, images, phrase)
    "no version (v1)": (*_scene(meta=_set("version", _DELETE)), "no 'version': a legacy (version 1) SOG"),
    "version 3": (*_scene(meta=_set("version", 3)), "SOG version 3 is not supported"),
    "count not an integer": (*_scene(meta=_set("count", "many")), "'count' must be an integer"),
    "negative count": (*_scene(meta=_set("count", -4)), "'count' is -4; expected 0..2147483647"),
    "count beyond the images": (*_scene(meta=_set("count", 10**9)), "declares 1000000000 Gaussians but the images"),
    "count beyond the pixels": (*_scene(meta=_set("count", 500)), "too small for 500 Gaussians"),
    "no means": (*_scene(meta=_set("means", _DELETE)), "'means' is missing"),
    "short mins": (*_scene(meta=_set("means.mins", [0, 1])), "'means.mins' must be a list of 3 numbers"),
    "string in codebook": (*_scene(meta=_set("scales.codebook", ["a"])), "'scales.codebook' must be a non-empty"),
    "short codebook": (*_scene(meta=_set("sh0.codebook", [0.0] * 10)), "uses codebook entry"),
    "bad bands": (*_scene(meta=_set("shN.bands", 5)), "'shN.bands' is 5; expected 0..3"),
    "one file listed": (*_scene(meta=_set("means.files", ["means_l.webp"])), "'means.files' must list 2 image names"),
    "path in a name": (*_scene(meta=_set("quats.files", ["../quats.webp"])), "is not a plain file name"),
    "missing image": (*_scene(meta=_set("quats.files", ["nope.webp"])), "missing image 'nope.webp'"),
    "lossy image": (*_scene(**{"sh0.webp": _lossy}), "image 'sh0.webp' is a lossy WebP"),
    "png image": (*_scene(**{"scales.webp": _png}), "image 'scales.webp' is not a WebP file"),
    "corrupt webp": (*_scene(**{"quats.webp": lambda im: _webp(im)[:40]}), "cannot decode image 'quats.webp'"),
    "small image": (*_scene(**{"sh0.webp": lambda im: im[:2]}), "image 'sh0.webp' is 8x2 (16 pixels), too small"),
    "huge image": (*_scene(**{"sh0.webp": np.zeros((300, 300, 4), np.uint8)}), "far larger than 40 Gaussians need"),
    "centroid width": (*_scene(**{"shN_centroids.webp": lambda im: im[:, :100]}), "its width must be 192"),
    "rotation tag": (*_scene(**{"quats.webp": _bad_tag}), "pixel 7 has rotation tag 17; expected 252-255"),
    "palette label": (*_scene(**{"shN_labels.webp": _bad_label}), "pixel 3 has palette label 200"),
}

RAW_CASES = {
    # name: (file name, bytes, phrase)
    "empty": ("e.sog", b"", "file is empty (0 bytes)"),
    "not a zip": ("n.sog", b"hello" * 20, "not a .sog bundle (a .sog file is a zip archive"),
    "broken zip": ("b.sog", b"PK\x03\x04" + bytes(60), "not a valid .sog (zip) bundle"),
    "zip without meta": ("z.sog", None, "no meta.json in the bundle"),
    "meta not json": ("j.sog", "{not json", "meta.json is not valid JSON"),
    "meta not an object": ("o.sog", "[1, 2]", "meta.json is not a JSON object"),
    "NaN in meta": ("nan.sog", '{"version": 2, "count": NaN}', "non-finite number NaN is not allowed"),
    "lod meta": ("lod-meta.json", "{}", "streamed (LOD) SOG scenes are not supported"),
}


def _run_cli(capsys, path: Path) -> str:
    code = main(["info", str(path)])
    out, err = capsys.readouterr()
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"gaussedit info: error: {path}: "), lines[0]
    assert "Traceback" not in err and out == ""
    return lines[0]


def _assert_convert_writes_nothing(capsys, path: Path, folder: Path) -> None:
    before = sorted(p.name for p in folder.iterdir())
    assert main(["convert", str(path), str(folder / "out.ply")]) == 2
    capsys.readouterr()
    assert sorted(p.name for p in folder.iterdir()) == before


@pytest.mark.parametrize("case", sorted(SCENE_CASES))
@pytest.mark.parametrize("form", ["bundle", "meta.json"])
def test_malformed_scenes_give_one_line_and_exit_2(tmp_path, capsys, case, form):
    meta, images, phrase = SCENE_CASES[case]
    if form == "bundle":
        path = write_bundle(tmp_path / "bad.sog", meta, images)
    else:
        path = write_folder(tmp_path / "bad", meta, images)
    data = path.read_bytes()
    line = _run_cli(capsys, path)
    assert phrase in line, line
    _assert_convert_writes_nothing(capsys, path, path.parent)
    assert path.read_bytes() == data


@pytest.mark.parametrize("case", sorted(RAW_CASES))
def test_malformed_files_give_one_line_and_exit_2(tmp_path, capsys, case):
    name, content, phrase = RAW_CASES[case]
    path = tmp_path / name
    if content is None:
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("means_l.webp", b"x")
    elif name.endswith(".sog") and isinstance(content, str):
        with zipfile.ZipFile(path, "w") as z:
            z.writestr("meta.json", content)
    else:
        path.write_bytes(content if isinstance(content, bytes) else content.encode())
    line = _run_cli(capsys, path)
    assert phrase in line, line
    _assert_convert_writes_nothing(capsys, path, tmp_path)


def test_folder_without_meta_json(tmp_path, capsys):
    (tmp_path / "scene").mkdir()
    assert "is a folder" in _run_cli(capsys, tmp_path / "scene")


def test_mutated_bundles_load_or_refuse_cleanly(tmp_path):
    """A light fuzz of a small bundle: truncations, bit flips and byte overwrites either load (finite values) or
    raise one line that starts with the path."""
    meta, images = make_scene(count=30, bands=1, seed=9)
    valid = write_bundle(tmp_path / "v.sog", meta, images).read_bytes()
    assert fuzz_load(valid, tmp_path / "m.sog", rounds=120, seed=1)["refused"] > 0


# ====================================================================================== agreement with other tools
@pytest.fixture(scope="module")
def sog_conversions(splat_transform, shared_data, tmp_path_factory):  # noqa: F811 - the imported fixture
    """``sog_conversions(folder, name, kind)``: splat-transform's ``"sog"`` (bundle), ``"meta"`` (unbundled
    meta.json), ``"sog.ply"`` (its decode of the bundle) and ``"ply"`` (its reading of the shared file)."""
    work = tmp_path_factory.mktemp("sog-conversions")
    made: dict[tuple[str, str], Path] = {}

    def get(folder: str, name: str, kind: str) -> Path:
        key = (name, kind)
        if key not in made:
            src = _shared(shared_data, folder, name)
            stem = Path(name).stem
            if name in SUBSET:
                subset = work / f"{stem}-{SUBSET[name]}.ply"
                if not subset.exists():
                    save_scene(load_scene(src).subset(slice(0, SUBSET[name])), subset)
                src = subset
            if kind == "sog":
                made[key] = splat_transform.convert(src, work / f"{stem}.sog")
            elif kind == "meta":
                (work / f"{stem}-unbundled").mkdir()
                made[key] = splat_transform.convert(src, work / f"{stem}-unbundled" / "meta.json")
            elif kind == "sog.ply":
                made[key] = splat_transform.convert(get(folder, name, "sog"), work / f"{stem}.sog.ply")
            else:
                made[key] = splat_transform.convert(src, work / f"{stem}.st.ply")
        return made[key]

    return get


def assert_same_sog_decode(ours: Gaussians, theirs: dict[str, np.ndarray], what: str) -> dict[str, float]:
    """Two decoders of the same SOG files (module docstring). Returns max abs differences."""
    a = host(ours)
    diffs = {}
    for name in ("log_scales", "sh_dc", "sh_rest"):
        np.testing.assert_array_equal(a[name], theirs[name], err_msg=f"{what}: {name}")
        diffs[name] = 0.0
    diffs["means"] = float(np.max(np.abs(a["means"] - theirs["means"]) / (1 + np.abs(a["means"])), initial=0.0))
    assert diffs["means"] <= 1e-6, f"{what}: means differ by {diffs['means']} (relative to 1 + |x|)"
    diffs["quats"] = float(np.max(np.abs(a["quats"] - theirs["quats"]), initial=0.0))
    assert diffs["quats"] <= 1e-6, f"{what}: quats differ by {diffs['quats']}"
    mine, other = a["opacity_logits"], theirs["opacity_logits"]
    inner = np.abs(mine) < 6.9
    diffs["opacity_logits"] = float(np.max(np.abs(mine[inner] - other[inner]), initial=0.0))
    assert diffs["opacity_logits"] <= 5e-5, f"{what}: opacity logits differ by {diffs['opacity_logits']}"
    diffs["opacity"] = float(np.max(np.abs(sigmoid(mine) - sigmoid(other)), initial=0.0))
    assert diffs["opacity"] <= 0.25 / 255 + 1e-6, f"{what}: opacities differ by {diffs['opacity']}"
    return diffs


def assert_sog_within_quantisation(ours: Gaussians, source: Gaussians, meta: dict, what: str) -> dict[str, float]:
    """Our decode against the encoded scene, matched by position (module docstring)."""
    from scipy.spatial import cKDTree

    d, s = host(ours), host(source)
    dist, idx = cKDTree(s["means"]).query(d["means"], k=2)
    unique = dist[:, 1] > 10 * dist[:, 0] + 1e-12  # positions that identify one source Gaussian
    assert unique.mean() > 0.99, f"{what}: only {unique.mean():.3f} of the Gaussians match a source position"
    src = {k: v[idx[unique, 0]] for k, v in s.items()}
    dec = {k: v[unique] for k, v in d.items()}
    out = {}

    def log_t(x: np.ndarray) -> np.ndarray:
        return np.sign(x) * np.log1p(np.abs(x))

    step = (np.array(meta["means"]["maxs"]) - np.array(meta["means"]["mins"])) / 65535
    rounding = 2 * np.spacing(np.abs(dec["means"]).astype(np.float32)) / (1 + np.abs(dec["means"]))  # float32 decode
    steps = (np.abs(log_t(dec["means"]) - log_t(src["means"])) - rounding) / step
    out["means (steps)"] = float(np.max(steps))
    assert out["means (steps)"] <= 1 + 1e-6, f"{what}: means off by {out['means (steps)']} steps"
    q, r = (x / np.linalg.norm(x, axis=1, keepdims=True) for x in (dec["quats"], src["quats"]))
    q = q * np.where(np.sum(q * r, axis=1, keepdims=True) < 0, -1.0, 1.0)
    out["quats"] = float(np.max(np.abs(q - r)))
    assert out["quats"] <= 0.02, f"{what}: quats off by {out['quats']}"
    out["opacity"] = float(np.max(np.abs(sigmoid(dec["opacity_logits"]) - sigmoid(src["opacity_logits"]))))
    assert out["opacity"] <= 1 / 255 + 1e-6, f"{what}: opacity off by {out['opacity']}"
    for field, key in (("log_scales", "scales"), ("sh_dc", "sh0")):
        codebook = np.sort(np.asarray(meta[key]["codebook"], np.float32).astype(np.float64))
        right = np.clip(np.searchsorted(codebook, src[field]), 1, len(codebook) - 1)
        left_closer = np.abs(src[field] - codebook[right - 1]) <= np.abs(codebook[right] - src[field])
        nearest = np.where(left_closer, codebook[right - 1], codebook[right])
        out[f"{field} nearest"] = float(np.mean(dec[field] == nearest))
        assert out[f"{field} nearest"] >= 0.95, f"{what}: only {out[f'{field} nearest']} of {field} are nearest"
    if src["sh_rest"].shape[1]:
        out["sh_rest rms"] = float(np.sqrt(np.mean((dec["sh_rest"] - src["sh_rest"]) ** 2)))
        assert out["sh_rest rms"] <= 0.02, f"{what}: SH RMS error {out['sh_rest rms']}"
    return out


def _meta(path: Path) -> dict:
    if path.suffix == ".sog":
        with zipfile.ZipFile(path) as z:
            return json.loads(z.read("meta.json"))
    return json.loads(path.read_text())


@pytest.mark.parametrize("folder,name", SOURCES, ids=[n for _, n in SOURCES])
def test_splat_transform_sog_files(sog_conversions, folder, name):
    """splat-transform's .sog of a shared file: our decode equals its own (.sog -> .ply), its unbundled meta.json
    reads the same, and the decode matches the source within SOG's quantisation."""
    bundle = sog_conversions(folder, name, "sog")
    ours = load_scene(bundle)
    theirs = host(load_scene(sog_conversions(folder, name, "sog.ply")))
    diffs = assert_same_sog_decode(ours, theirs, "splat-transform")
    print(f"{name}: ours vs splat-transform: " + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items()))
    source = load_scene(sog_conversions(folder, name, "ply"))
    diffs = assert_sog_within_quantisation(ours, source, _meta(bundle), "vs source")
    print(f"{name}: ours vs source: " + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items()))
    # the unbundled form (meta.json beside the images): the same data but the SH palette, whose k-means is seeded
    # at random, so that part is checked against the source
    unbundled = sog_conversions(folder, name, "meta")
    other = load_scene(unbundled)
    for field in ("means", "log_scales", "quats", "opacity_logits", "sh_dc"):
        assert torch.equal(getattr(other, field), getattr(ours, field)), field
    assert_sog_within_quantisation(other, source, _meta(unbundled), "unbundled vs source")


@pytest.mark.parametrize("folder,name", SOURCES[:2], ids=[n for _, n in SOURCES[:2]])
def test_gsply_reads_sog_as_we_do(sog_conversions, folder, name):
    pytest.importorskip("imagecodecs", reason="imagecodecs (gsply's WebP decoder) is not installed")
    sog_reader = pytest.importorskip("gsply.sog_reader", reason="gsply (PyPI) is not installed")
    bundle = sog_conversions(folder, name, "sog")
    data = sog_reader.sogread(bundle)
    n = data.means.shape[0]
    sh_n = data.shN if data.shN is not None and np.asarray(data.shN).size else np.zeros((n, 0, 3))
    theirs = {
        "means": np.asarray(data.means, np.float64), "log_scales": np.asarray(data.scales, np.float64),
        "quats": np.asarray(data.quats, np.float64), "opacity_logits": np.asarray(data.opacities, np.float64).ravel(),
        "sh_dc": np.asarray(data.sh0, np.float64), "sh_rest": np.asarray(sh_n, np.float64).reshape(n, -1, 3),
    }  # fmt: skip
    diffs = assert_same_sog_decode(load_scene(bundle), theirs, "gsply")
    print(f"{name}: ours vs gsply: " + ", ".join(f"{k} {v:.3g}" for k, v in diffs.items()))
