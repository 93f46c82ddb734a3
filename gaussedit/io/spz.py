"""Niantic ``.spz`` scenes: read versions 2, 3 and 4, write versions 3 (default) and 4.

Two containers share one set of quantised attribute arrays ("packed" data); only the framing differs:

* **versions 2 and 3**: the whole file is one gzip stream holding a 16-byte header
  (``<u32 magic 0x5053474e "NGSP", u32 version, u32 N, u8 sh_degree, u8 fractional_bits, u8 flags, u8 0>``)
  followed by the arrays, back to back, in the order below (trailing extension bytes are ignored).
* **version 4**: a plaintext 32-byte header (the same first 15 bytes, then ``u8 num_streams``,
  ``u32 toc_offset`` and 12 zero bytes), optional extensions, a table of contents of ``num_streams`` pairs
  ``<u64 compressed_size, u64 uncompressed_size>`` and then one **zstd** frame per non-empty array.

================  ==========  ==========================================================================
array             bytes       decode (gaussedit field)
================  ==========  ==========================================================================
positions         9 N         3 x signed 24-bit little-endian fixed point, ``k / 2^fractional_bits`` (means)
alphas            N           ``logit(clip(a / 255, ALPHA_CLAMP, 1 - ALPHA_CLAMP))`` (opacity_logits)
colors            3 N         ``(c / 255 - 0.5) / 0.15`` (sh_dc; 0.15 is spz's colour scale, not SH_C0)
scales            3 N         ``s / 16 - 10`` (log_scales)
rotations         3 N / 4 N   v2: x, y, z as ``b / 127.5 - 1``, w = sqrt(1 - x² - y² - z²);
                              v3+: "smallest three" in a little-endian u32 (below) (quats, wxyz)
sh                3 K N       ``(b - 128) / 128``, coefficient-major, channel fastest: exactly gaussedit's
                              (N, K, 3) ``sh_rest`` layout (K = 0, 3, 8, 15; 24 for degree 4, see below)
================  ==========  ==========================================================================

Smallest-three rotations (v3+) store the quaternion in **xyzw** order: bits 30-31 hold the index (0-3 = x, y, z,
w) of the component with the largest magnitude, which is made positive and dropped; the other three follow in
index order in bits 20-29, 10-19 and 0-9, each a sign bit (bit 9) and a 9-bit magnitude ``m`` meaning
``m / 511 * sqrt(1/2)``. The dropped component is ``sqrt(1 - a² - b² - c²)``.

**Axis convention.** Niantic's library calls its internal frame RUB (x right, y up, z back, OpenGL) and converts
on request from the caller's frame (PLY is "RDF": x right, y down, z front). But the tools that write most
``.spz`` files, and the ones the files are exchanged with, store the scene's own numbers unchanged:
PlayCanvas splat-transform (``from: UNSPECIFIED``, and its reader decodes raw), gsply, and Niantic's own
``ply_to_spz`` / ``spz_to_ply`` command-line tools (default ``UNSPECIFIED``). gaussedit does the same by default
(``coordinate_system="rdf"``: a file's numbers are gaussedit's INRIA/OpenCV-style coordinates, no conversion), so
``gaussedit convert`` agrees with those tools. For files made through Niantic's library from RDF data with the
conversion on (``PackOptions.from = RDF``, e.g. its Python ``ply_to_spz`` default), pass
``coordinate_system="rub"``: positions and quaternions get y and z negated (a 180° turn about x: means
``(x, -y, -z)``, quats ``(w, x, -y, -z)``) and each SH coefficient is multiplied by the sign of its basis
function under that turn.

**Writing** mirrors ``spz::packGaussians`` (float32 arithmetic, round half away from zero), so the arrays gaussedit
writes are the ones Niantic's library (and so splat-transform) writes for the same float32 input, but for the
rotation cases below (and, in principle, a one-step difference where a float32 ``exp`` differs in its last bit):

* positions: ``round(p * 2^fb)``; ``fb`` = 12 (0.24 mm steps over ±2048) unless the scene is larger, then the
  largest ``fb >= 4`` that holds it (the header records it; every reader honours it);
* scales ``round((log_scale + 10) * 16)``, alphas ``round(sigmoid(logit) * 255)``, colours
  ``round(dc * 0.15 * 255 + 127.5)``, all clamped to 0..255 (log-scales outside [-10, 5.94] and colours outside
  about ±3.33 saturate);
* SH ``round(v * 128) + 128`` rounded to a multiple of ``2^(8 - bits)`` (``sh1_bits=5`` for degree 1 and
  ``sh_rest_bits=4`` above, Niantic's defaults, so buckets of 8 and 16; pass 8 and 8 for full 8-bit precision);
* rotations: normalised, smallest three with the magnitudes rounded to nearest. For a quaternion whose two largest
  components are within a few steps of each other, rounding could make a stored component decode larger than the
  reconstructed one, and a second write would then pick another component; there the magnitudes are truncated
  instead (error below one step), and a zero magnitude never carries a sign bit. So reading a file gaussedit
  wrote and writing it again reproduces it byte for byte.

Version 3 (gzip, the default) is the one every reader accepts; version 4 (zstd, what splat-transform 3.x and
Niantic's current library write by default) is read by current readers only. Flags: the antialiased bit (0x1) is
reported with a warning (gaussedit renders ordinary Gaussians); extensions (0x2) are skipped with a warning.
A degree-4 file is read with its degree-4 coefficients dropped (gaussedit's SH stop at degree 3), with a warning.
"""

