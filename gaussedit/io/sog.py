"""PlayCanvas SOG scenes (read only): a ``.sog`` zip bundle, or its unbundled form (``meta.json`` beside the images).

A SOG scene is a ``meta.json`` plus lossless WebP images, one RGBA pixel per Gaussian in row-major order (pixel
``i`` is Gaussian ``i``; the images are ``W x H`` with ``W * H >= count``). Version 2 (what current splat-transform
and SuperSplat write) is read:

===================================  ====================================================================
``meta.json`` entry / image          decode (gaussedit field)
===================================  ====================================================================
``means``: ``mins``, ``maxs`` (3),   16-bit ``u = lo | hi << 8`` per RGB channel; ``n = min + (max - min) * u /
``means_l.webp``, ``means_u.webp``   65535`` (a zero range counts as 1); ``means = sign(n) * (exp(|n|) - 1)``
                                     (the writer stores ``sign(x) * log(|x| + 1)``)
``quats``: ``quats.webp``            A = 252 + index (wxyz) of the largest component; R, G, B the other three in
                                     order, each ``(b / 255 * 2 - 1) / sqrt(2)``; the largest is
                                     ``sqrt(1 - a² - b² - c²)`` (quats, wxyz, unit length)
``scales``: ``codebook`` (256),      ``codebook[R], codebook[G], codebook[B]`` (log_scales)
``scales.webp``
``sh0``: ``codebook`` (256),         ``codebook[R, G, B]`` (sh_dc); A is the opacity byte:
``sh0.webp``                         ``logit(clip(A / 255, ALPHA_CLAMP, 1 - ALPHA_CLAMP))`` (opacity_logits)
``shN`` (optional): ``count``,       ``label = R | G << 8`` of ``shN_labels.webp`` picks a palette entry; entry
``bands`` (1-3), ``codebook``        ``l`` is the run of K = 3, 8, 15 pixels starting at column ``(l % 64) * K``,
(256), ``shN_centroids.webp``,       row ``l // 64`` of ``shN_centroids.webp`` (width ``64 K``); pixel ``j``'s RGB
``shN_labels.webp``                  index the codebook for coefficient ``j`` of R, G, B (sh_rest (N, K, 3))
===================================  ====================================================================

The arithmetic is float64, as splat-transform's reader (``read-sog.ts``) and the PlayCanvas engine do it; the
one difference is the opacity clamp, gaussedit's usual quarter step (:data:`gaussedit.io._common.ALPHA_CLAMP`, so
bytes 0 and 255 give logits of about ∓6.93) where splat-transform clamps at 1e-6.

**Axes**: SOG files hold the same numbers as the PLY they came from (splat-transform converts to and from PLY
without any axis change; the PlayCanvas viewer turns the scene 180° about z for display), so no conversion is
applied. **Order**: splat-transform writes the Gaussians in Morton order, so a ``.sog`` made from a PLY lists them
in a different order than the PLY.

**Inputs**: a ``.sog`` file (a zip with ``meta.json`` and the images at its root), a ``meta.json`` whose images lie
in the same folder (splat-transform's ``meta.json`` output), or a folder holding ``meta.json``. Checked before
any image is decoded: the meta layout and numbers (finite), the image names (plain names, no paths), each image's
size from its header (at least ``count`` pixels, and not absurdly more), that it is a *lossless* WebP, and the
declared sizes of zip members. Checked after decoding: rotation tags in 252..255, palette labels inside the
palette, codebook indices inside the codebooks. Anything else is one :class:`SceneFormatError` line.
Legacy version-1 files (no ``version``, linear min/max quantisation) and the newer version 3 are refused with a
clear message.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
import struct
import zipfile
import zlib
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import torch

from gaussedit.io._common import PathLike, alpha_to_logit, check_input_file, format_error, make_gaussians, one_line
from gaussedit.scene.gaussians import VALID_SH_REST, Gaussians

logger = logging.getLogger(__name__)

ZIP_MAGIC = b"PK\x03\x04"
META_NAME = "meta.json"
SUPPORTED_VERSION = 2
PALETTE_WIDTH = 64
"""Palette entries per row of ``shN_centroids.webp``."""
MAX_META_BYTES = 16 << 20
MAX_GAUSSIANS_PER_BYTE = 1024
"""A ``count`` above this many Gaussians per byte of image data is refused before decoding (real files hold about
one Gaussian per 10-15 bytes)."""
_MAX_DEFLATE_RATIO = 1032
_SQRT2 = math.sqrt(2.0)
_QUAT_SLOTS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
"""wxyz slots of R, G, B for each largest-component index."""
_SH_COEFFS = {1: 3, 2: 8, 3: 15}


# ====================================================================================== sources
class _Source:
    """Named files of one SOG scene (a zip bundle or a folder), with their sizes before reading."""

    def __init__(self, path: PathLike, meta_name: str = "meta.json") -> None:
        self.path = path
        self.meta_name = meta_name

    def size(self, name: str) -> int | None:
        raise NotImplementedError

    def read(self, name: str) -> bytes:
        raise NotImplementedError

    def close(self) -> None:
        pass


class _ZipSource(_Source):
    def __init__(self, path: PathLike, file_size: int) -> None:
        super().__init__(path)
        try:
            self.zip = zipfile.ZipFile(path)
            self.infos = {info.filename: info for info in self.zip.infolist() if not info.is_dir()}
        except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError, struct.error) as e:
            raise format_error(path, f"not a valid .sog (zip) bundle ({one_line(e)})") from None
        self.file_size = file_size

    def size(self, name: str) -> int | None:
        info = self.infos.get(name)
        return None if info is None else int(info.file_size)

    def read(self, name: str) -> bytes:
        info = self.infos[name]
        bound = info.compress_size if info.compress_type == zipfile.ZIP_STORED else info.compress_size * _MAX_DEFLATE_RATIO + 1024
        if info.file_size > bound or info.compress_size > self.file_size:
            raise format_error(self.path, f"bundle member '{name}' declares {info.file_size} bytes, more than its "
                                          f"{info.compress_size} stored bytes can hold (corrupt?)")  # fmt: skip
        try:
            return self.zip.read(info)
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, NotImplementedError, RuntimeError, zlib.error,
                struct.error) as e:  # fmt: skip
            raise format_error(self.path, f"cannot read bundle member '{name}' ({one_line(e)})") from None

    def close(self) -> None:
        self.zip.close()


class _FolderSource(_Source):
    def __init__(self, path: PathLike, folder: Path, meta_name: str = "meta.json") -> None:
        super().__init__(path, meta_name)
        self.folder = folder

    def size(self, name: str) -> int | None:
        p = self.folder / name
        return p.stat().st_size if p.is_file() else None

    def read(self, name: str) -> bytes:
        try:
            return (self.folder / name).read_bytes()
        except OSError as e:
            raise format_error(self.path, f"cannot read '{name}' ({e.strerror or e})") from None


def is_sog_path(path: PathLike) -> bool:
    """Whether a path names a SOG scene by its form: a ``.sog`` name, a file whose name ends in ``meta.json``
    (``lod-meta.json``, a streamed scene, is then refused by :func:`read_sog` with a clear message), or a folder
    holding ``meta.json``."""
    p = Path(path)
    if p.is_dir():
        return (p / META_NAME).is_file()
    name = p.name.lower()
    return name.endswith((".sog", META_NAME))


def looks_like_sog_bundle(path: PathLike) -> bool:
    """Whether a file is a zip archive with a ``meta.json`` at its root (a renamed ``.sog``). Never raises."""
    try:
        with open(path, "rb") as f:
            if f.read(4) != ZIP_MAGIC:
                return False
        with zipfile.ZipFile(path) as z:
            return META_NAME in z.namelist()
    except Exception:  # noqa: BLE001 - sniffing: any failure means "not a SOG bundle"
        return False


def _open(path: PathLike) -> _Source:
    p = Path(path)
    if p.is_dir():
        if not (p / META_NAME).is_file():
            raise format_error(path, f"is a folder without {META_NAME}; expected a SOG scene (.sog or meta.json)")
        return _FolderSource(path, p)
    size = check_input_file(path, "a SOG scene (.sog bundle or meta.json)")
    with open(p, "rb") as f:
        head = f.read(4)
    if head == ZIP_MAGIC or p.name.lower().endswith(".sog"):
        if head != ZIP_MAGIC:
            raise format_error(path, "not a .sog bundle (a .sog file is a zip archive; this one does not start with 'PK')")
        return _ZipSource(path, size)
    if p.name.lower() == "lod-meta.json":
        raise format_error(path, "streamed (LOD) SOG scenes are not supported; convert to a single .sog first")
    return _FolderSource(path, p.parent, p.name)


# ====================================================================================== meta.json
def _load_meta(source: _Source) -> dict[str, Any]:
    name = source.meta_name
    size = source.size(name)
    if size is None:
        raise format_error(source.path, f"no {META_NAME} in the bundle; not a SOG scene")
    if size > MAX_META_BYTES:
        raise format_error(source.path, f"{name} is {size} bytes; a SOG meta.json is a few KiB")
    text = source.read(name)
    try:
        meta = json.loads(text.decode("utf-8"), parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise format_error(source.path, f"{name} is not valid JSON ({one_line(e)})") from None
    if not isinstance(meta, dict):
        raise format_error(source.path, f"{name} is not a JSON object")
    return meta


def _no_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name} is not allowed")


class _Meta:
    """Typed access to meta.json entries with one-line errors."""

    def __init__(self, meta: dict[str, Any], path: PathLike) -> None:
        self.meta, self.path = meta, path

    def error(self, problem: str):
        return format_error(self.path, f"meta.json: {problem}")

    def section(self, key: str, *, required: bool = True) -> dict[str, Any] | None:
        value = self.meta.get(key)
        if value is None and not required:
            return None
        if not isinstance(value, dict):
            raise self.error(f"'{key}' is {'missing' if value is None else 'not an object'}")
        return value

    def numbers(self, section: str, key: str, length: int | None = None) -> np.ndarray:
        value = self.section(section).get(key)  # type: ignore[union-attr]
        ok = isinstance(value, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        if not ok or (length is not None and len(value) != length) or (length is None and not value):
            want = f"a list of {length} numbers" if length is not None else "a non-empty list of numbers"
            raise self.error(f"'{section}.{key}' must be {want}")
        arr = np.asarray(value, dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise self.error(f"'{section}.{key}' has a non-finite value")
        return arr

    def files(self, section: str, count: int) -> list[str]:
        value = self.section(section).get("files")  # type: ignore[union-attr]
        if not (isinstance(value, list) and len(value) >= count and all(isinstance(v, str) for v in value[:count])):
            raise self.error(f"'{section}.files' must list {count} image name{'s' if count > 1 else ''}")
        names = value[:count]
        for name in names:
            parts = PurePosixPath(name).parts
            if (not name or name.startswith("/") or ".." in parts or any(c in name for c in "\\:") or
                    any(ord(c) < 32 for c in name)):
                raise self.error(f"image name {name!r} in '{section}.files' is not a plain file name")
        return names

    def integer(self, value: Any, what: str, low: int, high: int) -> int:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value):
            raise self.error(f"'{what}' must be an integer")
        if not low <= int(value) <= high:
            raise self.error(f"'{what}' is {int(value)}; expected {low}..{high}")
        return int(value)


# ====================================================================================== images
def _webp_is_lossless(data: bytes) -> bool | None:
    """True for a lossless WebP (VP8L), False for lossy (a 'VP8 ' chunk), None when not a RIFF/WEBP file."""
    if len(data) < 16 or data[:4] != b"RIFF" or data[8:12] != b"WEBP":
        return None
    offset = 12
    while offset + 8 <= len(data):
        fourcc = data[offset : offset + 4]
        size = int.from_bytes(data[offset + 4 : offset + 8], "little")
        if fourcc == b"VP8 ":
            return False
        if fourcc == b"VP8L":
            return True
        offset += 8 + size + (size & 1)
    return None


class _Images:
    """Decodes the scene's WebP images to (H, W, 4) uint8 with checks on size and kind."""

    def __init__(self, source: _Source, count: int) -> None:
        self.source, self.count, self.path = source, count, source.path

    def check_budget(self, names: list[str]) -> None:
        total = 0
        for name in names:
            size = self.source.size(name)
            if size is None:
                raise format_error(self.path, f"missing image '{name}' (listed in meta.json)")
            total += size
        if self.count > MAX_GAUSSIANS_PER_BYTE * max(total, 1):
            raise format_error(
                self.path,
                f"meta.json declares {self.count} Gaussians but the images hold only {total} bytes (corrupt or "
                "truncated?)",
            )

    def load(self, name: str, *, width: int | None = None, min_pixels: int | None = None,
             max_pixels: int | None = None) -> np.ndarray:  # fmt: skip
        from PIL import Image

        data = self.source.read(name)
        kind = _webp_is_lossless(data)
        if kind is None:
            raise format_error(self.path, f"image '{name}' is not a WebP file")
        if not kind:
            raise format_error(self.path, f"image '{name}' is a lossy WebP; SOG images must be lossless")
        need = self.count if min_pixels is None else min_pixels
        limit = (4 * need + 65536) if max_pixels is None else max_pixels
        try:
            with Image.open(io.BytesIO(data), formats=["WEBP"]) as im:
                w, h = im.size
                if width is not None and w != width:
                    raise format_error(self.path, f"image '{name}' is {w}x{h}; its width must be {width}")
                if w * h < need:
                    raise format_error(self.path, f"image '{name}' is {w}x{h} ({w * h} pixels), too small for "
                                                  f"{need} {'entries' if min_pixels is not None else 'Gaussians'}")  # fmt: skip
                if w * h > limit:
                    raise format_error(self.path, f"image '{name}' is {w}x{h}, far larger than {need} "
                                                  f"{'entries' if min_pixels is not None else 'Gaussians'} need")  # fmt: skip
                rgba = np.asarray(im.convert("RGBA"), dtype=np.uint8)
        except (OSError, SyntaxError, ValueError, EOFError, MemoryError, Image.DecompressionBombError) as e:
            raise format_error(self.path, f"cannot decode image '{name}' ({one_line(e)})") from None
        if rgba.shape != (h, w, 4):
            raise format_error(self.path, f"image '{name}' decoded to shape {rgba.shape}, expected ({h}, {w}, 4)")
        return rgba

    def pixels(self, name: str) -> np.ndarray:
        """The first ``count`` pixels, (count, 4) uint8."""
        return self.load(name).reshape(-1, 4)[: self.count]


