"""Property-based fuzzing of the scene readers (INRIA PLY, ``.splat``, SuperSplat compressed PLY).

The property, for every mutated input: ``load_scene(path)`` (validating, the default) either returns
:class:`Gaussians` whose tensors are all finite, or raises :class:`SceneFormatError` / :class:`SceneValidationError`
with a one-line message that starts with the path and says what is wrong (no wrapped ``MemoryError: ...``);
:func:`detect_format` either names a readable format or raises
:class:`SceneFormatError`. Never another exception, never a hang (a per-example alarm), and never a large
allocation: on Linux the address space is capped a little above its current size while the file is read, so a
header that declares more rows than the file holds must be refused from the file size before numpy allocates.

Seeds are small valid files made here with the project's writers (and :mod:`plyfile` for ASCII, big-endian and
compressed layouts), plus small samples of the real files in ``shared/data`` where that folder exists.
Mutations: truncation, bit flips, byte overwrites (including NaN/inf float patterns), insertions, deletions and
header edits (counts, property types, removed/duplicated/renamed/reordered property lines, the format line,
garbage lines, a missing ``end_header``, CRLF line endings, extra elements with huge counts).
"""

from __future__ import annotations

import contextlib
import functools
import re
import signal
import struct
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st
from plyfile import PlyData, PlyElement

from gaussedit.errors import SceneFormatError, SceneValidationError
from gaussedit.io import SUPPORTED_READ, detect_format, load_scene
from gaussedit.io.compressed_ply import CHUNK_COLOR, CHUNK_REQUIRED, PACKED
from gaussedit.io.ply import vertex_records, write_ply
from gaussedit.io.splat import write_splat
from gaussedit.scene import VALID_SH_REST, Gaussians
from gaussedit.scene.procedural import cube_on_ground

try:
    import resource
except ImportError:  # not POSIX: no address-space cap (the hang alarm needs SIGALRM too)
    resource = None

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # garbage decodes quietly; validation reports it

FUZZ = settings(
    max_examples=300,
    deadline=None,  # the alarm below guards against hangs; timings on a shared CI core vary too much
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
HANG_SECONDS = 10
"""An example still reading after this long is a hang (they take milliseconds)."""
ALLOCATION_HEADROOM = 512 << 20
"""While a file is read, the address space may grow by at most this much (the seeds are a few KiB)."""

PLY_TYPES = ["char", "uchar", "short", "ushort", "int", "uint", "float", "double", "int8", "uint8", "int16",
             "uint16", "int32", "uint32", "float32", "float64", "real", "list uchar int", "list uint float"]  # fmt: skip
COUNTS = ["0", "1", "2", "3", "255", "256", "257", "-1", "2147483648", "4294967297", "9223372036854775808",
          str(10**15), str(10**30), "1.5", "abc", "", "+3", "0x10", "1_0"]  # fmt: skip
FORMATS = ["ascii 1.0", "binary_little_endian 1.0", "binary_big_endian 1.0", "binary_little_endian 2.0",
           "binary_middle_endian 1.0", "ascii", ""]  # fmt: skip
NAMES = ["x", "y", "opacity", "rot_0", "f_rest_0", "f_rest_9", "nx", "packed_position", "packed_color", "min_x",
         "max_scale_z", "min_r", "f_dc_0", "scale_2", "junk"]  # fmt: skip
SPECIAL = [struct.pack("<f", v) for v in (float("nan"), float("inf"), float("-inf"), 3.4e38, -1e-45, 0.0)] + [
    struct.pack(">f", float("nan")), struct.pack("<d", float("inf")), b"\xff\xff\xff\xff", b"\x00\x00\x00\x00",
    b"\n", b"\r\n", b" ", b"nan ", b"inf ", b"-inf ", b"1e999 ", b"end_header\n", b"element vertex 1000000000\n",
]  # fmt: skip


# ====================================================================================== seeds
def _scene(n: int, degree: int, seed: int, dtype: torch.dtype = torch.float32) -> Gaussians:
    gen = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=gen, dtype=dtype)
    return Gaussians(r(n, 3), r(n, 3) - 3, r(n, 4), r(n), r(n, 3), r(n, VALID_SH_REST[degree], 3) * 0.3)


