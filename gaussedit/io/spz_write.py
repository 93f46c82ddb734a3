"""Writing Niantic ``.spz`` scenes (versions 3 and 4): :func:`pack` quantises a scene into the arrays,
:func:`serialize` frames them, :func:`write_spz` does both atomically. The format and the exact rounding are
described in :mod:`gaussedit.io.spz`."""

from __future__ import annotations

import logging
import zlib

import numpy as np
import torch

from gaussedit.io._common import (
    PathLike,
    check_writable,
    format_error,
)
from gaussedit.io.atomic import atomic_write
from gaussedit.io.spz import (  # the format's constants and the decoders the writer checks itself against
    _LEGACY_HEADER,
    _MAG_MASK,
    _OTHER_SLOTS,
    _SQRT1_2,
    _TOC_ENTRY,
    _V4_HEADER,
    COLOR_SCALE,
    DEFAULT_FRACTIONAL_BITS,
    DEFAULT_SH1_BITS,
    DEFAULT_SH_REST_BITS,
    DEFAULT_VERSION,
    MAGIC,
    MAX_FRACTIONAL_BITS,
    MIN_FRACTIONAL_BITS,
    WRITE_VERSIONS,
    ZSTD_LEVEL,
    CoordinateSystem,
    SpzPacked,
    _check_coordinates,
    _flip_rub_rdf,
    decode_rotations,
)
from gaussedit.scene.gaussians import Gaussians

logger = logging.getLogger(__name__)


# ====================================================================================== writing
def _round_half_away(x: np.ndarray) -> np.ndarray:
    """``std::round`` of float32 values, as float64 (exact for every float32)."""
    x64 = x.astype(np.float64)
    return np.copysign(np.floor(np.abs(x64) + 0.5), x64)


def _to_uint8(x: np.ndarray) -> np.ndarray:
    """Niantic's ``toUint8``: round half away from zero, clamp to 0..255."""
    return np.clip(_round_half_away(x), 0.0, 255.0).astype(np.uint8)


def _choose_fractional_bits(means: np.ndarray, fractional_bits: int | None, path: PathLike, reach: float) -> int:
    """The position precision (see :func:`pack`); ``reach`` is max |position| at the scene's own precision."""
    limit = float(np.max(np.abs(means))) if means.size else 0.0

    def fits(fb: int) -> bool:
        v = _round_half_away(np.float32(limit) * np.float32(2.0**fb))
        return bool(v <= (1 << 23) - 1)  # -2^23 is representable too, but the bound on |p| keeps it symmetric

    if fractional_bits is not None:
        if not MIN_FRACTIONAL_BITS <= fractional_bits <= MAX_FRACTIONAL_BITS:
            raise ValueError(f"fractional_bits must be in {MIN_FRACTIONAL_BITS}..{MAX_FRACTIONAL_BITS}, got {fractional_bits}")
        if not fits(fractional_bits):
            raise format_error(
                path,
                f"cannot write .spz: positions reach {reach:.6g}, beyond the ±{2.0 ** (23 - fractional_bits):g} that "
                f"24-bit positions with {fractional_bits} fractional bits hold",
            )
        return fractional_bits
    for fb in range(DEFAULT_FRACTIONAL_BITS, MIN_FRACTIONAL_BITS - 1, -1):
        if fits(fb):
            if fb != DEFAULT_FRACTIONAL_BITS:
                logger.info("%s: positions reach %.6g; writing them with %d fractional bits (steps of %g)",
                            path, reach, fb, 2.0**-fb)  # fmt: skip
            return fb
    raise format_error(
        path,
        f"cannot write .spz: positions reach {reach:.6g}, beyond the ±{2.0 ** (23 - MIN_FRACTIONAL_BITS):g} that "
        ".spz's 24-bit positions hold; scale the scene down first",
    )


def _pack_positions(means: np.ndarray, fb: int) -> np.ndarray:
    fixed = _round_half_away(means * np.float32(2.0**fb)).astype(np.int64) & 0xFFFFFF
    out = np.empty(means.shape + (3,), dtype=np.uint8)
    for i in range(3):
        out[..., i] = (fixed >> (8 * i)) & 0xFF
    return out


def _peak_scaled_quats(quats: torch.Tensor, q32: np.ndarray) -> np.ndarray:
    """``q32`` with the rows whose squares would overflow or underflow float32 scaled to a peak of 1 first (from the
    original precision; a quaternion's scale does not matter). Other rows are left as they are, bit for bit."""
    q = quats.to(device="cpu", dtype=torch.float64).numpy()
    peak = np.max(np.abs(q), axis=1) if q.size else np.zeros(0)
    odd = (peak > 0) & ((peak > 1e18) | (peak < 1e-18))
    if not odd.any():
        return q32
    out = q32.copy()
    out[odd] = (q[odd] / peak[odd, None]).astype(np.float32)
    return out