from __future__ import annotations

import io
import logging
import math
import struct
import zlib
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from gaussedit.io._common import (
    PathLike,
    alpha_to_logit,
    check_input_file,
    format_error,
    make_gaussians,
    one_line,
)
from gaussedit.scene.gaussians import VALID_SH_REST, Gaussians

logger = logging.getLogger(__name__)

MAGIC = 0x5053474E
"""``"NGSP"`` as a little-endian u32."""
MAGIC_BYTES = b"NGSP"
GZIP_MAGIC = b"\x1f\x8b"
READ_VERSIONS = (2, 3, 4)
WRITE_VERSIONS = (3, 4)
DEFAULT_VERSION = 3
COLOR_SCALE = 0.15
DEFAULT_FRACTIONAL_BITS = 12
MIN_FRACTIONAL_BITS = 4
MAX_FRACTIONAL_BITS = 23
"""Range the writer uses (Niantic's encoder limits); the reader accepts 0..24."""
DEFAULT_SH1_BITS = 5
DEFAULT_SH_REST_BITS = 4
ZSTD_LEVEL = 12
"""Niantic's zstd level for version 4."""
FLAG_ANTIALIASED = 0x1
FLAG_EXTENSIONS = 0x2
CoordinateSystem = Literal["rdf", "rub"]
COORDINATE_SYSTEMS = ("rdf", "rub")

_LEGACY_HEADER = struct.Struct("<IIIBBBB")  # 16 bytes
_V4_HEADER = struct.Struct("<IIIBBBBI12x")  # 32 bytes
_TOC_ENTRY = struct.Struct("<QQ")
_SH_DIM = {0: 0, 1: 3, 2: 8, 3: 15, 4: 24}
_MAX_GZIP_RATIO = 1032
"""deflate cannot expand more than this (one 258-byte match per bit pair, plus block overhead)."""
_MAX_ZSTD_RATIO = 1024
_MIN_BYTES_PER_POINT = 9
"""Niantic's reader bound for version 4: at most ``size * 1024 / 9`` points (positions alone take 9 bytes)."""
_EXTENSION_LIMIT = 16 << 20
"""Most bytes accepted after the arrays of a gzip file (Niantic/Adobe extensions)."""
_SQRT1_2 = np.float32(0.707106781186547524401)
"""Niantic's float ``sqrt1_2``, used by the encoder (the decoder uses the float64 value, as splat-transform)."""
_MAG_MASK = 511
_OTHER_SLOTS = np.array([[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]])
"""xyzw indices of the three stored components for each largest index, in bit order (20-29, 10-19, 0-9)."""
_RUB_SH_FLIP = np.array([-1, -1, 1, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1, 1], dtype=np.float64)
"""Sign of each SH basis function (gsplat order, degrees 1-3) under a 180° turn about x (RDF <-> RUB)."""


