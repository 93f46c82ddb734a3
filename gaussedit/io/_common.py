"""Helpers shared by the format modules: error messages, PLY parsing through ``plyfile`` (after checking the
header and the declared sizes against the file size), the finiteness check every writer runs first
(:func:`check_writable`), quantisation helpers and the numpy -> :class:`~gaussedit.scene.Gaussians` conversion.

Every failure a user can cause is raised as :class:`~gaussedit.errors.SceneFormatError` whose one-line message
starts with the file name, e.g. ``"scene.ply: file ends after 1200 of 4721 vertices (truncated?)"``.
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import plyfile
import torch

from gaussedit.errors import SceneFormatError, SceneValidationError
from gaussedit.scene.gaussians import VALID_SH_REST, Gaussians

PathLike = str | os.PathLike[str]

ALPHA_CLAMP = 0.25 / 255.0
"""8-bit opacities (``.splat`` alpha, compressed-PLY alpha) are read as ``clip(a / 255, ALPHA_CLAMP,
1 - ALPHA_CLAMP)`` before the logit: a quarter of a step inside the ends, so bytes 0 and 255 give finite logits
(about ∓6.93) that still write back to the same byte under round-to-nearest."""

_PLY_MAGIC = b"ply"
_HEADER_LIMIT = 1 << 20  # the longest header we look for 'end_header' in (real ones are < 4 KiB)


# ---------------------------------------------------------------------------------------------- errors
def one_line(text: object) -> str:
    """``str(text)`` with line breaks and runs of whitespace collapsed to single spaces."""
    return " ".join(str(text).split())


def format_error(path: PathLike, problem: str) -> SceneFormatError:
    """A :class:`SceneFormatError` whose message is ``"<path>: <problem>"`` on one line."""
    return SceneFormatError(one_line(f"{os.fspath(path)}: {problem}"))


def check_input_file(path: PathLike, expected: str) -> int:
    """Check that ``path`` is an existing, non-empty regular file; return its size in bytes.

    Args:
        path: the file to read.
        expected: what the file should be, for the message (e.g. "an INRIA .ply scene").

    Raises:
        SceneFormatError: missing, a folder, unreadable or empty.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        raise format_error(path, f"no such file; expected {expected}") from None
    except OSError as e:
        raise format_error(path, f"cannot read the file ({e.strerror})") from None
    if p.is_dir():
        raise format_error(path, f"is a folder; expected {expected}")
    if st.st_size == 0:
        raise format_error(path, f"file is empty (0 bytes); expected {expected}")
    return int(st.st_size)


# ---------------------------------------------------------------------------------------------- PLY
PLY_FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")

_PLY_TYPE_SIZES = {
    "char": 1, "int8": 1, "uchar": 1, "uint8": 1, "short": 2, "int16": 2, "ushort": 2, "uint16": 2,
    "int": 4, "int32": 4, "uint": 4, "uint32": 4, "float": 4, "float32": 4, "double": 8, "float64": 8,
}  # fmt: skip
"""Bytes per value of each PLY type name (and plyfile's numpy-style aliases)."""

_COUNT_CHUNK = 1 << 24  # bytes read at a time when counting the lines of an ASCII body


@dataclass(frozen=True)
class PlyHeaderElement:
    """One ``element NAME COUNT`` of a PLY header and the sizes of its properties.

    Attributes:
        name, count: from the ``element`` line (count checked to be a non-negative integer).
        properties: (name, bytes, is_list) per ``property`` line in order; ``bytes`` is the binary size of a
            scalar, or of the length prefix of a list (a list's smallest row), None for an unknown type.
    """

    name: str
    count: int
    properties: tuple[tuple[str, int | None, bool], ...]

    @property
    def min_row_bytes(self) -> int | None:
        """The fewest bytes one binary row takes (exact without list properties); None for unknown types."""
        sizes = [size for _, size, _ in self.properties]
        return None if any(s is None for s in sizes) else sum(sizes)  # type: ignore[misc]

    @property
    def has_lists(self) -> bool:
        return any(is_list for _, _, is_list in self.properties)


@dataclass(frozen=True)
class PlyHeader:
    """A PLY header read without parsing the body (see :func:`read_header`).

    Attributes:
        lines: the stripped, non-empty header lines, ``"ply"`` ... ``"end_header"``.
        format: ``"ascii"``, ``"binary_little_endian"``, ``"binary_big_endian"``, or None when the format line is
            missing or malformed (plyfile then refuses the header).
        elements: the declared elements in order.
        body_offset: where the data start (just after the ``end_header`` line).
        file_size: the file's size in bytes.
    """

    lines: list[str]
    format: str | None
    elements: tuple[PlyHeaderElement, ...]
    body_offset: int
    file_size: int