def _ply_bytes(records: np.ndarray, *, text: bool = False, byte_order: str = "<", others=()) -> bytes:
    elements = [PlyElement.describe(records, "vertex"), *others]
    out = _Buffer()
    PlyData(elements, text=text, byte_order=byte_order, comments=["fuzz seed"]).write(out)
    return out.getvalue()


class _Buffer:
    """A minimal binary sink for :meth:`PlyData.write` (it wants a stream with ``write``)."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, b) -> int:
        self.parts.append(bytes(b))
        return len(b)

    def getvalue(self) -> bytes:
        return b"".join(self.parts)


def _written(write: Callable[[Gaussians, Path], None], g: Gaussians, folder: Path, name: str) -> bytes:
    path = folder / name
    write(g, path)
    return path.read_bytes()


def _compressed_bytes(n: int, sh_props: int, seed: int, *, colour: bool = True) -> bytes:
    """A valid compressed PLY with random packed words (a seed, so it need not encode a particular scene)."""
    rng = np.random.default_rng(seed)
    chunks = -(-n // 256)
    names = list(CHUNK_REQUIRED) + (list(CHUNK_COLOR) if colour else [])
    chunk = np.zeros(chunks, dtype=[(k, "<f4") for k in names])
    for k in names:
        lo = k.startswith("min")
        chunk[k] = rng.uniform(-2, 0, chunks) if lo else rng.uniform(0.5, 2, chunks)
    vertex = np.zeros(n, dtype=[(k, "<u4") for k in PACKED])
    for k in PACKED:
        vertex[k] = rng.integers(0, 2**32, n, dtype=np.uint32)
    elements = [PlyElement.describe(chunk, "chunk"), PlyElement.describe(vertex, "vertex")]
    if sh_props:
        sh = np.zeros(n, dtype=[(f"f_rest_{i}", "u1") for i in range(sh_props)])
        for i in range(sh_props):
            sh[f"f_rest_{i}"] = rng.integers(0, 256, n, dtype=np.uint8)
        elements.append(PlyElement.describe(sh, "sh"))
    out = _Buffer()
    PlyData(elements, byte_order="<", comments=["fuzz seed"]).write(out)
    return out.getvalue()


@functools.cache
def _seeds(kind: str, tmp: str) -> dict[str, bytes]:
    """Seed files (name -> bytes) for one reader; written with the project's writers where it has one."""
    folder = Path(tmp)
    if kind == "ply":
        g1 = _scene(4, 1, 0)
        g1.extras = {"label": np.arange(4, dtype=np.uint8), "nx": np.linspace(-1, 1, 4).astype(np.float32)}
        g0 = _scene(3, 0, 1)
        small = cube_on_ground(face_resolution=1, ground_extent=0.2, ground_spacing=0.2).gaussians
        return {
            "le.ply": _written(write_ply, g1, folder, "seed_le.ply"),
            "procedural.ply": _written(write_ply, small, folder, "seed_proc.ply"),
            "ascii.ply": _ply_bytes(vertex_records(g0), text=True),
            "be.ply": _ply_bytes(vertex_records(g0), byte_order=">"),
            "face.ply": _ply_bytes(
                vertex_records(g0),
                others=[PlyElement.describe(np.array([([0, 1, 2],)], dtype=[("vertex_indices", "O")]), "face")],
            ),
        }
    if kind == "splat":
        small = cube_on_ground(face_resolution=1, ground_extent=0.2, ground_spacing=0.2).gaussians
        return {
            "random.splat": _written(write_splat, _scene(4, 0, 2), folder, "seed.splat"),
            "procedural.splat": _written(write_splat, small, folder, "seed_proc.splat"),
        }
    if kind == "compressed":
        return {
            "sh1.compressed.ply": _compressed_bytes(5, 9, 3),
            "two_chunks.compressed.ply": _compressed_bytes(257, 0, 4),
            "old.compressed.ply": _compressed_bytes(3, 0, 5, colour=False),
        }
    raise ValueError(kind)