# ====================================================================================== packed data
@dataclass
class SpzPacked:
    """The quantised arrays of one ``.spz`` file (what is stored, before decoding).

    Attributes:
        version: 2, 3 or 4.
        sh_degree: 0-4 (as stored).
        fractional_bits: position fixed-point precision.
        flags: header flags (0x1 antialiased, 0x2 extensions).
        positions: (N, 3, 3) uint8, 3 little-endian bytes of each signed 24-bit coordinate.
        alphas: (N,) uint8.
        colors: (N, 3) uint8.
        scales: (N, 3) uint8.
        rotations: (N, 3) uint8 (version 2) or (N, 4) uint8 (smallest three, a little-endian u32).
        sh: (N, K, 3) uint8, K = 0, 3, 8, 15 or 24.
    """

    version: int
    sh_degree: int
    fractional_bits: int
    flags: int
    positions: np.ndarray
    alphas: np.ndarray
    colors: np.ndarray
    scales: np.ndarray
    rotations: np.ndarray
    sh: np.ndarray

    @property
    def num_points(self) -> int:
        return int(self.alphas.shape[0])

    def arrays(self) -> list[tuple[str, np.ndarray]]:
        """The arrays in file order, each as its flat bytes."""
        names = ("positions", "alphas", "colors", "scales", "rotations", "sh")
        return [(name, np.ascontiguousarray(getattr(self, name)).reshape(-1)) for name in names]

    def equal(self, other: SpzPacked) -> bool:
        """Same header fields and the same bytes in every array."""
        head = ("version", "sh_degree", "fractional_bits", "flags")
        return all(getattr(self, h) == getattr(other, h) for h in head) and all(
            np.array_equal(a, b) for (_, a), (_, b) in zip(self.arrays(), other.arrays())
        )


def _array_sizes(n: int, version: int, sh_degree: int) -> list[tuple[str, int]]:
    rot = 3 if version == 2 else 4
    return [
        ("positions", 9 * n),
        ("alphas", n),
        ("colors", 3 * n),
        ("scales", 3 * n),
        ("rotations", rot * n),
        ("sh", 3 * _SH_DIM[sh_degree] * n),
    ]


def _bytes_per_point(version: int, sh_degree: int) -> int:
    return sum(size for _, size in _array_sizes(1, version, sh_degree))


def _from_buffers(buffers: dict[str, bytes | np.ndarray], n: int, version: int, sh_degree: int, fb: int, flags: int):
    def arr(name: str, shape: tuple[int, ...]) -> np.ndarray:
        return np.frombuffer(buffers[name], dtype=np.uint8).reshape(shape).copy() if n else np.zeros(shape, np.uint8)

    k = _SH_DIM[sh_degree]
    return SpzPacked(
        version=version,
        sh_degree=sh_degree,
        fractional_bits=fb,
        flags=flags,
        positions=arr("positions", (n, 3, 3)),
        alphas=arr("alphas", (n,)),
        colors=arr("colors", (n, 3)),
        scales=arr("scales", (n, 3)),
        rotations=arr("rotations", (n, 3 if version == 2 else 4)),
        sh=arr("sh", (n, k, 3)) if k else np.zeros((n, 0, 3), np.uint8),
    )


# ====================================================================================== reading
def looks_like_spz(path: PathLike) -> bool:
    """Whether a file's first bytes are a ``.spz`` header: ``NGSP`` (version 4) or a gzip stream that starts with
    it (versions 1-3). Never raises."""
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError:
        return False
    if head.startswith(MAGIC_BYTES):
        return True
    if not head.startswith(GZIP_MAGIC):
        return False
    try:
        return zlib.decompressobj(31).decompress(head, 4) == MAGIC_BYTES
    except zlib.error:
        return False


def read_spz_packed(path: PathLike) -> SpzPacked:
    """The stored (quantised) arrays of a ``.spz`` file, checked against the header.

    Raises:
        SceneFormatError: not a ``.spz`` file, unsupported version or SH degree, corrupt or truncated data.
    """
    size = check_input_file(path, "a Niantic .spz file")
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise format_error(path, f"cannot read the file ({e.strerror or e})") from None
    if len(data) != size:
        raise format_error(path, f"file changed size while being read ({size} -> {len(data)} bytes)")
    if data.startswith(GZIP_MAGIC):
        return _parse_gzip(data, path)
    if data.startswith(MAGIC_BYTES):
        return _parse_v4(data, path)
    raise format_error(
        path, "not a .spz file (neither a gzip stream, as versions 2-3 are, nor an 'NGSP' version-4 header)"
    )


