"""PlayCanvas SuperSplat compressed ``.ply`` (``*.compressed.ply``): read only.

Layout (binary little-endian PLY, recognised by its ``chunk`` element, not by the file name):

* ``element chunk C`` with C = ceil(N / 256): float ``min_x min_y min_z max_x max_y max_z``,
  ``min_scale_x/y/z max_scale_x/y/z`` (log-scales) and, in files from SuperSplat >= 1.x, ``min_r min_g min_b
  max_r max_g max_b`` (colour ranges; older files have only the first 12). Gaussian ``i`` belongs to chunk
  ``i // 256``.
* ``element vertex N`` with uint ``packed_position``, ``packed_rotation``, ``packed_scale``, ``packed_color``:

  - position / scale: 11-10-11 bits (x in bits 21-31, y in 11-20, z in 0-10), unorm ``u / (2^b - 1)``, then
    ``lerp(min, max, t)`` with the chunk's range.
  - colour: 8-8-8-8 bits RGBA (R in the top byte), unorm; RGB lerped with the chunk's colour range when
    present; ``sh_dc = (c - 0.5) / SH_C0``; opacity logit from ``A / 255`` (clamped, see
    :data:`gaussedit.io._common.ALPHA_CLAMP`).
  - rotation: "smallest three": bits 30-31 hold the index L (in wxyz order) of the largest component, bits
    20-29, 10-19, 0-9 the other three in order, each ``(u / 1023 - 0.5) * sqrt(2)``; the largest is
    ``sqrt(1 - a² - b² - c²)`` (non-negative: the encoder flips the sign of q to make it so).

* optional ``element sh N`` of uchar ``f_rest_0..3K-1`` (K = 3, 8, 15; channel-major like INRIA): the encoder
  writes ``trunc((v / 8 + 0.5) * 256)`` clamped to 0..255, so a byte decodes to the centre of its bucket,
  ``v = ((u + 0.5) / 256 - 0.5) * 8``, except 0 and 255 which decode to the range ends -4 and 4 (as PlayCanvas'
  splat-transform does).

Decoding follows the PlayCanvas engine (``src/scene/gsplat/gsplat-compressed-data.js``), splat-transform's
``decompress-ply`` and SuperSplat's ``splat-serialize.ts`` encoder. All arithmetic is vectorised numpy in
float64, cast to the requested dtype at the end.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import plyfile
import torch

from gaussedit.io._common import (
    PathLike,
    alpha_to_logit,
    element_columns,
    f_rest_to_sh_rest,
    format_error,
    make_gaussians,
    read_plydata,
    sh_degree_for_f_rest,
)
from gaussedit.scene.gaussians import SH_C0, Gaussians

logger = logging.getLogger(__name__)

CHUNK_SIZE = 256
"""Gaussians per chunk."""

CHUNK_REQUIRED = (
    "min_x", "min_y", "min_z", "max_x", "max_y", "max_z",
    "min_scale_x", "min_scale_y", "min_scale_z", "max_scale_x", "max_scale_y", "max_scale_z",
)  # fmt: skip
CHUNK_COLOR = ("min_r", "min_g", "min_b", "max_r", "max_g", "max_b")
PACKED = ("packed_position", "packed_rotation", "packed_scale", "packed_color")

_ROT_NORM = math.sqrt(2.0)  # 1 / (sqrt(2) / 2)
_OTHER_SLOTS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])  # wxyz slots of a, b, c for each L


# ====================================================================================== bit unpacking
def unpack_unorm(value: np.ndarray, bits: int) -> np.ndarray:
    """The low ``bits`` bits of ``value`` as a unorm in [0, 1].

    Shape: (...,) unsigned ints -> (...,) float64 ``(value & (2^bits - 1)) / (2^bits - 1)``.
    """
    mask = (1 << bits) - 1
    return (np.asarray(value, dtype=np.uint32) & np.uint32(mask)).astype(np.float64) / mask


def unpack_111011(value: np.ndarray) -> np.ndarray:
    """Three unorms packed as 11 (x, bits 21-31), 10 (y, bits 11-20), 11 (z, bits 0-10) bits.

    Shape: (N,) uint32 -> (N, 3) float64 in [0, 1].
    """
    v = np.asarray(value, dtype=np.uint32)
    return np.stack([unpack_unorm(v >> 21, 11), unpack_unorm(v >> 11, 10), unpack_unorm(v, 11)], axis=-1)


def unpack_8888(value: np.ndarray) -> np.ndarray:
    """Four 8-bit unorms, the first in the top byte (RGBA).

    Shape: (N,) uint32 -> (N, 4) float64 in [0, 1].
    """
    v = np.asarray(value, dtype=np.uint32)
    return np.stack([unpack_unorm(v >> s, 8) for s in (24, 16, 8, 0)], axis=-1)


def unpack_rotation(value: np.ndarray) -> np.ndarray:
    """Decode "smallest three" 2-10-10-10 quaternions.

    Shape: (N,) uint32 -> (N, 4) float64 wxyz unit quaternions (largest component >= 0).
    """
    v = np.asarray(value, dtype=np.uint32)
    abc = np.stack([unpack_unorm(v >> s, 10) for s in (20, 10, 0)], axis=-1)
    abc = (abc - 0.5) * _ROT_NORM
    largest = (v >> 30).astype(np.intp)
    m = np.sqrt(np.maximum(0.0, 1.0 - np.sum(abc * abc, axis=-1)))
    q = np.empty((v.shape[0], 4), dtype=np.float64)
    rows = np.arange(v.shape[0])
    q[rows, largest] = m
    slots = _OTHER_SLOTS[largest]
    for j in range(3):
        q[rows, slots[:, j]] = abc[:, j]
    return q


def decode_sh_bytes(values: np.ndarray) -> np.ndarray:
    """Dequantise compressed-PLY SH bytes to coefficients in [-4, 4].

    Shape: (...,) uint8 -> (...,) float64 ``((u + 0.5) / 256 - 0.5) * 8``, with 0 -> -4 and 255 -> 4.
    """
    u = np.asarray(values, dtype=np.float64)
    n = (u + 0.5) / 256.0
    n = np.where(u == 0, 0.0, np.where(u == 255, 1.0, n))
    return (n - 0.5) * 8.0


def lerp_chunks(t: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Per-Gaussian ``lo * (1 - t) + hi * t`` with the range of its chunk.

    Shape: t (N, D) in [0, 1]; lo, hi (C, D) chunk ranges; output (N, D) float64 (row i uses chunk i // 256).
    """
    ci = np.arange(t.shape[0]) // CHUNK_SIZE
    lo64, hi64 = lo.astype(np.float64)[ci], hi.astype(np.float64)[ci]
    return lo64 * (1.0 - t) + hi64 * t