def _shared_seeds(data: Path) -> dict[str, bytes]:
    """Small samples of the real files: 8 rows of each INRIA scene (their own property order and types), the
    first 8 records of each ``.splat``, the 64-splat compressed file and one chunk of the guitar."""
    out: dict[str, bytes] = {}
    for p in sorted((data / "scenes").glob("*.ply")):
        ply = PlyData.read(str(p))
        out[f"real_{p.name}"] = _ply_bytes(np.array(ply["vertex"].data[:8]))
    for p in sorted((data / "splat").glob("*.splat")):
        with open(p, "rb") as f:
            out[f"real_{p.name}"] = f.read(8 * 32)
    small = data / "compressed" / "test_sh3.compressed.ply"
    if small.is_file():
        out["real_test_sh3.compressed.ply"] = small.read_bytes()
    guitar = data / "compressed" / "guitar.compressed.ply"
    if guitar.is_file():
        ply = PlyData.read(str(guitar))
        elements = [PlyElement.describe(np.array(ply["chunk"].data[:1]), "chunk"),
                    PlyElement.describe(np.array(ply["vertex"].data[:256]), "vertex")]  # fmt: skip
        buf = _Buffer()
        PlyData(elements, byte_order="<").write(buf)
        out["real_guitar.compressed.ply"] = buf.getvalue()
    return out


# ====================================================================================== mutations
def _split_header(data: bytes) -> tuple[list[bytes], bytes] | None:
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply") or end < 0:
        return None
    return data[:end].split(b"\n")[:-1] + [b"end_header"], data[end + len(b"end_header\n") :]


def _join_header(lines: list[bytes], body: bytes) -> bytes:
    return b"\n".join(lines) + b"\n" + body


@st.composite
def _header_edit(draw, data: bytes) -> bytes:
    parts = _split_header(data)
    if parts is None:
        return data
    lines, body = parts
    op = draw(st.sampled_from(["count", "type", "remove", "duplicate", "rename", "swap", "format", "garbage",
                               "no_end", "crlf", "element"]))  # fmt: skip
    props = [i for i, line in enumerate(lines) if line.startswith(b"property ")]
    elements = [i for i, line in enumerate(lines) if line.startswith(b"element ")]
    if op == "count" and elements:
        i = draw(st.sampled_from(elements))
        words = lines[i].split()
        lines[i] = b" ".join(words[:2] + [draw(st.sampled_from(COUNTS)).encode()])
    elif op == "type" and props:
        i = draw(st.sampled_from(props))
        lines[i] = b"property " + draw(st.sampled_from(PLY_TYPES)).encode() + b" " + lines[i].split()[-1]
    elif op == "remove" and props:
        del lines[draw(st.sampled_from(props))]
    elif op == "duplicate" and props:
        i = draw(st.sampled_from(props))
        lines.insert(i, lines[i])
    elif op == "rename" and props:
        i = draw(st.sampled_from(props))
        lines[i] = b" ".join(lines[i].split()[:-1] + [draw(st.sampled_from(NAMES)).encode()])
    elif op == "swap" and len(props) > 1:
        i, j = draw(st.sampled_from(props)), draw(st.sampled_from(props))
        lines[i], lines[j] = lines[j], lines[i]
    elif op == "format":
        lines = [b"format " + draw(st.sampled_from(FORMATS)).encode() if ln.startswith(b"format") else ln
                 for ln in lines]  # fmt: skip
    elif op == "garbage":
        junk = draw(st.sampled_from([b"comment x", b"obj_info y", b"what is this", b"", b"element", b"property",
                                     b"property float", b"end_header", b"end_header extra", b"ply", b"\xe9\xff",
                                     b"element face 1000000000000000", b"property list uchar int vertex_indices",
                                     b"element vertex 3 4", b"format ascii 1.0"]))  # fmt: skip
        lines.insert(draw(st.integers(1, len(lines))), junk)
    elif op == "no_end":
        lines = lines[:-1]
    elif op == "crlf":
        return b"\r\n".join(lines) + b"\r\n" + body
    elif op == "element":
        count = draw(st.sampled_from(COUNTS)).encode()
        extra = [b"element face " + count, b"property " + draw(st.sampled_from(PLY_TYPES)).encode() + b" a"]
        at = draw(st.sampled_from(elements + [len(lines) - 1]))
        lines[at:at] = extra
    return _join_header(lines, body)