def read_header(path: PathLike) -> PlyHeader:
    """Read and check the header of a PLY file, without parsing the body (reads at most 1 MiB).

    Lines end as the first one does (``\n``, ``\r\n`` or ``\r``), which is how plyfile splits them. Checks that
    the file starts with ``ply``, has a line that is exactly ``end_header``, is ASCII up to it with no stray line
    break inside a line, that every element count is a non-negative integer, that no element or property name is
    declared twice and that every element with rows has properties.

    Raises:
        SceneFormatError: missing/empty file, not a PLY file, no ``end_header`` line, non-ASCII header, bad
            counts, duplicate names, or an element with rows but no properties.
    """
    size = check_input_file(path, "a PLY file")
    with open(path, "rb") as f:
        head = f.read(_HEADER_LIMIT)
    if not head.startswith(_PLY_MAGIC):
        raise format_error(path, "not a PLY file (it does not start with 'ply')")
    nl = next((e for e in (b"\r\n", b"\r", b"\n") if head.startswith(e, len(_PLY_MAGIC))), None)
    if nl is None:
        raise format_error(path, "bad PLY header (header line 1): unexpected characters after 'ply'")
    end = head.find(nl + b"end_header" + nl)  # a line that is exactly end_header, as plyfile reads lines
    if end < 0:
        raise format_error(path, "PLY header has no 'end_header' line (truncated or not a PLY file?)")
    try:
        text = head[:end].decode("ascii")
    except UnicodeDecodeError:
        raise format_error(path, "PLY header contains non-ASCII bytes (corrupt or not a PLY file?)") from None
    lines = []
    for number, raw in enumerate(text.split(nl.decode("ascii")), start=1):
        line = raw.strip()
        if "\n" in line or "\r" in line:  # plyfile would keep it inside the line (a comment "cannot" hold it)
            raise format_error(path, f"PLY header line {number} has a stray line break (mixed line endings)")
        if line:
            lines.append(line)
    lines.append("end_header")
    body = end + 2 * len(nl) + len(b"end_header")
    return PlyHeader(lines, _header_format(lines), _header_elements(path, lines), body, size)


def read_header_lines(path: PathLike) -> list[str]:
    """The header lines of a PLY file (``"ply"`` ... ``"end_header"``); see :func:`read_header`.

    Cheap (reads at most 1 MiB); used to tell INRIA from compressed PLY files.

    Raises:
        SceneFormatError: as :func:`read_header`.
    """
    return read_header(path).lines


def _header_format(lines: list[str]) -> str | None:
    for line in lines:
        words = line.split()
        if words[0] == "format":
            return words[1] if len(words) == 3 and words[1] in PLY_FORMATS else None
    return None


def _header_elements(path: PathLike, lines: list[str]) -> tuple[PlyHeaderElement, ...]:
    """The ``element`` / ``property`` lines as :class:`PlyHeaderElement`; malformed lines are skipped (plyfile
    reports them with their line number)."""
    declared: list[tuple[str, int, list[tuple[str, int | None, bool]]]] = []
    for line in lines:
        words = line.split()
        if words[0] == "element" and len(words) == 3:
            name = words[1]
            if any(name == d[0] for d in declared):
                raise format_error(path, f"PLY header declares element '{name}' twice")
            declared.append((name, _element_count(path, name, words[2]), []))
        elif words[0] == "property" and declared:
            props = declared[-1][2]
            if words[1:2] == ["list"] and len(words) == 5:
                prop = (words[4], _PLY_TYPE_SIZES.get(words[2]), True)
            elif len(words) == 3:
                prop = (words[2], _PLY_TYPE_SIZES.get(words[1]), False)
            else:
                continue
            if any(prop[0] == p[0] for p in props):
                raise format_error(path, f"PLY element '{declared[-1][0]}' declares property '{prop[0]}' twice")
            props.append(prop)
    elements = tuple(PlyHeaderElement(name, count, tuple(props)) for name, count, props in declared)
    for e in elements:
        if e.count and not e.properties:
            raise format_error(path, f"PLY element '{e.name}' has {e.count} rows but no properties")
    return elements


def _element_count(path: PathLike, name: str, text: str) -> int:
    """The count of an ``element`` line, checked to be a non-negative integer (as plyfile parses it)."""
    try:
        count = int(text)
    except ValueError:
        shown = text if len(text) <= 24 else f"{text[:20]}..."
        raise format_error(path, f"element '{name}' has count {shown!r}; expected an integer") from None
    if count < 0:
        raise format_error(path, f"element '{name}' has count {count}; expected a non-negative integer")
    return count