def _check_header(path: PathLike, magic: int, version: int, n: int, degree: int, fb: int, container: str) -> None:
    if magic != MAGIC:
        raise format_error(path, f"not a .spz file (magic 0x{magic:08x} inside the {container}, expected 0x{MAGIC:08x})")
    if version not in READ_VERSIONS:
        hint = " (version 1, with float16 positions, was never released)" if version == 1 else ""
        raise format_error(path, f".spz version {version} is not supported{hint}; gaussedit reads versions 2, 3 and 4")
    if container == "gzip stream" and version >= 4:
        raise format_error(path, f".spz version {version} inside a gzip stream (version-4 files are not gzip-wrapped)")
    if degree not in _SH_DIM:
        raise format_error(path, f".spz header has SH degree {degree}; expected 0-4")
    if fb > 24:
        raise format_error(path, f".spz header has {fb} fractional bits; positions are 24-bit (at most 24)")
    if n > 0x7FFFFFFF:
        raise format_error(path, f".spz header declares {n} Gaussians (more than 2^31 - 1)")


def _parse_gzip(data: bytes, path: PathLike) -> SpzPacked:
    d = zlib.decompressobj(31)
    try:
        head = d.decompress(data, _LEGACY_HEADER.size)
        if len(head) < _LEGACY_HEADER.size:
            head += d.decompress(d.unconsumed_tail, _LEGACY_HEADER.size - len(head))
    except zlib.error as e:
        raise format_error(path, f"corrupt gzip stream ({e})") from None
    if len(head) < _LEGACY_HEADER.size:
        raise format_error(path, f"gzip stream ends after {len(head)} bytes, inside the 16-byte .spz header (truncated?)")
    magic, version, n, degree, fb, flags, _ = _LEGACY_HEADER.unpack(head)
    _check_header(path, magic, version, n, degree, fb, "gzip stream")
    body_size = n * _bytes_per_point(version, degree)
    if _LEGACY_HEADER.size + body_size > _MAX_GZIP_RATIO * len(data) + 1024:
        raise format_error(
            path,
            f"header declares {n} Gaussians ({body_size} bytes of data), more than a {len(data)}-byte gzip file can "
            "hold (truncated or corrupt?)",
        )
    cap = body_size + _EXTENSION_LIMIT
    try:
        body = d.decompress(d.unconsumed_tail, cap)
    except zlib.error as e:
        raise format_error(path, f"corrupt gzip stream ({e})") from None
    if len(body) < body_size:
        per_point = _bytes_per_point(version, degree)
        have = len(body) // per_point if per_point else 0
        raise format_error(path, f"data ends after {len(body)} of {body_size} bytes ({have} of {n} Gaussians; truncated?)")
    if not d.eof:
        if len(body) >= cap:
            raise format_error(path, f"more than {_EXTENSION_LIMIT >> 20} MiB of data after the {n} Gaussians")
        raise format_error(path, "gzip stream ends without its end marker (truncated?)")
    buffers, offset = {}, 0
    for name, nbytes in _array_sizes(n, version, degree):
        buffers[name] = body[offset : offset + nbytes]
        offset += nbytes
    if offset < len(body) and not flags & FLAG_EXTENSIONS:
        logger.debug("%s: ignoring %d bytes after the .spz data", path, len(body) - offset)
    return _from_buffers(buffers, n, version, degree, fb, flags)