@st.composite
def _byte_edit(draw, data: bytes) -> bytes:
    op = draw(st.sampled_from(["truncate", "flip", "overwrite", "special", "insert", "delete"]))
    n = len(data)
    if op == "truncate":
        return data[: draw(st.integers(0, max(0, n - 1)))]
    if n == 0:
        return data
    at = draw(st.integers(0, n - 1))
    if op == "flip":
        b = bytearray(data)
        b[at] ^= 1 << draw(st.integers(0, 7))
        return bytes(b)
    if op == "overwrite":
        chunk = draw(st.binary(min_size=1, max_size=16))
        return data[:at] + chunk + data[at + len(chunk) :]
    if op == "special":
        chunk = draw(st.sampled_from(SPECIAL))
        return data[:at] + chunk + data[at + len(chunk) :]
    if op == "insert":
        return data[:at] + draw(st.binary(min_size=1, max_size=64)) + data[at:]
    return data[:at] + data[at + draw(st.integers(1, 64)) :]


@st.composite
def mutated(draw, seeds: dict[str, bytes]) -> tuple[str, bytes]:
    """(file name, bytes): a seed with one to four mutations, header edits about half of the time."""
    name = draw(st.sampled_from(sorted(seeds)))
    data = seeds[name]
    for _ in range(draw(st.integers(1, 4))):
        if draw(st.booleans()):
            data = draw(_header_edit(data))
        else:
            data = draw(_byte_edit(data))
    return name, data


# ====================================================================================== the property
class Hang(Exception):
    """Raised by the alarm when one example reads for longer than :data:`HANG_SECONDS`."""


def _vm_bytes() -> int | None:
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmSize:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


@contextlib.contextmanager
def guarded() -> Iterator[None]:
    """Fail an example that hangs (SIGALRM) or grows the address space by more than the headroom (RLIMIT_AS,
    Linux): a numpy allocation beyond it raises MemoryError, which the property does not allow."""
    vm = _vm_bytes() if resource is not None and sys.platform.startswith("linux") else None
    cap = None
    if vm is not None:
        soft, hard = resource.getrlimit(resource.RLIMIT_AS)
        cap = vm + ALLOCATION_HEADROOM
        for limit in (soft, hard):
            if limit != resource.RLIM_INFINITY:
                cap = min(cap, limit)

    def on_alarm(signum, frame):
        raise Hang(f"reading took more than {HANG_SECONDS} s")

    alarm = hasattr(signal, "SIGALRM")
    if alarm:
        previous = signal.signal(signal.SIGALRM, on_alarm)
        signal.alarm(HANG_SECONDS)
    if cap is not None:
        resource.setrlimit(resource.RLIMIT_AS, (cap, hard))
    try:
        yield
    finally:
        if cap is not None:
            resource.setrlimit(resource.RLIMIT_AS, (soft, hard))
        if alarm:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)


def _assert_one_line(error: Exception, path: Path) -> None:
    """One line, starting with the path, saying what is wrong (not a wrapped ``MemoryError: ...``)."""
    message = str(error)
    assert "\n" not in message, message
    assert message.startswith(f"{path}: "), message
    assert not re.search(r"[A-Za-z]+(Error|Exception)\b", message), message


def check_reads_or_refuses(path: Path, data: bytes) -> str:
    """The fuzz property for one file; returns "loaded" or "refused"."""
    path.write_bytes(data)
    try:
        with guarded():
            fmt = detect_format(path)
    except SceneFormatError as e:
        _assert_one_line(e, path)
    else:
        assert fmt in SUPPORTED_READ
    try:
        with guarded():
            g = load_scene(path)
    except (SceneFormatError, SceneValidationError) as e:
        _assert_one_line(e, path)
        outcome = "refused"
    else:
        for name, t in g.tensors():
            assert bool(torch.isfinite(t).all()), name
        assert g.sh_degree in VALID_SH_REST
        outcome = "loaded"
    assert path.read_bytes() == data  # reading never modifies the input
    return outcome


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def _fuzz(work: Path, case: tuple[str, bytes]) -> None:
    name, data = case
    event(check_reads_or_refuses(work / f"fuzz_{name}", data))


