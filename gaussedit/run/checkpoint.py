"""Checkpoints of an edit: one ``safetensors`` file per checkpoint, no pickle anywhere.

``<out>/checkpoints/step-000400.safetensors`` holds, after 400 completed iterations:

* ``gaussians/<field>``: the edited Gaussians G_e (``means``, ``log_scales``, ``quats``, ``opacity_logits``,
  ``sh_dc``, ``sh_rest``) and ``extras/<key>`` their per-Gaussian extras;
* ``adam/<group>/exp_avg``, ``adam/<group>/exp_avg_sq``, ``adam/<group>/step``: the Adam state of each
  per-attribute parameter group;
* ``buffers/<name>``: other loop tensors (densification statistics);
* the safetensors metadata ``gaussedit_checkpoint`` (the format version), ``state``: a JSON document with the
  step, seed, validated config, loss curve, timings, counts and a fingerprint of the input scene, and
  ``gaussedit_sha256``: a digest of the state and every tensor (name, dtype, shape, bytes), so that a flipped bit
  anywhere in the file is found (files written before it was added load without the check).

Random state: the loop seeds one generator per iteration from (seed, iteration) (see
:mod:`gaussedit.edit.schedule`), so the seed and the step are all a resume needs to draw the same numbers.

Files are written atomically (:func:`gaussedit.io.atomic.atomic_write`), so an interruption while writing leaves
the previous checkpoint intact; only once the new file is complete and durable are the older ones beyond the
newest ``keep`` deleted (never the file just written), so there is always a complete checkpoint on disk.

Crash safety of a run folder (``--resume``, ``--force``):

* :func:`gaussedit.run.folder.remove_stale_temporaries` deletes the temporary files a killed write left behind (``.edited.ply.*.tmp``,
  ``checkpoints/.step-000140.safetensors.*.tmp``); only those of gaussedit's own outputs.
* :func:`resume_checkpoint` picks the checkpoint to continue from. Given a folder it takes the newest one that
  loads and passes every check (:class:`DamagedCheckpoint`), sets each damaged newer one aside as
  ``step-NNNNNN.safetensors.damaged`` (kept for inspection, invisible to :func:`list_checkpoints` and hence to
  rotation) with one warning line each. Given a file it takes exactly that file, or fails.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import GaussEditError
from gaussedit.io.atomic import atomic_write
from gaussedit.run.folder import (
    CHECKPOINT_NAME,
    DAMAGED_SUFFIX,
    checkpoint_dir,
    checkpoint_name,
    list_checkpoints,
)
from gaussedit.scene.gaussians import TENSOR_FIELDS, Gaussians

logger = logging.getLogger(__name__)

FORMAT_VERSION = "1"
_DIGEST_KEY = "gaussedit_sha256"


class CheckpointError(GaussEditError):
    """A checkpoint folder or file is missing, foreign or damaged."""


class DamagedCheckpoint(CheckpointError):
    """A checkpoint file that cannot be resumed from: unreadable, truncated, changed, incomplete or non-finite.

    Attributes:
        path: the file.
        reason: what is wrong, without the path (one line).
    """

    def __init__(self, path: Path, reason: str) -> None:
        self.path, self.reason = Path(path), " ".join(reason.split())
        super().__init__(f"{self.path}: {self.reason}; resume from another checkpoint or start the run again")


@dataclass
class CheckpointData:
    """Everything a checkpoint stores.

    Attributes:
        step: number of completed iterations.
        edited: the edited Gaussians G_e (host tensors).
        optimizer: Adam state per parameter-group name: {"exp_avg", "exp_avg_sq", "step"} tensors.
        buffers: other named loop tensors.
        state: JSON-ready metadata (seed, config, loss curve, ...).
    """

    step: int
    edited: Gaussians
    optimizer: dict[str, dict[str, Tensor]] = field(default_factory=dict)
    buffers: dict[str, Tensor] = field(default_factory=dict)
    state: dict[str, Any] = field(default_factory=dict)


def _tensor(array: np.ndarray) -> Tensor:
    """A torch copy of a loaded array (empty arrays rebuilt, as numpy may give them zero strides)."""
    if array.size == 0:
        return torch.zeros(array.shape, dtype=torch.from_numpy(np.zeros(1, array.dtype)).dtype)
    return torch.from_numpy(np.ascontiguousarray(array).copy())


def _to_numpy(t: Tensor) -> np.ndarray:
    array = t.detach().cpu().contiguous().numpy()
    return array.reshape(1) if array.ndim == 0 else array


def save_checkpoint(run_dir: Path, data: CheckpointData, *, keep: int = 2) -> Path:
    """Write ``data`` as ``<run_dir>/checkpoints/step-NNNNNN.safetensors`` atomically; prune older ones.

    Returns:
        The path written.
    """
    from safetensors.numpy import save

    folder = checkpoint_dir(run_dir)
    folder.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
    for name, t in data.edited.tensors():
        arrays[f"gaussians/{name}"] = _to_numpy(t)
    for key, value in data.edited.extras.items():
        arrays[f"extras/{key}"] = np.ascontiguousarray(value)
    for group, tensors in data.optimizer.items():
        for key, t in tensors.items():
            arrays[f"adam/{group}/{key}"] = _to_numpy(t)
    for name, t in data.buffers.items():
        arrays[f"buffers/{name}"] = _to_numpy(t)
    state = json.dumps(dict(data.state, step=data.step))
    metadata = {"gaussedit_checkpoint": FORMAT_VERSION, "state": state, _DIGEST_KEY: _digest(arrays, state)}
    payload = save(arrays, metadata=metadata)
    path = folder / checkpoint_name(data.step)
    with atomic_write(path) as f:  # complete and fsync'ed (file and folder) before anything older is deleted
        f.write(payload)
    others = [p for p in list_checkpoints(run_dir) if p != path]
    for old in others[: max(0, len(others) - (keep - 1))]:
        old.unlink(missing_ok=True)
    return path


def _digest(arrays: dict[str, np.ndarray], state: str) -> str:
    """SHA-256 over the state document and every array's name, dtype, shape and bytes (in name order)."""
    digest = hashlib.sha256(state.encode())
    for key in sorted(arrays):  # little-endian, as safetensors stores them (a big-endian extra loads as '<')
        array = np.ascontiguousarray(arrays[key].astype(arrays[key].dtype.newbyteorder("<"), copy=False))
        digest.update(f"\0{key}\0{array.dtype.str}\0{array.shape}\0".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def latest_checkpoint(run_dir: Path) -> Path:
    """The newest checkpoint of a run folder (or a checkpoint file given directly).

    Raises:
        CheckpointError: no such folder, or no checkpoint in it.
    """
    run_dir = Path(run_dir)
    if run_dir.is_file():
        return run_dir
    if not run_dir.exists():
        raise CheckpointError(f"--resume {str(run_dir)!r}: no such folder; pass the --out folder of an earlier run")
    found = list_checkpoints(run_dir)
    if not found:
        raise CheckpointError(
            f"--resume {str(run_dir)!r}: no checkpoint found in {str(checkpoint_dir(run_dir))!r}; "
            "pass the --out folder of a run that wrote checkpoints"
        )
    return found[-1]


def load_checkpoint(path: Path, *, device: torch.device | str = "cpu") -> CheckpointData:
    """Read a checkpoint written by :func:`save_checkpoint`, checking it on the way.

    Checked: the file parses as safetensors, carries gaussedit's format version and a JSON state whose step
    matches the file name, its digest (when present) matches, the Gaussians' tensors are all there with one row
    per Gaussian, each Adam group has its moments (shaped like its parameter) and step, and the Gaussians', Adam
    and buffer tensors are finite.

    Raises:
        DamagedCheckpoint: any of the above fails (one line naming the file and the reason).
    """
    from safetensors import safe_open

    path = Path(path)
    try:
        with safe_open(str(path), framework="numpy") as f:
            metadata = f.metadata() or {}
            arrays = {key: f.get_tensor(key) for key in f.keys()}
    except Exception as exc:  # safetensors raises its own error types for damaged files
        raise DamagedCheckpoint(path, f"not a readable checkpoint ({type(exc).__name__}: {exc})") from None
    if metadata.get("gaussedit_checkpoint") != FORMAT_VERSION:
        raise DamagedCheckpoint(path, f"not a gaussedit checkpoint of format {FORMAT_VERSION}")
    raw_state = metadata.get("state")
    if raw_state is None:
        raise DamagedCheckpoint(path, "incomplete checkpoint (missing 'state' metadata)")
    stored_digest = metadata.get(_DIGEST_KEY)
    if stored_digest is not None and stored_digest != _digest(arrays, raw_state):
        raise DamagedCheckpoint(path, "checksum mismatch: the file changed after it was written")
    try:
        state = json.loads(raw_state)
    except ValueError as exc:
        raise DamagedCheckpoint(path, f"wrong metadata (state is not JSON: {exc})") from None
    if not isinstance(state, dict) or not isinstance(state.get("step"), int) or state["step"] < 0:
        raise DamagedCheckpoint(path, "wrong metadata (state has no step)")
    named = CHECKPOINT_NAME.match(path.name)
    if named and int(named.group(1)) != state["step"]:
        raise DamagedCheckpoint(path, f"wrong metadata (state step {state['step']} in a file named {path.name})")
    missing = [f"gaussians/{name}" for name in TENSOR_FIELDS if f"gaussians/{name}" not in arrays]
    if missing:
        raise DamagedCheckpoint(path, f"incomplete checkpoint (missing {', '.join(missing)})")
    _check_arrays(path, arrays)
    fields = {name: _tensor(arrays[f"gaussians/{name}"]) for name in TENSOR_FIELDS}
    extras = {k[len("extras/"):]: v.copy() for k, v in arrays.items() if k.startswith("extras/")}
    try:
        edited = Gaussians(**{k: v.to(device) for k, v in fields.items()}, extras=extras).validate()
    except GaussEditError as exc:
        raise DamagedCheckpoint(path, f"inconsistent Gaussians ({exc})") from None
    optimizer: dict[str, dict[str, Tensor]] = {}
    buffers: dict[str, Tensor] = {}
    for key, value in arrays.items():
        if key.startswith("adam/"):
            _, group, name = key.split("/", 2)
            t = _tensor(value)
            optimizer.setdefault(group, {})[name] = t.reshape(()) if name == "step" else t.to(device)
        elif key.startswith("buffers/"):
            buffers[key[len("buffers/"):]] = _tensor(value).to(device)
    return CheckpointData(step=state["step"], edited=edited, optimizer=optimizer, buffers=buffers, state=state)


def _check_arrays(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Adam groups complete and shaped like their parameters; Gaussians, Adam state and buffers finite."""
    groups: dict[str, dict[str, np.ndarray]] = {}
    for key, value in arrays.items():
        if key.startswith("adam/"):
            parts = key.split("/", 2)
            if len(parts) != 3:
                raise DamagedCheckpoint(path, f"wrong tensor name {key!r}")
            groups.setdefault(parts[1], {})[parts[2]] = value
    for group, state in groups.items():
        missing = [f"adam/{group}/{k}" for k in ("exp_avg", "exp_avg_sq", "step") if k not in state]
        if missing:
            raise DamagedCheckpoint(path, f"incomplete checkpoint (missing {', '.join(missing)})")
        param = arrays.get(f"gaussians/{group}")  # refinement groups have no Gaussians field of their name
        shape = param.shape if param is not None else state["exp_avg"].shape
        if state["exp_avg"].shape != shape or state["exp_avg_sq"].shape != shape:
            raise DamagedCheckpoint(path, f"adam/{group}: moments of shape {state['exp_avg'].shape}, "
                                          f"{state['exp_avg_sq'].shape}; expected {shape}")  # fmt: skip
    for key, value in arrays.items():
        checked = key.startswith(("gaussians/", "adam/", "buffers/")) and value.dtype.kind in "fc"
        if checked and not np.isfinite(value).all():
            raise DamagedCheckpoint(path, f"non-finite values in {key}")


def resume_checkpoint(resume: str | Path, *, device: torch.device | str = "cpu") -> tuple[Path, CheckpointData]:
    """The checkpoint ``--resume`` continues from, loaded and checked.

    A file: exactly that file. A run folder (or its ``checkpoints/``): the newest checkpoint that loads; each newer
    one that does not is renamed ``<name>.damaged`` (left for inspection; no longer listed, so rotation and later
    resumes ignore it) with one warning line naming it and the reason.

    Raises:
        CheckpointError: no such folder, no checkpoint in it, the file given is damaged, or every checkpoint of
            the folder is (one line; nothing is renamed then).
    """
    resume = Path(resume)
    if resume.is_file():
        return resume, _resumable(resume, load_checkpoint(resume, device=device))
    latest_checkpoint(resume)  # its one-line errors: no such folder, no checkpoint in it
    found = list(reversed(list_checkpoints(resume)))
    damaged: list[DamagedCheckpoint] = []
    for path in found:
        try:
            data = _resumable(path, load_checkpoint(path, device=device))
        except DamagedCheckpoint as exc:
            damaged.append(exc)
            continue
        for bad in damaged:
            kept = _set_aside(bad.path)
            logger.warning(
                "checkpoint %s is damaged (%s); %s; resuming from %s", bad.path, bad.reason,
                f"kept it as {kept.name}" if kept is not None else "could not rename it", path.name,
            )  # fmt: skip
        return path, data
    folder = found[0].parent
    reasons = "; ".join(f"{exc.path.name}: {exc.reason}" for exc in damaged)
    raise CheckpointError(
        f"--resume {str(resume)!r}: none of the {len(found)} checkpoint(s) in {str(folder)!r} can be resumed "
        f"({reasons}); start the run again"
    )


def _resumable(path: Path, data: CheckpointData) -> CheckpointData:
    """``data`` when its state holds what a resume reads (the run's config and loss curve)."""
    for key in ("config", "loss_curve"):
        if not isinstance(data.state.get(key), dict):
            raise DamagedCheckpoint(path, f"wrong metadata (state has no {key!r} table)")
    return data


def _set_aside(path: Path) -> Path | None:
    """Rename a damaged checkpoint to ``<name>.damaged`` (``.damaged.1``, ... when taken); None if it cannot."""
    target = path.with_name(path.name + DAMAGED_SUFFIX)
    n = 0
    while target.exists():
        n += 1
        target = path.with_name(f"{path.name}{DAMAGED_SUFFIX}.{n}")
    try:
        path.rename(target)
    except OSError:
        return None
    return target