def header_properties(lines: list[str]) -> dict[str, list[str]]:
    """Element name -> property names (list properties as ``"list:<name>"``) from :func:`read_header_lines`."""
    out: dict[str, list[str]] = {}
    current: list[str] | None = None
    for line in lines:
        words = line.split()
        if words[0] == "element" and len(words) >= 2:
            current = out.setdefault(words[1], [])
        elif words[0] == "property" and current is not None and len(words) >= 3:
            current.append(f"list:{words[-1]}" if words[1] == "list" else words[-1])
    return out


def check_body_size(path: PathLike, header: PlyHeader) -> None:
    """Refuse, from the header and the file size alone, element counts that the body cannot hold.

    This runs before plyfile allocates anything, so a header claiming 10^15 rows is one error rather than a
    petabyte allocation. Binary rows take at least the sizes of their scalars and list-length prefixes (exactly
    that without lists); ASCII rows are one line each, with at least one token and one separator per property.
    So the arrays plyfile allocates for scalar properties are at most a few times the file size (list
    properties cost plyfile a Python object per row on top).

    Raises:
        SceneFormatError: ``"file ends after K of N vertices (truncated?)"`` or a byte-count variant of it.
    """
    body = header.file_size - header.body_offset
    if header.format is None:
        return  # plyfile refuses the format line before reading any data
    if header.format == "ascii":
        _check_ascii_body(path, header, body)
        return
    used, exact = 0, True
    for e in header.elements:
        row = e.min_row_bytes
        if row is None:
            return  # an unknown type: plyfile refuses the header before reading any data
        need, left = e.count * row, body - used
        if need > left:
            rows = _plural(e.name)
            if exact and not e.has_lists:
                raise format_error(path, f"file ends after {left // row} of {e.count} {rows} (truncated?)")
            raise format_error(
                path, f"file ends before its {e.count} {rows}: {left} bytes left, at least {need} needed (truncated?)"
            )
        used += need
        exact = exact and not e.has_lists


def _check_ascii_body(path: PathLike, header: PlyHeader, body: int) -> None:
    """ASCII bodies: one line per row (universal newlines, as plyfile reads them), >= 2 bytes per token."""
    available = _count_lines(path, header.body_offset)
    before = 0
    for e in header.elements:
        if before + e.count > available:
            raise format_error(
                path, f"file ends after {available - before} of {e.count} {_plural(e.name)} (truncated?)"
            )
        before += e.count
    need = sum(e.count * 2 * len(e.properties) for e in header.elements) - 1
    if need > body:
        counts = ", ".join(f"{e.count} {_plural(e.name)}" for e in header.elements if e.count)
        raise format_error(
            path, f"the header declares {counts}, which need at least {need} bytes of ASCII data, but the file has "
            f"{body} (truncated, or wrong counts?)",
        )  # fmt: skip


def _count_lines(path: PathLike, offset: int) -> int:
    """Lines from ``offset`` to the end of the file, ending in ``\\n``, ``\\r\\n`` or ``\\r`` (a last line without
    an ending counts too), read in chunks."""
    lines, last = 0, b""
    with open(path, "rb") as f:
        f.seek(offset)
        while chunk := f.read(_COUNT_CHUNK):
            lines += chunk.count(b"\n") + chunk.count(b"\r") - chunk.count(b"\r\n")
            if last == b"\r" and chunk[:1] == b"\n":
                lines -= 1  # a \r\n split between two chunks
            last = chunk[-1:]
    return lines + (1 if last not in (b"", b"\n", b"\r") else 0)


def read_plydata(path: PathLike) -> plyfile.PlyData:
    """Parse a PLY file (ASCII, binary little- or big-endian) with ``plyfile``.

    The header is checked first (:func:`read_header`, :func:`check_body_size`): element counts the file cannot
    hold are refused before plyfile allocates anything, with the number of complete rows where that is known.
    Binary elements are then memory-mapped by ``plyfile``. Every parse failure becomes one
    :class:`SceneFormatError`.

    Returns:
        The parsed :class:`plyfile.PlyData`; element data are (copy-on-write) memory maps of the file, so copy
        what you keep.

    Raises:
        SceneFormatError: not a PLY file, bad header, truncated or malformed data.
    """
    header = read_header(path)
    check_body_size(path, header)
    with _BoundedReader(path, header.file_size) as f:
        try:
            return plyfile.PlyData.read(f, mmap="c")
        except plyfile.PlyHeaderParseError as e:
            where = f" (header line {e.line})" if e.line else ""
            raise format_error(path, f"bad PLY header{where}: {_short_header_message(e.message)}") from None
        except plyfile.PlyElementParseError as e:
            raise _element_error(path, e) from None
        except UnicodeDecodeError:  # the header was checked to be ASCII: this is the body of an 'ascii' file
            raise format_error(path, "ASCII PLY data contains non-ASCII bytes (corrupt, or binary data?)") from None
        except OverflowError as e:  # plyfile's ASCII parser lets numpy's range errors through (e.g. uchar 300)
            raise format_error(path, f"malformed ASCII PLY data: {one_line(e)}") from None
        except OSError as e:
            raise format_error(path, f"cannot read the file ({e.strerror or e})") from None