# ====================================================================================== tests
def test_seeds_are_valid_and_load(work):
    """The fuzzer starts from files that load (so mutations explore near-valid inputs)."""
    for kind in ("ply", "splat", "compressed"):
        for name, data in _seeds(kind, str(work)).items():
            assert check_reads_or_refuses(work / f"seed_{name}", data) == "loaded", name


@FUZZ
@given(data=st.data())
def test_ply_reader_never_fails_unexpectedly(work, data):
    seeds = _seeds("ply", str(work))
    _fuzz(work, data.draw(mutated(seeds)))


@settings(FUZZ, max_examples=150)
@given(data=st.data())
def test_splat_reader_never_fails_unexpectedly(work, data):
    seeds = _seeds("splat", str(work))
    _fuzz(work, data.draw(mutated(seeds)))


@FUZZ
@given(data=st.data())
def test_compressed_ply_reader_never_fails_unexpectedly(work, data):
    seeds = _seeds("compressed", str(work))
    _fuzz(work, data.draw(mutated(seeds)))


@settings(FUZZ, max_examples=250)
@given(data=st.data())
def test_real_file_samples_never_fail_unexpectedly(work, shared_data, data):
    seeds = _shared_seeds_cached(str(shared_data))
    _fuzz(work, data.draw(mutated(seeds)))


@functools.cache
def _shared_seeds_cached(folder: str) -> dict[str, bytes]:
    seeds = _shared_seeds(Path(folder))
    if not seeds:
        pytest.skip(f"no scene files in {folder}")
    return seeds


# ====================================================================================== what the fuzzing found
# Each case below is a minimal form of an input the fuzzer turned up, kept as a plain regression test.
PROPS = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
         "rot_0", "rot_1", "rot_2", "rot_3"]  # fmt: skip
ROW = np.array([[1, 2, 3, 0.1, 0.2, 0.3, 0.5, -3, -3, -3, 1, 0, 0, 0]], dtype="<f4")
ASCII_ROW = b"1 2 3 0.1 0.2 0.3 0.5 -3 -3 -3 1 0 0 0\n"


def _header(count, *, fmt: str = "binary_little_endian", props=PROPS, extra: bytes = b"", pre: bytes = b"") -> bytes:
    lines = [b"ply", f"format {fmt} 1.0".encode(), pre, f"element vertex {count}".encode()]
    lines += [f"property float {p}".encode() for p in props]
    return b"\n".join(line for line in lines if line) + b"\n" + extra + b"end_header\n"