def _parse_v4(data: bytes, path: PathLike) -> SpzPacked:
    if len(data) < _V4_HEADER.size:
        raise format_error(path, f"file ends after {len(data)} bytes, inside the 32-byte .spz header (truncated?)")
    magic, version, n, degree, fb, flags, num_streams, toc = _V4_HEADER.unpack_from(data, 0)
    _check_header(path, magic, version, n, degree, fb, "header")
    if n * _MIN_BYTES_PER_POINT > len(data) * _MAX_ZSTD_RATIO:
        raise format_error(
            path, f"header declares {n} Gaussians, more than a {len(data)}-byte file can hold (truncated or corrupt?)"
        )
    expected = [(name, nbytes) for name, nbytes in _array_sizes(n, version, degree) if nbytes]
    if num_streams != len(expected):
        raise format_error(path, f"header lists {num_streams} data streams; {len(expected)} expected for {n} Gaussians")
    toc_end = toc + num_streams * _TOC_ENTRY.size
    if toc < _V4_HEADER.size or toc_end > len(data):
        raise format_error(path, f"table of contents at byte {toc} lies outside the {len(data)}-byte file (truncated?)")
    try:
        import zstandard
    except ImportError:  # pragma: no cover - zstandard is a dependency
        raise format_error(path, "reading a version-4 .spz needs the 'zstandard' package (pip install zstandard)") from None
    decompressor = zstandard.ZstdDecompressor()
    buffers, offset = {}, toc_end
    for i, (name, nbytes) in enumerate(expected):
        csize, usize = _TOC_ENTRY.unpack_from(data, toc + i * _TOC_ENTRY.size)
        if usize != nbytes:
            raise format_error(path, f"stream {i} ({name}) holds {usize} bytes; {nbytes} expected for {n} Gaussians")
        if csize > len(data) - offset:
            raise format_error(path, f"stream {i} ({name}) runs past the end of the file (truncated?)")
        try:
            chunk, extra = _zstd_read(decompressor, data[offset : offset + csize], nbytes)
        except zstandard.ZstdError as e:
            raise format_error(path, f"stream {i} ({name}) is not valid zstd data ({one_line(e)})") from None
        if len(chunk) != nbytes or extra:
            got = f"more than {nbytes}" if extra else str(len(chunk))
            raise format_error(path, f"stream {i} ({name}) decompresses to {got} bytes; {nbytes} expected")
        buffers[name] = chunk
        offset += csize
    if offset != len(data):
        raise format_error(path, f"{len(data) - offset} bytes after the last data stream (corrupt?)")
    return _from_buffers(buffers, n, version, degree, fb, flags)


def _zstd_read(decompressor, frame: bytes, nbytes: int) -> tuple[bytes, bool]:
    """At most ``nbytes`` decompressed bytes of one zstd frame, and whether there are more. Streamed, so a frame
    header that declares a huge content size allocates nothing (``decompress`` would trust it)."""
    with decompressor.stream_reader(io.BytesIO(frame), read_across_frames=False) as reader:
        parts, have = [], 0
        while have < nbytes:
            part = reader.read(nbytes - have)
            if not part:
                break
            parts.append(part)
            have += len(part)
        return b"".join(parts), bool(reader.read(1))


def decode_positions(packed: SpzPacked) -> np.ndarray:
    """(N, 3) float64 positions: sign-extended 24-bit integers times ``2^-fractional_bits`` (exact)."""
    b = packed.positions.astype(np.int32)
    v = b[..., 0] | (b[..., 1] << 8) | (b[..., 2] << 16)
    v = np.where(v & 0x800000, v - 0x1000000, v)
    return v.astype(np.float64) * 2.0 ** -packed.fractional_bits


def decode_rotations(packed: SpzPacked) -> np.ndarray:
    """(N, 4) float64 **wxyz** quaternions (unit length up to rounding, the reconstructed component >= 0)."""
    r = packed.rotations
    n = r.shape[0]
    xyzw = np.empty((n, 4), dtype=np.float64)
    if packed.version == 2:
        xyz = r.astype(np.float64) / 127.5 - 1.0
        xyzw[:, :3] = xyz
        xyzw[:, 3] = np.sqrt(np.maximum(0.0, 1.0 - np.sum(xyz * xyz, axis=1)))
    else:
        comp = r.astype(np.uint32)
        comp = comp[:, 0] | (comp[:, 1] << 8) | (comp[:, 2] << 16) | (comp[:, 3] << 24)
        largest = (comp >> 30).astype(np.intp)
        rows = np.arange(n)
        slots = _OTHER_SLOTS[largest]
        total = np.zeros(n, dtype=np.float64)
        for j, shift in enumerate((20, 10, 0)):
            bits = comp >> np.uint32(shift)
            value = math.sqrt(0.5) * (bits & np.uint32(_MAG_MASK)).astype(np.float64) / _MAG_MASK
            value = np.where(bits & np.uint32(512), -value, value)
            xyzw[rows, slots[:, j]] = value
            total += value * value
        xyzw[rows, largest] = np.sqrt(np.maximum(0.0, 1.0 - total))
    return xyzw[:, [3, 0, 1, 2]]