class _BoundedReader(io.BufferedReader):
    """A binary file whose ``read(n)`` never asks for more than the bytes left in it.

    plyfile reads a binary list property with ``read(length * itemsize)``; Python allocates the whole request
    before finding the end of the file, so a corrupt length prefix (``0xFFFFFFF0``) would allocate 16 GiB.
    Clamped, the short read is plyfile's "early end-of-file" error. Memory-mapping is unaffected.
    """

    def __init__(self, path: PathLike, size: int) -> None:
        super().__init__(io.FileIO(os.fspath(path), "rb"))
        self._size = size

    def read(self, size: int | None = -1) -> bytes:
        if size is not None and size > 0:
            size = min(size, max(0, self._size - self.tell()))
        return super().read(size)


def _short_header_message(message: str) -> str:
    """plyfile's header message, with its list of every type name shortened."""
    if message.startswith("field type") and " not in " in message:
        kinds = "char, uchar, short, ushort, int, uint, float, double"
        return f"{message.split(' not in ')[0]} is not a PLY type (use {kinds})"
    return message


def _element_error(path: PathLike, e: plyfile.PlyElementParseError) -> SceneFormatError:
    """Turn a plyfile element error into a sentence about rows."""
    name = e.element.name if e.element is not None else "?"
    rows = _plural(name)
    count = e.element.count if e.element is not None else "?"
    if e.message == "early end-of-file":
        return format_error(path, f"file ends after {e.row} of {count} {rows} (truncated?)")
    prop = f", property '{e.prop.name}'" if e.prop is not None else ""
    return format_error(path, f"malformed {rows}: row {e.row}{prop}: {e.message}")


def _plural(element: str) -> str:
    return {"vertex": "vertices"}.get(element, f"'{element}' rows")


def element_columns(element: plyfile.PlyElement) -> list[tuple[str, np.dtype]]:
    """(name, dtype) of an element's properties in file order; raises on list properties."""
    out = []
    for prop in element.properties:
        if isinstance(prop, plyfile.PlyListProperty):
            raise TypeError(prop.name)
        out.append((prop.name, np.dtype(prop.val_dtype)))
    return out


def column(element: plyfile.PlyElement, name: str) -> np.ndarray:
    """A copy of one property as a native-byte-order (N,) array of its file dtype."""
    data = element.data[name]
    return np.array(data, dtype=data.dtype.newbyteorder("="), copy=True)


# ---------------------------------------------------------------------------------------------- SH layout
def sh_degree_for_f_rest(path: PathLike, count: int) -> int:
    """SH degree whose INRIA ``f_rest_*`` property count is ``count`` (0, 9, 24, 45 -> 0..3)."""
    for degree, k in VALID_SH_REST.items():
        if 3 * k == count:
            return degree
    raise format_error(path, f"{count} f_rest_* properties; expected 0, 9, 24 or 45 (SH degree 0-3)")


