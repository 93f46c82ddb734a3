"""INRIA 3DGS ``.ply`` scenes (the layout written by the reference trainer, gsplat and SuperSplat).

One ``vertex`` element with float properties, looked up **by name** (any order is read):

=========================  ====================================================================
property                   scene field
=========================  ====================================================================
``x y z``                  ``means`` (N, 3)
``nx ny nz``               optional normals, kept in ``extras`` (see below)
``f_dc_0..2``              ``sh_dc`` (N, 3)
``f_rest_0..3K-1``         ``sh_rest`` (N, K, 3); channel-major: R coefficients 1..K, then G, then B
``opacity``                ``opacity_logits`` (N,) (pre-sigmoid)
``scale_0..2``             ``log_scales`` (N, 3) (natural log)
``rot_0..3``               ``quats`` (N, 4), wxyz (``rot_0`` = w), not necessarily normalised
anything else              ``extras[name]``: (N,) numpy array of the file's dtype, in file order
=========================  ====================================================================

The SH degree follows from the number of ``f_rest_*`` properties (0, 9, 24, 45 -> degree 0..3); any other
count is an error. Normals: a normal component that is all ``+0.0`` float32 (what the INRIA trainer always
writes) is dropped on read, any other normal component is kept in ``extras``; on write, ``nx ny nz`` are always
written at their standard position, as zeros where absent. This makes ``read(write(g))`` bit-identical to ``g``
and ``write(read(f))`` byte-identical to ``f`` for every file this module wrote.

Writing produces binary little-endian float32 in the standard order
``x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0..2 rot_0..3``, followed by the extras in their order and
dtype (bool -> uchar, 64-bit ints -> 32-bit when the values fit, float16 -> float).
"""

from __future__ import annotations

import logging
import re

import numpy as np
import plyfile
import torch

from gaussedit.io import compressed_ply
from gaussedit.io._common import (
    PathLike,
    check_writable,
    column,
    element_columns,
    f_rest_to_sh_rest,
    format_error,
    header_properties,
    host_arrays,
    make_gaussians,
    one_line,
    read_header_lines,
    read_plydata,
    require_finite,
    sh_degree_for_f_rest,
    sh_rest_to_f_rest,
)
from gaussedit.io.atomic import atomic_write
from gaussedit.scene.gaussians import Gaussians

logger = logging.getLogger(__name__)

POSITION = ("x", "y", "z")
NORMALS = ("nx", "ny", "nz")
DC = ("f_dc_0", "f_dc_1", "f_dc_2")
OPACITY = "opacity"
SCALES = ("scale_0", "scale_1", "scale_2")
ROTATION = ("rot_0", "rot_1", "rot_2", "rot_3")
REQUIRED = (*POSITION, *DC, OPACITY, *SCALES, *ROTATION)
"""Properties every INRIA scene must have (looked up by name)."""

_F_REST = re.compile(r"f_rest_(\d+)\Z")

_PLY_DTYPES = {np.dtype(t) for t in ("i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8")}
"""numpy dtypes PLY can store."""