def unpack(packed: SpzPacked, coordinate_system: CoordinateSystem = "rdf") -> dict[str, np.ndarray]:
    """Decode packed arrays into the scene arrays (see the module docstring).

    Returns:
        ``means`` (N, 3), ``log_scales`` (N, 3), ``quats`` (N, 4) wxyz, ``opacity_logits`` (N,), ``sh_dc`` (N, 3),
        ``sh_rest`` (N, K, 3) with K <= 15, all float64, in gaussedit's frame (``coordinate_system`` says which
        frame the file's numbers are in).
    """
    _check_coordinates(coordinate_system)
    k = min(_SH_DIM[packed.sh_degree], VALID_SH_REST[3])
    arrays = {
        "means": decode_positions(packed),
        "log_scales": packed.scales.astype(np.float64) / 16.0 - 10.0,
        "quats": decode_rotations(packed),
        "opacity_logits": alpha_to_logit(packed.alphas.astype(np.float64) / 255.0),
        "sh_dc": (packed.colors.astype(np.float64) / 255.0 - 0.5) / COLOR_SCALE,
        "sh_rest": (packed.sh[:, :k, :].astype(np.float64) - 128.0) / 128.0,
    }
    if coordinate_system == "rub":
        _flip_rub_rdf(arrays)
    return arrays


def read_spz(
    path: PathLike,
    *,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
    coordinate_system: CoordinateSystem = "rdf",
) -> Gaussians:
    """Read a Niantic ``.spz`` file (versions 2, 3, 4; SH degree 0-3, degree 4 truncated to 3).

    Args:
        path: the file.
        device, dtype: where the tensors go and their floating dtype (decoding is float64, then cast).
        coordinate_system: "rdf" (default: the file holds gaussedit's own coordinates, as splat-transform, gsply
            and Niantic's command-line tools write them) or "rub" (Niantic's internal frame: y and z are flipped).

    Returns:
        The scene, not validated (every decoded value is finite). No extras.

    Raises:
        SceneFormatError: not a ``.spz`` file, unsupported version, corrupt or truncated data.
    """
    packed = read_spz_packed(path)
    if packed.flags & FLAG_ANTIALIASED:
        logger.warning("%s: the file marks its Gaussians as antialiased (mip-splatting); gaussedit treats them as "
                       "ordinary Gaussians", path)  # fmt: skip
    if packed.flags & FLAG_EXTENSIONS:
        logger.warning("%s: skipping the file's .spz extensions", path)
    if packed.sh_degree > 3:
        logger.warning("%s: dropping the SH degree-4 coefficients (gaussedit supports SH degree 0-3)", path)
    g = make_gaussians(unpack(packed, coordinate_system), device=device, dtype=dtype)
    logger.debug("read %d Gaussians (SH degree %d, .spz v%d) from %s", len(g), g.sh_degree, packed.version, path)
    return g


def _check_coordinates(coordinate_system: str) -> None:
    if coordinate_system not in COORDINATE_SYSTEMS:
        raise ValueError(f"coordinate_system must be one of {COORDINATE_SYSTEMS}, got {coordinate_system!r}")


def _flip_rub_rdf(arrays: dict[str, np.ndarray]) -> None:
    """RUB <-> RDF in place (its own inverse): a 180° turn about x."""
    arrays["means"] = arrays["means"] * np.array([1.0, -1.0, -1.0], dtype=arrays["means"].dtype)
    arrays["quats"] = arrays["quats"] * np.array([1.0, 1.0, -1.0, -1.0], dtype=arrays["quats"].dtype)
    k = arrays["sh_rest"].shape[1]
    arrays["sh_rest"] = arrays["sh_rest"] * _RUB_SH_FLIP[:k, None].astype(arrays["sh_rest"].dtype)


__all__ = [
    "COORDINATE_SYSTEMS",
    "READ_VERSIONS",
    "WRITE_VERSIONS",
    "SpzPacked",
    "decode_positions",
    "decode_rotations",
    "looks_like_spz",
    "read_spz",
    "read_spz_packed",
    "unpack",
]