def _normalise_xyzw(quats_wxyz: np.ndarray) -> np.ndarray:
    """(N, 4) float32 xyzw unit quaternions, normalised as Niantic does (float32, x² + y² + z² + w² in order);
    zero quaternions become the identity."""
    q = quats_wxyz[:, [1, 2, 3, 0]].astype(np.float32)
    ss = q[:, 0] * q[:, 0] + q[:, 1] * q[:, 1] + q[:, 2] * q[:, 2] + q[:, 3] * q[:, 3]
    zero = ss == 0
    q[zero] = np.array([0.0, 0.0, 0.0, 1.0], dtype=np.float32)
    norm = np.sqrt(np.where(zero, np.float32(1.0), ss))
    return q / norm[:, None]


def _smallest_three(q: np.ndarray, *, truncate: np.ndarray | None = None) -> np.ndarray:
    """Pack (N, 4) float32 xyzw unit quaternions; magnitudes rounded (``truncate`` rows: floored)."""
    n = q.shape[0]
    rows = np.arange(n)
    largest = np.argmax(np.abs(q), axis=1)  # the first of equal magnitudes, as Niantic's strict '>' scan
    negate = q[rows, largest] < 0
    comp = largest.astype(np.uint32)
    for j in range(3):
        v = q[rows, _OTHER_SLOTS[largest, j]]
        scaled = np.float32(_MAG_MASK) * (np.abs(v) / _SQRT1_2)
        if truncate is not None:
            scaled = np.where(truncate, scaled, scaled + np.float32(0.5))
        else:
            scaled = scaled + np.float32(0.5)
        mag = np.minimum(np.floor(scaled.astype(np.float64)), _MAG_MASK).astype(np.uint32)
        negbit = ((v < 0) ^ negate) & (mag > 0)  # a zero magnitude carries no sign
        comp = (comp << np.uint32(10)) | (negbit.astype(np.uint32) << np.uint32(9)) | mag
    out = np.empty((n, 4), dtype=np.uint8)
    for i in range(4):
        out[:, i] = (comp >> np.uint32(8 * i)) & np.uint32(0xFF)
    return out


def _decode_smallest_three(words: np.ndarray) -> np.ndarray:
    """(N, 4) float32 wxyz quaternions of (N, 4) uint8 smallest-three rotations, as a reader holds them."""
    n = words.shape[0]
    empty = np.zeros((n, 0), np.uint8)
    probe = SpzPacked(3, 0, 0, 0, empty, np.zeros(n, np.uint8), empty, empty, words, np.zeros((n, 0, 3), np.uint8))
    return decode_rotations(probe).astype(np.float32)


def _pack_rotations(quats_wxyz: np.ndarray) -> np.ndarray:
    """Smallest-three rotations that a decode and re-encode reproduce (see the module docstring)."""
    q = _normalise_xyzw(quats_wxyz)
    packed = _smallest_three(q)

    def unstable(words: np.ndarray) -> np.ndarray:
        return np.any(_smallest_three(_normalise_xyzw(_decode_smallest_three(words))) != words, axis=1)

    bad = unstable(packed)
    if bad.any():  # near ties: truncated magnitudes keep the dropped component the largest once decoded
        packed[bad] = _smallest_three(q[bad], truncate=np.ones(int(bad.sum()), dtype=bool))
        still = unstable(packed)
        for _ in range(3):  # exact ties that float rounding breaks the other way: settle on re-encoding's fixed point
            if not still.any():
                break
            packed[still] = _smallest_three(_normalise_xyzw(_decode_smallest_three(packed[still])))
            still = unstable(packed)
        if still.any():
            logger.debug("%d rotations do not reach a fixed point of re-encoding", int(still.sum()))
    return packed