# ====================================================================================== reading
def read_compressed_ply(
    path: PathLike, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
) -> Gaussians:
    """Read a SuperSplat compressed ``.ply``.

    Returns:
        The decoded scene (no extras), not validated.

    Raises:
        SceneFormatError: malformed or truncated file, or a PLY without a ``chunk`` element.
    """
    ply = read_plydata(path)
    if "chunk" not in [e.name for e in ply.elements]:
        raise format_error(path, "not a compressed PLY (no 'chunk' element); read it as an INRIA .ply")
    return decode_plydata(ply, path, device=device, dtype=dtype)


def decode_plydata(
    ply: plyfile.PlyData, path: PathLike, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
) -> Gaussians:
    """Decode an already-parsed compressed PLY (used by :func:`gaussedit.io.ply.read_ply` on detection)."""
    chunk, vertex, sh = _elements(ply, path)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf chunk ranges: reported by validation instead
        arrays = _decode_arrays(chunk, vertex, sh, path)
    g = make_gaussians(arrays, device=device, dtype=dtype)
    logger.debug("read %d Gaussians (SH degree %d) from compressed PLY %s", vertex.count, g.sh_degree, path)
    return g


def _decode_arrays(
    chunk: plyfile.PlyElement, vertex: plyfile.PlyElement, sh: plyfile.PlyElement | None, path: PathLike
) -> dict[str, np.ndarray]:
    """The scene arrays (float64, shapes as in :func:`make_gaussians`) of checked compressed elements."""
    n = vertex.count
    chunks = {name: np.asarray(chunk.data[name], dtype=np.float64) for name in _names(chunk)}

    def ranges(prefix_lo: str, prefix_hi: str, axes: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
        lo = np.stack([chunks[f"{prefix_lo}{a}"] for a in axes], axis=1)
        hi = np.stack([chunks[f"{prefix_hi}{a}"] for a in axes], axis=1)
        return lo, hi

    packed = {name: np.asarray(vertex.data[name], dtype=np.uint32) for name in PACKED}
    means = lerp_chunks(unpack_111011(packed["packed_position"]), *ranges("min_", "max_", ("x", "y", "z")))
    log_scales = lerp_chunks(
        unpack_111011(packed["packed_scale"]), *ranges("min_scale_", "max_scale_", ("x", "y", "z"))
    )
    rgba = unpack_8888(packed["packed_color"])
    rgb = rgba[:, :3]
    if "min_r" in chunks:
        rgb = lerp_chunks(rgb, *ranges("min_", "max_", ("r", "g", "b")))
    return {
        "means": means,
        "log_scales": log_scales,
        "quats": unpack_rotation(packed["packed_rotation"]),
        "opacity_logits": alpha_to_logit(rgba[:, 3]),
        "sh_dc": (rgb - 0.5) / SH_C0,
        "sh_rest": _sh_rest(sh, n, path),
    }


def _names(element: plyfile.PlyElement) -> list[str]:
    return [p.name for p in element.properties]


def _elements(ply: plyfile.PlyData, path: PathLike):
    """Check the element/property layout; return (chunk, vertex, sh or None)."""
    elements = {e.name: e for e in ply.elements}
    for e in ply.elements:
        try:
            element_columns(e)
        except TypeError as err:
            raise format_error(path, f"compressed PLY element '{e.name}' has a list property '{err}'") from None
    if "vertex" not in elements:
        raise format_error(path, "compressed PLY has a 'chunk' element but no 'vertex' element")
    chunk, vertex = elements["chunk"], elements["vertex"]
    extra = sorted(set(elements) - {"chunk", "vertex", "sh"})
    if extra:
        logger.warning("%s: ignoring compressed-PLY elements %s", path, ", ".join(extra))

    chunk_names = _names(chunk)
    missing = [p for p in CHUNK_REQUIRED if p not in chunk_names]
    if missing:
        raise format_error(path, f"compressed PLY chunk element lacks {', '.join(missing)}")
    has_color = [p in chunk_names for p in CHUNK_COLOR]
    if any(has_color) and not all(has_color):
        absent = [p for p, h in zip(CHUNK_COLOR, has_color) if not h]
        raise format_error(path, f"compressed PLY chunk element has some colour ranges but lacks {', '.join(absent)}")
    vertex_names = _names(vertex)
    missing = [p for p in PACKED if p not in vertex_names]
    if missing:
        raise format_error(path, f"compressed PLY vertex element lacks {', '.join(missing)}")
    for p in PACKED:
        kind = np.dtype(vertex.ply_property(p).val_dtype)
        if kind.kind != "u" or kind.itemsize != 4:
            raise format_error(path, f"compressed PLY property '{p}' is {kind}; expected uint")
    expected_chunks = -(-vertex.count // CHUNK_SIZE)
    if chunk.count != expected_chunks:
        raise format_error(
            path,
            f"{chunk.count} chunks for {vertex.count} Gaussians; expected {expected_chunks} (one per {CHUNK_SIZE})",
        )
    sh = elements.get("sh")
    if sh is not None and sh.count != vertex.count:
        raise format_error(path, f"'sh' element has {sh.count} rows; expected one per Gaussian ({vertex.count})")
    return chunk, vertex, sh


def _sh_rest(sh: plyfile.PlyElement | None, n: int, path: PathLike) -> np.ndarray:
    """(N, K, 3) float64 higher-order SH from the optional ``sh`` element."""
    if sh is None:
        return np.zeros((n, 0, 3), dtype=np.float64)
    names = _names(sh)
    sh_degree_for_f_rest(path, len(names))
    expected = [f"f_rest_{i}" for i in range(len(names))]
    if sorted(names, key=_index) != expected:
        raise format_error(path, f"'sh' element properties must be f_rest_0..f_rest_{len(names) - 1}")
    not_bytes = [p.name for p in sh.properties if np.dtype(p.val_dtype) != np.uint8]
    if not_bytes:
        raise format_error(path, f"'sh' element property '{not_bytes[0]}' is not uchar")
    raw = np.stack([np.asarray(sh.data[name]) for name in expected], axis=1) if n else np.zeros((0, len(names)))
    return f_rest_to_sh_rest(decode_sh_bytes(raw))


def _index(name: str) -> int:
    tail = name.rsplit("_", 1)[-1]
    return int(tail) if tail.isdigit() else -1


__all__ = [
    "CHUNK_SIZE",
    "decode_plydata",
    "decode_sh_bytes",
    "lerp_chunks",
    "read_compressed_ply",
    "unpack_8888",
    "unpack_111011",
    "unpack_rotation",
    "unpack_unorm",
]