# ====================================================================================== decoding
def inv_log_transform(v: np.ndarray) -> np.ndarray:
    """Inverse of the writer's ``sign(x) * log(|x| + 1)``: ``sign(v) * (exp(|v|) - 1)``. float64 in and out."""
    return np.sign(v) * np.expm1(np.abs(v))


def decode_means(lo: np.ndarray, hi: np.ndarray, mins: np.ndarray, maxs: np.ndarray) -> np.ndarray:
    """(N, 3) float64 positions from the low/high byte pixels ((N, 4) uint8 each) and the log-space range."""
    u = lo[:, :3].astype(np.float64) + 256.0 * hi[:, :3].astype(np.float64)
    span = maxs - mins
    span = np.where(span == 0, 1.0, span)
    return inv_log_transform(mins + span * (u / 65535.0))


def decode_quats(px: np.ndarray) -> np.ndarray:
    """(N, 4) float64 wxyz quaternions from (N, 4) uint8 pixels whose alpha is 252..255 (checked by the caller)."""
    n = px.shape[0]
    abc = (px[:, :3].astype(np.float64) / 255.0 * 2.0 - 1.0) / _SQRT2
    largest = px[:, 3].astype(np.intp) - 252
    q = np.zeros((n, 4), dtype=np.float64)
    rows = np.arange(n)
    slots = _QUAT_SLOTS[largest]
    for j in range(3):
        q[rows, slots[:, j]] = abc[:, j]
    q[rows, largest] = np.sqrt(np.maximum(0.0, 1.0 - np.sum(abc * abc, axis=1)))
    return q