# ====================================================================================== reading
def read_ply(path: PathLike, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Gaussians:
    """Read an INRIA ``.ply`` scene (ASCII or binary); a SuperSplat compressed PLY is detected and decoded too.

    Args:
        path: the ``.ply`` file.
        device, dtype: where the returned tensors live and their floating dtype (any property dtype in the file
            is converted; float32 -> float32 is bit-exact).

    Returns:
        The scene, not validated (NaNs are kept; see :func:`gaussedit.io.load_scene`).

    Raises:
        SceneFormatError: malformed/truncated file, missing properties, bad ``f_rest_*`` count.
    """
    _precheck_header(path)
    ply = read_plydata(path)
    names = [e.name for e in ply.elements]
    if "chunk" in names:
        return compressed_ply.decode_plydata(ply, path, device=device, dtype=dtype)
    if "vertex" not in names:
        raise format_error(path, f"no 'vertex' element (elements: {', '.join(names) or 'none'})")
    ignored = [n for n in names if n != "vertex"]
    if ignored:
        logger.warning("%s: ignoring PLY elements %s (only 'vertex' is a scene)", path, ", ".join(ignored))
    arrays, extras = _decode_vertex(ply["vertex"], path)
    g = make_gaussians(arrays, extras=extras, device=device, dtype=dtype)
    logger.debug("read %d Gaussians (SH degree %d) from %s", len(g), g.sh_degree, path)
    return g


def _precheck_header(path: PathLike) -> None:
    """Fail fast, from the header alone, on PLY files that are not splat scenes (e.g. meshes), before
    plyfile reads their bodies (row by row for list properties)."""
    elements = header_properties(read_header_lines(path))
    if "chunk" in elements:
        return
    if "vertex" not in elements:
        raise format_error(path, f"no 'vertex' element (elements: {', '.join(elements) or 'none'})")
    props = elements["vertex"]
    lists = [p[5:] for p in props if p.startswith("list:")]
    if lists:
        raise format_error(path, f"vertex property '{lists[0]}' is a list; a splat scene has only scalar properties")
    _check_required(path, props)


def _check_required(path: PathLike, names: list[str]) -> None:
    missing = [n for n in REQUIRED if n not in names]
    if missing:
        listed = ", ".join(f"'{m}'" for m in missing)
        raise format_error(path, f"missing propert{'y' if len(missing) == 1 else 'ies'} {listed}")


def _decode_vertex(vertex: plyfile.PlyElement, path: PathLike) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Split a vertex element into the scene arrays (file dtype) and the extras (file order)."""
    try:
        cols = element_columns(vertex)
    except TypeError as e:
        raise format_error(
            path, f"vertex property '{e}' is a list; a splat scene has only scalar properties"
        ) from None
    names = [n for n, _ in cols]
    _check_required(path, names)

    f_rest = _f_rest_names(names, path)
    n = vertex.count

    def stack(keys: tuple[str, ...] | list[str]) -> np.ndarray:
        if not keys:
            return np.zeros((n, 0), dtype=np.float32)
        return np.stack([column(vertex, k) for k in keys], axis=1)

    arrays = {
        "means": stack(POSITION),
        "log_scales": stack(SCALES),
        "quats": stack(ROTATION),
        "opacity_logits": column(vertex, OPACITY),
        "sh_dc": stack(DC),
        "sh_rest": f_rest_to_sh_rest(stack(f_rest)),
    }
    known = set(REQUIRED) | set(f_rest)
    extras = {}
    for name in names:
        if name in known:
            continue
        values = column(vertex, name)
        if name in NORMALS and values.dtype == np.float32 and not values.view(np.uint32).any():
            continue  # all +0.0: the INRIA placeholder; written back as zeros
        extras[name] = values
    return arrays, extras


def _f_rest_names(names: list[str], path: PathLike) -> list[str]:
    """The ``f_rest_*`` names ordered by index; checks the count and that indices are 0..count-1."""
    indexed = sorted((int(m.group(1)), name) for name in names if (m := _F_REST.match(name)))
    count = len(indexed)
    sh_degree_for_f_rest(path, count)
    for expected, (index, _) in enumerate(indexed):
        if index != expected:
            raise format_error(
                path, f"f_rest_* properties are not numbered 0..{count - 1} (missing f_rest_{expected})"
            )
    return [name for _, name in indexed]


# ====================================================================================== writing
def write_ply(gaussians: Gaussians, path: PathLike) -> None:
    """Write an INRIA ``.ply`` (binary little-endian), atomically.

    Layout: ``x y z nx ny nz f_dc_0..2 f_rest_0..3K-1 opacity scale_0..2 rot_0..3`` as float32 (normals from
    ``extras`` when present, in their dtype, else zeros), then the remaining extras in order and dtype.

    Args:
        gaussians: the scene (any device; non-float32 fields are converted to float32). It must be finite,
            extras included: no file is created otherwise.
        path: destination; replaced only when writing succeeded.

    Raises:
        SceneValidationError: inconsistent shapes, NaN/inf in a field or a floating extra, or float64 values
            beyond the float32 range (message: path, field, number of rows, first row).
        SceneFormatError: an extra that PLY cannot hold (name with spaces, clash with a standard property,
            unsupported dtype or values out of 32-bit range).
    """
    check_writable(gaussians, path, ".ply")
    records = vertex_records(gaussians, path)
    if gaussians.dtype.itemsize > 4:  # float64 values beyond 3.4e38 became inf in the float32 records
        _check_float32_range(records, path)
    element = plyfile.PlyElement.describe(records, "vertex")
    with atomic_write(path) as f:
        plyfile.PlyData([element], text=False, byte_order="<").write(f)
    logger.debug("wrote %d Gaussians (SH degree %d) to %s", len(gaussians), gaussians.sh_degree, path)


def vertex_records(gaussians: Gaussians, path: PathLike = "<scene>") -> np.ndarray:
    """The (N,) structured little-endian array :func:`write_ply` writes as the ``vertex`` element.

    Raises:
        SceneFormatError: see :func:`write_ply`.
    """
    a = host_arrays(gaussians)
    n = len(gaussians)
    k = a["sh_rest"].shape[1]
    f_rest_names = [f"f_rest_{i}" for i in range(3 * k)]
    columns: list[tuple[str, np.ndarray]] = []
    columns += [(name, a["means"][:, i]) for i, name in enumerate(POSITION)]
    columns += [(name, _normal(gaussians, name, n, path)) for name in NORMALS]
    columns += [(name, a["sh_dc"][:, i]) for i, name in enumerate(DC)]
    f_rest = sh_rest_to_f_rest(a["sh_rest"])
    columns += [(name, f_rest[:, i]) for i, name in enumerate(f_rest_names)]
    columns += [(OPACITY, a["opacity_logits"])]
    columns += [(name, a["log_scales"][:, i]) for i, name in enumerate(SCALES)]
    columns += [(name, a["quats"][:, i]) for i, name in enumerate(ROTATION)]
    taken = {name for name, _ in columns}
    for name, values in gaussians.extras.items():
        if name in NORMALS:
            continue
        _check_extra_name(name, taken, path)
        columns.append((name, _ply_compatible(name, values, path)))
        taken.add(name)

    dtype = np.dtype([(name, values.dtype.newbyteorder("<")) for name, values in columns])
    records = np.empty(n, dtype=dtype)
    for name, values in columns:
        records[name] = values
    return records


def _check_float32_range(records: np.ndarray, path: PathLike) -> None:
    """Refuse finite float64 values that became inf as float32 (|x| > 3.4e38), per scene field."""
    groups: dict[str, list[np.ndarray]] = {}
    for name in records.dtype.names:
        if records.dtype[name].kind == "f":
            groups.setdefault(_field_of(name), []).append(records[name])
    for field, columns in groups.items():
        require_finite(
            path, ".ply", field, np.stack(columns, axis=1), problem="values beyond the float32 range (|x| > 3.4e38)"
        )


def _field_of(name: str) -> str:
    """The scene field a standard PLY property stores (``"y"`` -> ``"means"``), else ``"extra property 'name'"``."""
    for field, names in (("means", POSITION), ("sh_dc", DC), ("log_scales", SCALES), ("quats", ROTATION)):
        if name in names:
            return field
    if name == OPACITY:
        return "opacity_logits"
    if _F_REST.match(name):
        return "sh_rest"
    return f"extra property '{name}'"


def _normal(gaussians: Gaussians, name: str, n: int, path: PathLike) -> np.ndarray:
    if name in gaussians.extras:
        return _ply_compatible(name, gaussians.extras[name], path)
    return np.zeros(n, dtype=np.float32)


def _check_extra_name(name: str, taken: set[str], path: PathLike) -> None:
    if not name or any(c.isspace() for c in name) or not name.isascii():
        raise format_error(path, f"extra property name {name!r} cannot be written to PLY (use ASCII, no spaces)")
    if name in taken or _F_REST.match(name) or name in REQUIRED:
        raise format_error(
            path, f"extra property '{name}' clashes with a standard PLY property; rename it in Gaussians.extras"
        )


def _ply_compatible(name: str, values: np.ndarray, path: PathLike) -> np.ndarray:
    """``values`` as an (N,) array of a dtype PLY can store (same values; see the module docstring)."""
    v = np.asarray(values)
    dt = v.dtype.newbyteorder("=") if v.dtype.byteorder not in ("=", "|") else v.dtype
    if dt in _PLY_DTYPES:
        return v
    if dt == np.bool_:
        return v.astype(np.uint8)
    if dt == np.float16:
        return v.astype(np.float32)
    if dt.kind in "iu":
        target = np.dtype(np.int32 if dt.kind == "i" else np.uint32)
        info = np.iinfo(target)
        if v.size == 0 or (int(v.min()) >= info.min and int(v.max()) <= info.max):
            return v.astype(target)
        raise format_error(
            path, f"extra property '{name}' ({dt}) has values outside the {target} range PLY can store"
        )
    raise format_error(path, f"extra property '{name}' has dtype {one_line(dt)}, which PLY cannot store")


__all__ = ["REQUIRED", "read_ply", "vertex_records", "write_ply"]
