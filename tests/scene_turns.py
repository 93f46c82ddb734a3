"""Test helper: a scene turned so that its up axis (+z) becomes another axis (importable from every test: pytest
puts this folder on sys.path for tests/conftest.py)."""

from __future__ import annotations

import torch

from gaussedit.cameras.rotations import quaternion_to_rotation_matrix, rotation_matrix_to_quaternion
from gaussedit.scene import Gaussians
from gaussedit.scene.up_axis import axis_vector


def rotation_to(axis: str) -> torch.Tensor:
    """(3, 3) float64 proper rotation taking +z to ``axis``."""
    target = torch.tensor(axis_vector(axis))
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    if torch.allclose(target, z):
        return torch.eye(3, dtype=torch.float64)
    if torch.allclose(target, -z):
        return torch.diag(torch.tensor([1.0, -1.0, -1.0], dtype=torch.float64))  # 180° about x
    k = torch.linalg.cross(z, target)
    k = k / k.norm()
    K = torch.tensor([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + K + K @ K  # 90° (Rodrigues with sin = 1, cos = 0)


def rotated(g: Gaussians, R: torch.Tensor) -> Gaussians:
    """The scene turned by R: centres and Gaussian orientations (SH of degree 0 only: higher bands would turn too)."""
    out = g.copy()
    out.means = (g.means.double() @ R.T).to(g.dtype)
    rots = R @ quaternion_to_rotation_matrix(g.quats.double())
    out.quats = rotation_matrix_to_quaternion(rots).to(g.dtype)
    return out