def f_rest_to_sh_rest(f_rest: np.ndarray) -> np.ndarray:
    """INRIA channel-major ``f_rest`` to the scene's ``sh_rest`` layout.

    Shape:
        f_rest: (N, 3K), columns ``f_rest_0 .. f_rest_{3K-1}``: K coefficients of R, then of G, then of B.
        output: (N, K, 3), coefficient-major, channel last (a pure permutation, so bits are preserved).
    """
    n, c = f_rest.shape
    return f_rest.reshape(n, 3, c // 3).transpose(0, 2, 1)


def sh_rest_to_f_rest(sh_rest: np.ndarray) -> np.ndarray:
    """Inverse of :func:`f_rest_to_sh_rest`. Shape: (N, K, 3) -> (N, 3K)."""
    n, k, _ = sh_rest.shape
    return sh_rest.transpose(0, 2, 1).reshape(n, 3 * k)


# ---------------------------------------------------------------------------------------------- quantisation
def alpha_to_logit(alpha: np.ndarray) -> np.ndarray:
    """Opacity logits of 8-bit-quantised opacities.

    Args:
        alpha: (N,) float64 opacities ``byte / 255`` in [0, 1].

    Returns:
        (N,) float64 ``logit(clip(alpha, ALPHA_CLAMP, 1 - ALPHA_CLAMP))`` (see :data:`ALPHA_CLAMP`).
    """
    a = np.clip(alpha, ALPHA_CLAMP, 1.0 - ALPHA_CLAMP)
    return np.log(a) - np.log1p(-a)


def sigmoid(x: np.ndarray) -> np.ndarray:
    """Numerically stable logistic function of a float64 array."""
    out = np.empty_like(x)
    pos = x >= 0
    out[pos] = 1.0 / (1.0 + np.exp(-x[pos]))
    ex = np.exp(x[~pos])
    out[~pos] = ex / (1.0 + ex)
    return out


# ---------------------------------------------------------------------------------------------- writing
def check_writable(gaussians: Gaussians, path: PathLike, what: str) -> None:
    """Refuse, before any file is created, a scene that no writer may store: inconsistent, or not finite.

    Shapes, dtypes and NaN/inf in the six tensor fields are checked by :meth:`Gaussians.validate`; NaN/inf in
    floating extras (``(N,)`` host arrays) here. Writers call this first, and :func:`gaussedit.io.save_scene`
    before it picks one, so no scene file with a NaN or an infinity is ever written.

    Args:
        gaussians: the scene.
        path: the destination, for the message.
        what: the format, for the message (e.g. ``".ply"``).

    Raises:
        SceneValidationError: ``"<path>: cannot write <what>: sh_dc has non-finite values (NaN or inf) in 1 of
            8 Gaussians (first at row 2); fix or drop those rows"``.
    """
    try:
        gaussians.validate(check_finite=True)
    except SceneValidationError as e:
        raise SceneValidationError(one_line(f"{os.fspath(path)}: cannot write {what}: {e}")) from None
    for name, values in gaussians.extras.items():
        require_finite(path, what, f"extra property '{name}'", values)


def require_finite(
    path: PathLike, what: str, name: str, values: np.ndarray, problem: str = "non-finite values (NaN or inf)"
) -> None:
    """Raise when any row of ``values`` (shape (N, ...); integer and bool arrays always pass) is NaN or inf.

    Writers also call it on the arrays they are about to store, after converting them (a float64 scene can
    overflow float32), with ``problem`` saying why they are not finite.

    Raises:
        SceneValidationError: ``"<path>: cannot write <what>: <name> has <problem> in C of N Gaussians (first
            at row R); fix or drop those rows"``.
    """
    a = np.asarray(values)
    if a.dtype.kind not in "fc" or a.size == 0:
        return
    bad = ~np.isfinite(a.reshape(a.shape[0], -1)).all(axis=1)
    count = int(bad.sum())
    if count:
        first = int(np.flatnonzero(bad)[0])
        raise SceneValidationError(
            one_line(
                f"{os.fspath(path)}: cannot write {what}: {name} has {problem} in {count} of {a.shape[0]} Gaussians "
                f"(first at row {first}); fix or drop those rows"
            )
        )


# ---------------------------------------------------------------------------------------------- conversion
def make_gaussians(
    arrays: Mapping[str, np.ndarray],
    *,
    extras: dict[str, np.ndarray] | None = None,
    device: torch.device | str = "cpu",
    dtype: torch.dtype = torch.float32,
) -> Gaussians:
    """Build :class:`Gaussians` from numpy arrays, without changing any bits when no conversion is needed.

    Args:
        arrays: ``means`` (N, 3), ``log_scales`` (N, 3), ``quats`` (N, 4) wxyz, ``opacity_logits`` (N,),
            ``sh_dc`` (N, 3), ``sh_rest`` (N, K, 3); any floating dtype (converted to ``dtype``).
        extras: per-Gaussian (N,) host arrays, kept as they are.
        device, dtype: where the tensors live and their floating dtype.
    """
    tensors = {}
    for name, a in arrays.items():
        if a.dtype.kind != "f":  # integer PLY properties: exact in float64, then converted like floats
            a = a.astype(np.float64)
        t = torch.from_numpy(np.ascontiguousarray(a))
        tensors[name] = t.to(device=device, dtype=dtype).contiguous()
    return Gaussians(**tensors, extras=dict(extras or {}))


def host_arrays(g: Gaussians) -> dict[str, np.ndarray]:
    """The six tensor fields of ``g`` as float32 numpy arrays on the host (same shapes as the fields)."""
    out = {}
    for name, t in g.tensors():
        out[name] = t.detach().to(device="cpu", dtype=torch.float32).contiguous().numpy()
    return out