def _lookup(codebook: np.ndarray, index: np.ndarray, what: str, path: PathLike) -> np.ndarray:
    if index.size and int(index.max()) >= codebook.shape[0]:
        raise format_error(path, f"{what} uses codebook entry {int(index.max())}, but the codebook has "
                                 f"{codebook.shape[0]} entries")  # fmt: skip
    return codebook[index]


def decode(source: _Source) -> dict[str, np.ndarray]:
    """Decode an opened SOG scene to float64 scene arrays (see the module docstring)."""
    path = source.path
    m = _Meta(_load_meta(source), path)
    version = m.meta.get("version")
    if version is None:
        raise m.error("no 'version': a legacy (version 1) SOG, which gaussedit does not read; re-export it with a "
                      "current splat-transform or SuperSplat")  # fmt: skip
    if version != SUPPORTED_VERSION:
        raise m.error(f"SOG version {version!r} is not supported; gaussedit reads version {SUPPORTED_VERSION}")
    count = m.integer(m.meta.get("count"), "count", 0, 2**31 - 1)
    model = m.meta.get("model")
    if model not in (None, "default"):
        logger.warning("%s: the scene's splat model is %r; gaussedit reads it as ordinary Gaussians", path, model)

    means_files = m.files("means", 2)
    mins, maxs = m.numbers("means", "mins", 3), m.numbers("means", "maxs", 3)
    quats_file = m.files("quats", 1)[0]
    scales_file = m.files("scales", 1)[0]
    scales_codebook = m.numbers("scales", "codebook")
    sh0_file = m.files("sh0", 1)[0]
    sh0_codebook = m.numbers("sh0", "codebook")
    shn = m.section("shN", required=False)
    bands = 0
    if shn is not None:
        bands = m.integer(shn.get("bands"), "shN.bands", 0, 3)
    names = [*means_files, quats_file, scales_file, sh0_file]
    if bands:
        shn_files = m.files("shN", 2)
        palette = m.integer(shn.get("count"), "shN.count", 1, 1 << 16)  # type: ignore[union-attr]
        shn_codebook = m.numbers("shN", "codebook")
        names += shn_files
    images = _Images(source, count)
    images.check_budget(names)

    lo, hi = images.pixels(means_files[0]), images.pixels(means_files[1])
    q = images.pixels(quats_file)
    tags = q[:, 3]
    bad = (tags < 252) | (tags > 255)
    if bad.any():
        i = int(np.argmax(bad))
        raise format_error(path, f"image '{quats_file}' pixel {i} has rotation tag {int(tags[i])}; expected 252-255")
    sc = images.pixels(scales_file)
    c0 = images.pixels(sh0_file)
    arrays = {
        "means": decode_means(lo, hi, mins, maxs),
        "log_scales": _lookup(scales_codebook, sc[:, :3], f"image '{scales_file}'", path),
        "quats": decode_quats(q),
        "opacity_logits": alpha_to_logit(c0[:, 3].astype(np.float64) / 255.0),
        "sh_dc": _lookup(sh0_codebook, c0[:, :3], f"image '{sh0_file}'", path),
    }
    if bands:
        k = _SH_COEFFS[bands]
        rows_needed = -(-palette // PALETTE_WIDTH)
        centroids = images.load(shn_files[0], width=PALETTE_WIDTH * k, min_pixels=PALETTE_WIDTH * k,
                                max_pixels=PALETTE_WIDTH * k * rows_needed)  # fmt: skip
        labels_px = images.pixels(shn_files[1])
        labels = labels_px[:, 0].astype(np.int64) | (labels_px[:, 1].astype(np.int64) << 8)
        entries = min(palette, PALETTE_WIDTH * centroids.shape[0])
        if labels.size and int(labels.max()) >= entries:
            i = int(np.argmax(labels >= entries))
            raise format_error(path, f"image '{shn_files[1]}' pixel {i} has palette label {int(labels[i])}; the "
                                     f"palette has {entries} entries")  # fmt: skip
        table = centroids[:, :, :3].reshape(centroids.shape[0], PALETTE_WIDTH, k, 3).reshape(-1, k, 3)
        arrays["sh_rest"] = _lookup(shn_codebook, table[labels], f"image '{shn_files[0]}'", path)
    else:
        arrays["sh_rest"] = np.zeros((count, VALID_SH_REST[0], 3), dtype=np.float64)
    return arrays


def read_sog(path: PathLike, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Gaussians:
    """Read a PlayCanvas SOG scene (version 2): a ``.sog`` bundle, a ``meta.json`` or a folder holding one.

    Args:
        path: the ``.sog`` file, the ``meta.json`` (images beside it) or its folder.
        device, dtype: where the tensors go and their floating dtype (decoding is float64, then cast).

    Returns:
        The scene (no extras), not validated; in the file's order (Morton order for splat-transform output).

    Raises:
        SceneFormatError: missing/corrupt bundle, bad meta.json, missing, lossy, undecodable or wrongly sized
            images, out-of-range tags, labels or codebook indices.
    """
    source = _open(path)
    try:
        arrays = decode(source)
    finally:
        source.close()
    g = make_gaussians(arrays, device=device, dtype=dtype)
    logger.debug("read %d Gaussians (SH degree %d) from SOG %s", len(g), g.sh_degree, os.fspath(path))
    return g


__all__ = ["decode_means", "decode_quats", "inv_log_transform", "is_sog_path", "looks_like_sog_bundle", "read_sog"]