HUGE = 10**15
REFUSED = {
    # name: (bytes, phrase). Headers that declare far more rows than the file holds: numpy used to be asked for
    # petabytes (ASCII, list elements) before plyfile found the end of the file.
    "binary count 1e15": (_header(HUGE) + ROW.tobytes(), "file ends after 1 of 1000000000000000 vertices"),
    "ascii count 1e15": (_header(HUGE, fmt="ascii") + ASCII_ROW * 3, "file ends after 3 of 1000000000000000 vertices"),
    "ascii count 2^32+1": (_header(2**32 + 1, fmt="ascii") + ASCII_ROW, "file ends after 1 of 4294967297 vertices"),
    "ascii blank lines": (_header(200, fmt="ascii") + b"\n" * 300, "need at least 5599 bytes of ASCII data"),
    "binary count 2^63": (_header(2**63) + ROW.tobytes(), "file ends after 1 of 9223372036854775808 vertices"),
    "face element 1e15": (
        _header(1, extra=f"element face {HUGE}\nproperty list uchar int vertex_indices\n".encode()) + ROW.tobytes(),
        "file ends before its 1000000000000000 'face' rows: 0 bytes left, at least 1000000000000000 needed",
    ),
    "ascii face element 1e15": (
        _header(1, fmt="ascii", extra=f"element face {HUGE}\nproperty list uchar int vertex_indices\n".encode())
        + ASCII_ROW + b"3 0 0 0\n",
        "file ends after 1 of 1000000000000000 'face' rows",
    ),
    # A list length prefix of 0xFFFFFFF0: plyfile asked Python to read (and allocate) 16 GiB.
    "list length 2^32-16": (
        _header(1, extra=b"element face 1\nproperty list uint int vertex_indices\n") + ROW.tobytes()
        + struct.pack("<I", 0xFFFFFFF0) + bytes(64),
        "file ends after 0 of 1 'face' rows",
    ),
    # Duplicate names: a numpy ValueError ("two properties with same name") came through as "cannot parse".
    "duplicate property": (_header(1, props=[*PROPS, "x"]) + ROW.tobytes() + bytes(4),
                           "PLY element 'vertex' declares property 'x' twice"),
    "duplicate element": (_header(1, extra=b"element vertex 0\nproperty float x\n") + ROW.tobytes(),
                          "PLY header declares element 'vertex' twice"),
    "element without properties": (_header(1, extra=b"element face 1000\n") + ROW.tobytes(),
                                   "PLY element 'face' has 1000 rows but no properties"),
    # Non-ASCII header bytes were decoded as U+FFFD and reported as odd element names.
    "non-ASCII element name": (_header(1).replace(b"element vertex", b"element vert\xe9x") + ROW.tobytes(),
                               "PLY header contains non-ASCII bytes"),
    # ...and non-ASCII bytes in an ASCII body were blamed on the header.
    "non-ASCII ascii data": (_header(1, fmt="ascii") + b"1 2 3 \xff\xfe 0 0 0.5 -3 -3 -3 1 0 0 0\n",
                             "ASCII PLY data contains non-ASCII bytes"),
    # A lone \n inside a CRLF header: plyfile kept it in the comment, then raised "embedded newline in comment".
    "mixed line endings": (_header(1, pre=b"comment fuzz se\nd").replace(b"\n", b"\r\n").replace(b"se\r\nd", b"se\nd")
                           + ROW.tobytes(), "PLY header line 3 has a stray line break (mixed line endings)"),
    # numpy's range errors of ASCII integers (uchar 300) came through plyfile as a raw OverflowError.
    "ascii uchar 300": (
        _header(1, fmt="ascii", extra=b"property uchar label\n") + ASCII_ROW.replace(b"\n", b" 300\n"),
        "malformed ASCII PLY data: Python integer 300 out of bounds for uint8",
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", list(REFUSED), ids=list(REFUSED))
def test_inputs_the_fuzzer_found_are_refused_with_one_line(tmp_path, case):
    data, phrase = REFUSED[case]
    path = tmp_path / "found.ply"
    path.write_bytes(data)
    with pytest.raises(SceneFormatError) as info, guarded():
        load_scene(path)
    _assert_one_line(info.value, path)
    assert phrase in str(info.value)


def test_end_header_inside_a_comment_does_not_end_the_header(tmp_path):
    """The header used to be cut at the first b"end_header" anywhere, so a comment mentioning it hid the
    elements declared after it (this valid file was "no 'vertex' element")."""
    data = _header(1, pre=b"comment exported before end_header was written") + ROW.tobytes()
    path = tmp_path / "comment.ply"
    path.write_bytes(data)
    g = load_scene(path)
    assert len(g) == 1 and g.means.tolist() == [[1.0, 2.0, 3.0]]


def test_signalling_nan_in_a_splat_is_a_validation_error_not_a_warning(tmp_path):
    """A float32 signalling NaN (0x7fa00000) made numpy warn "invalid value encountered in cast"."""
    record = bytearray(32)
    record[0:12] = struct.pack("<3f", 0, 0, 0)
    record[12:24] = b"\x00\x00\xa0\x7f" + struct.pack("<2f", 1, 1)
    record[28:32] = bytes([255, 128, 128, 128])
    path = tmp_path / "snan.splat"
    path.write_bytes(bytes(record))
    with pytest.raises(SceneValidationError, match="log_scales has non-finite values"):
        load_scene(path)
