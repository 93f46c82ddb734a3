"""Device names: checked once, when a pipeline is built, against what this torch build can run on.

A ``device = "cuda"`` on a CPU-only torch, ``"cuda:3"`` on a one-GPU machine or ``"mps"`` off Apple silicon is the
user's to fix, so it is a one-line :class:`~gaussedit.errors.ConfigError` at build time rather than an assertion
deep inside torch at the first tensor moved there.
"""

from __future__ import annotations

import re

import torch

from gaussedit.errors import ConfigError

_DEVICE_RE = re.compile(r"^(cpu|mps|cuda)(?::(\d+))?$")


def check_device(name: str, *, where: str = "device") -> torch.device:
    """The :class:`torch.device` for ``name`` ("cpu", "cuda", "cuda:N", "mps"), once this process can use it.

    Args:
        name: the device string.
        where: the config path or flag that gave it, for the message.

    Raises:
        ConfigError: an unknown device string, or one this torch build / machine does not have.
    """
    match = _DEVICE_RE.match(str(name))
    if match is None:
        raise ConfigError(f"{where}: expected 'cpu', 'cuda', 'cuda:N' or 'mps', got {name!r}")
    kind, index = match.group(1), match.group(2)
    if kind == "cuda":
        if not torch.cuda.is_available():
            why = "this torch build has no CUDA support" if torch.version.cuda is None else "no CUDA device is visible"
            raise ConfigError(
                f"{where}: {name!r} is not usable ({why}, torch {torch.__version__}); set device = 'cpu' or install "
                "a CUDA build of torch"
            )
        count = torch.cuda.device_count()
        if index is not None and int(index) >= count:
            raise ConfigError(
                f"{where}: {name!r} does not exist; this machine has {count} CUDA device(s) (0-{count - 1})"
            )
    elif kind == "mps" and not (torch.backends.mps.is_built() and torch.backends.mps.is_available()):
        raise ConfigError(f"{where}: 'mps' is not available on this machine; set device = 'cpu'")
    elif kind == "cpu" and index not in (None, "0"):
        raise ConfigError(f"{where}: expected 'cpu', got {name!r}")
    return torch.device(name)