def _quantize_sh(x: np.ndarray, bits: int) -> np.ndarray:
    bucket = 1 << (8 - bits)
    q = np.clip(_round_half_away(x * np.float32(128.0)), -1e6, 1e6) + 128.0
    q = np.floor_divide(q.astype(np.int64) + bucket // 2, bucket) * bucket
    return np.clip(q, 0, 255).astype(np.uint8)


def pack(
    gaussians: Gaussians,
    *,
    version: int = DEFAULT_VERSION,
    fractional_bits: int | None = None,
    sh1_bits: int = DEFAULT_SH1_BITS,
    sh_rest_bits: int = DEFAULT_SH_REST_BITS,
    coordinate_system: CoordinateSystem = "rdf",
    path: PathLike = "<scene>",
) -> SpzPacked:
    """Quantise a scene as ``spz::packGaussians`` does (see the module docstring).

    Args:
        gaussians: the scene (finite; any device/dtype: converted to float32 first, as Niantic's cloud is).
        version: 3 or 4 (the arrays are the same; only the container differs).
        fractional_bits: position precision; None picks 12, or fewer when the scene is larger than ±2048.
        sh1_bits, sh_rest_bits: bits kept for degree-1 and higher SH coefficients (1-8).
        coordinate_system: frame of the numbers written ("rdf": gaussedit's own, no conversion; "rub": flipped).
        path: for messages.

    Raises:
        SceneFormatError: positions too large for 24-bit fixed point.
    """
    if version not in WRITE_VERSIONS:
        raise ValueError(f"version must be one of {WRITE_VERSIONS}, got {version!r}")
    for name, bits in (("sh1_bits", sh1_bits), ("sh_rest_bits", sh_rest_bits)):
        if not 1 <= bits <= 8:
            raise ValueError(f"{name} must be in 1..8, got {bits}")
    _check_coordinates(coordinate_system)
    g = gaussians.detach()
    a = {name: t.to(device="cpu", dtype=torch.float32).contiguous().numpy() for name, t in g.tensors()}
    a["quats"] = _peak_scaled_quats(g.quats, a["quats"])
    if coordinate_system == "rub":
        _flip_rub_rdf(a)
        a = {k: v.astype(np.float32) for k, v in a.items()}
    n = len(g)
    reach = float(g.means.detach().abs().max()) if n else 0.0
    fb = _choose_fractional_bits(a["means"], fractional_bits, path, reach)
    with np.errstate(over="ignore"):
        alpha = np.float32(1.0) / (np.float32(1.0) + np.exp(-a["opacity_logits"]))
    sh = a["sh_rest"]
    k = sh.shape[1]
    sh_bytes = np.empty(sh.shape, dtype=np.uint8)
    if k:
        sh_bytes[:, :3] = _quantize_sh(sh[:, :3], sh1_bits)
        sh_bytes[:, 3:] = _quantize_sh(sh[:, 3:], sh_rest_bits)
    return SpzPacked(
        version=version,
        sh_degree=g.sh_degree,
        fractional_bits=fb,
        flags=0,
        positions=_pack_positions(a["means"], fb),
        alphas=_to_uint8(alpha * np.float32(255.0)),
        colors=_to_uint8(a["sh_dc"] * np.float32(COLOR_SCALE * 255.0) + np.float32(127.5)),
        scales=_to_uint8((a["log_scales"] + np.float32(10.0)) * np.float32(16.0)),
        rotations=_pack_rotations(a["quats"]) if n else np.zeros((0, 4), np.uint8),
        sh=sh_bytes,
    )


def serialize(packed: SpzPacked) -> bytes:
    """The file bytes of packed arrays: a gzip stream (version 3) or the zstd container (version 4)."""
    n, degree = packed.num_points, packed.sh_degree
    arrays = packed.arrays()
    if packed.version < 4:
        header = _LEGACY_HEADER.pack(MAGIC, packed.version, n, degree, packed.fractional_bits, packed.flags, 0)
        c = zlib.compressobj(6, zlib.DEFLATED, 31, 9)  # Niantic's deflateInit2 settings
        return c.compress(header + b"".join(a.tobytes() for _, a in arrays)) + c.flush()
    import zstandard

    compressor = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
    chunks = [(compressor.compress(a.tobytes()), a.size) for _, a in arrays if a.size]
    header = _V4_HEADER.pack(MAGIC, 4, n, degree, packed.fractional_bits, packed.flags, len(chunks), _V4_HEADER.size)
    toc = b"".join(_TOC_ENTRY.pack(len(c), size) for c, size in chunks)
    return header + toc + b"".join(c for c, _ in chunks)


def write_spz(
    gaussians: Gaussians,
    path: PathLike,
    *,
    version: int = DEFAULT_VERSION,
    fractional_bits: int | None = None,
    sh1_bits: int = DEFAULT_SH1_BITS,
    sh_rest_bits: int = DEFAULT_SH_REST_BITS,
    coordinate_system: CoordinateSystem = "rdf",
) -> None:
    """Write a Niantic ``.spz`` file atomically (version 3 by default; see :func:`pack` for the options).

    Extras are dropped (with a warning): ``.spz`` has no per-Gaussian extra attributes.

    Raises:
        SceneValidationError: inconsistent shapes, NaN/inf in a field or a floating extra (prefixed with the path;
            no file is created).
        SceneFormatError: positions too large for 24-bit fixed point.
    """
    check_writable(gaussians, path, ".spz")
    if gaussians.extras:
        logger.warning("%s: .spz cannot store extras %s; dropped", path, ", ".join(gaussians.extras))
    packed = pack(
        gaussians,
        version=version,
        fractional_bits=fractional_bits,
        sh1_bits=sh1_bits,
        sh_rest_bits=sh_rest_bits,
        coordinate_system=coordinate_system,
        path=path,
    )
    blob = serialize(packed)
    with atomic_write(path) as f:
        f.write(blob)
    logger.debug("wrote %d Gaussians (SH degree %d, .spz v%d) to %s", len(gaussians), gaussians.sh_degree, version, path)


__all__ = ["pack", "serialize", "write_spz"]
