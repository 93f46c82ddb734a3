"""A scene's identity: a digest of its bytes (checkpoints, reports and batch jobs name their input by it)."""

from __future__ import annotations

import hashlib

import numpy as np

from gaussedit.scene.gaussians import Gaussians


def scene_fingerprint(gaussians: Gaussians) -> str:
    """SHA-256 over the raw bytes of every tensor and extra of a scene (identifies the input of a run)."""
    digest = hashlib.sha256()
    digest.update(f"{len(gaussians)}:{gaussians.sh_degree}:{gaussians.dtype}".encode())
    for name, t in gaussians.tensors():
        digest.update(name.encode())
        digest.update(t.detach().cpu().contiguous().numpy().tobytes())
    for key in sorted(gaussians.extras):
        digest.update(key.encode())
        digest.update(np.ascontiguousarray(gaussians.extras[key]).tobytes())
    return digest.hexdigest()
