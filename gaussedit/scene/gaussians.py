"""The scene model: one type for a set of 3D Gaussians.

Conventions (the INRIA 3DGS / gsplat ones):

* ``means``: (N, 3) centres in world coordinates.
* ``log_scales``: (N, 3) natural-log standard deviations along the Gaussian's local axes.
* ``quats``: (N, 4) rotations as **wxyz** quaternions (not necessarily normalised; renderers normalise).
* ``opacity_logits``: (N,) pre-sigmoid opacities.
* ``sh_dc``: (N, 3) degree-0 spherical-harmonic coefficients per RGB channel.
* ``sh_rest``: (N, K, 3) higher-order coefficients, K = (degree + 1)² − 1 ∈ {0, 3, 8, 15}, ordered by SH index
  (gsplat's basis order), channel last.
* ``extras``: per-Gaussian values the core does not interpret (PLY normals ``nx, ny, nz``, tool-specific
  properties). Each is a numpy array of shape (N,), kept in file order and aligned through subset/concat so that
  a round trip writes them back.

All tensors share one device and floating dtype; ``extras`` always live on the host.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from typing import Iterator

import numpy as np
import torch
from torch import Tensor

from gaussedit.errors import SceneValidationError

SH_C0 = 0.28209479177387814
"""The degree-0 real spherical harmonic, Y_0^0 = 1 / (2 sqrt(pi))."""

VALID_SH_REST = {0: 0, 1: 3, 2: 8, 3: 15}
"""SH degree -> number of non-DC coefficients per channel."""

TENSOR_FIELDS = ("means", "log_scales", "quats", "opacity_logits", "sh_dc", "sh_rest")


def sh_degree_from_rest_count(k: int) -> int:
    """Return the SH degree whose non-DC coefficient count per channel is ``k`` (0, 3, 8 or 15).

    Raises:
        SceneValidationError: for any other count.
    """
    for degree, count in VALID_SH_REST.items():
        if count == k:
            return degree
    raise SceneValidationError(
        f"{k} higher-order SH coefficients per channel is not a valid SH layout; expected one of "
        f"{sorted(VALID_SH_REST.values())} (degrees 0-3)"
    )


def rgb_to_sh_dc(rgb: Tensor) -> Tensor:
    """Degree-0 SH coefficients whose evaluated colour (``SH_C0 * dc + 0.5``) is ``rgb``. Shape (..., 3)."""
    return (rgb - 0.5) / SH_C0


def sh_dc_to_rgb(sh_dc: Tensor) -> Tensor:
    """View-independent base colour of degree-0 SH coefficients (unclamped). Shape (..., 3)."""
    return sh_dc * SH_C0 + 0.5


@dataclass
class Gaussians:
    """A set of N 3D Gaussians. See the module docstring for the conventions of each field."""

    means: Tensor
    log_scales: Tensor
    quats: Tensor
    opacity_logits: Tensor
    sh_dc: Tensor
    sh_rest: Tensor
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    # ------------------------------------------------------------------ construction
    @classmethod
    def empty(
        cls, sh_degree: int = 0, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32
    ) -> "Gaussians":
        """A scene with no Gaussians."""
        k = VALID_SH_REST[sh_degree]
        z = lambda *s: torch.zeros(*s, device=device, dtype=dtype)  # noqa: E731
        return cls(z(0, 3), z(0, 3), z(0, 4), z(0), z(0, 3), z(0, k, 3))

    @classmethod
    def from_rgb(
        cls,
        means: Tensor,
        rgb: Tensor,
        *,
        scales: Tensor | float = 0.01,
        opacities: Tensor | float = 0.9,
        quats: Tensor | None = None,
        sh_degree: int = 0,
    ) -> "Gaussians":
        """Build a scene from activated values: colours in [0, 1], linear scales, opacities in (0, 1).

        Args:
            means: (N, 3) float centres.
            rgb: (N, 3) colours in [0, 1].
            scales: (N, 3) / (N,) linear standard deviations or one number.
            opacities: (N,) opacities in (0, 1) or one number.
            quats: (N, 4) wxyz rotations; identity when omitted.
            sh_degree: degree of the (zero) higher-order SH block.
        """
        n, device, dtype = means.shape[0], means.device, means.dtype
        scales_t = torch.as_tensor(scales, device=device, dtype=dtype)
        scales_t = scales_t.expand(n, 3) if scales_t.ndim < 2 else scales_t
        if scales_t.ndim == 2 and scales_t.shape[1] == 1:
            scales_t = scales_t.expand(n, 3)
        op = torch.as_tensor(opacities, device=device, dtype=dtype).expand(n)
        if quats is None:
            quats = torch.zeros(n, 4, device=device, dtype=dtype)
            quats[:, 0] = 1.0
        return cls(
            means=means,
            log_scales=torch.log(scales_t).contiguous(),
            quats=quats,
            opacity_logits=torch.logit(op.clamp(1e-6, 1 - 1e-6)).contiguous(),
            sh_dc=rgb_to_sh_dc(rgb.to(dtype)),
            sh_rest=torch.zeros(n, VALID_SH_REST[sh_degree], 3, device=device, dtype=dtype),
        )

    # ------------------------------------------------------------------ properties
    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh_degree(self) -> int:
        return sh_degree_from_rest_count(int(self.sh_rest.shape[1]))

    @property
    def device(self) -> torch.device:
        return self.means.device

    @property
    def dtype(self) -> torch.dtype:
        return self.means.dtype

    @property
    def scales(self) -> Tensor:
        """(N, 3) linear standard deviations, ``exp(log_scales)``."""
        return torch.exp(self.log_scales)

    @property
    def opacities(self) -> Tensor:
        """(N,) opacities in (0, 1), ``sigmoid(opacity_logits)``."""
        return torch.sigmoid(self.opacity_logits)

    @property
    def sh_coeffs(self) -> Tensor:
        """(N, (degree+1)², 3) all SH coefficients, DC first: the ``colors`` argument of a renderer."""
        return torch.cat([self.sh_dc[:, None, :], self.sh_rest], dim=1)

    def render_inputs(self) -> dict[str, Tensor]:
        """The renderer's inputs, activated: ``means`` (N, 3), ``quats`` (N, 4) wxyz, ``scales`` (N, 3) linear,
        ``opacities`` (N,) in (0, 1), ``colors`` (N, K, 3) SH coefficients (differentiable wrt the fields)."""
        return {"means": self.means, "quats": self.quats, "scales": self.scales, "opacities": self.opacities,
                "colors": self.sh_coeffs}  # fmt: skip

    def tensors(self) -> Iterator[tuple[str, Tensor]]:
        for name in TENSOR_FIELDS:
            yield name, getattr(self, name)

    # ------------------------------------------------------------------ validation
    def validate(self, *, check_finite: bool = True) -> "Gaussians":
        """Check shapes, dtypes, devices and (optionally) finiteness; return ``self``.

        Raises:
            SceneValidationError: naming the offending field, the expected shape and the row count.
        """
        n = len(self)
        expected = {
            "means": (n, 3),
            "log_scales": (n, 3),
            "quats": (n, 4),
            "opacity_logits": (n,),
            "sh_dc": (n, 3),
        }
        if self.means.ndim != 2 or self.means.shape[1] != 3:
            raise SceneValidationError(f"means has shape {tuple(self.means.shape)}; expected (N, 3)")
        for name, shape in expected.items():
            t = getattr(self, name)
            if not isinstance(t, Tensor):
                raise SceneValidationError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
            if tuple(t.shape) != shape:
                raise SceneValidationError(
                    f"{name} has shape {tuple(t.shape)}; expected {shape} for {n} Gaussians"
                )
        if self.sh_rest.ndim != 3 or self.sh_rest.shape[0] != n or self.sh_rest.shape[2] != 3:
            raise SceneValidationError(
                f"sh_rest has shape {tuple(self.sh_rest.shape)}; expected ({n}, K, 3) with K in 0, 3, 8, 15"
            )
        sh_degree_from_rest_count(int(self.sh_rest.shape[1]))
        for name, t in self.tensors():
            if not t.is_floating_point():
                raise SceneValidationError(f"{name} has dtype {t.dtype}; expected a floating dtype")
            if t.dtype != self.dtype or t.device != self.device:
                raise SceneValidationError(
                    f"{name} is {t.dtype} on {t.device}, but means is {self.dtype} on {self.device}; "
                    "all fields must share one dtype and device"
                )
        for key, value in self.extras.items():
            if not isinstance(value, np.ndarray) or value.shape != (n,):
                shape = getattr(value, "shape", None)
                raise SceneValidationError(f"extra property '{key}' has shape {shape}; expected ({n},)")
        if check_finite:
            for name, t in self.tensors():
                if t.numel() == 0:
                    continue
                bad = ~torch.isfinite(t.reshape(n, -1)).all(dim=1)
                count = int(bad.sum())
                if count:
                    first = int(torch.nonzero(bad)[0, 0])
                    raise SceneValidationError(
                        f"{name} has non-finite values (NaN or inf) in {count} of {n} Gaussians "
                        f"(first at row {first}); fix or drop those rows"
                    )
        return self

    # ------------------------------------------------------------------ structural operations
    def subset(self, index: Tensor | np.ndarray | slice) -> "Gaussians":
        """Gaussians selected by a boolean mask (N,) or an integer index array; the input is not modified."""
        if isinstance(index, np.ndarray):
            index = torch.from_numpy(index)
        if isinstance(index, Tensor):
            if index.dtype == torch.bool and index.shape != (len(self),):
                raise SceneValidationError(
                    f"mask has shape {tuple(index.shape)}; expected ({len(self)},)"
                )
            host_index = index.detach().cpu().numpy()
            index = index.to(self.device)
        else:
            host_index = index
        return Gaussians(
            **{name: t[index].clone() for name, t in self.tensors()},
            extras={k: v[host_index].copy() for k, v in self.extras.items()},
        )

    def copy(self) -> "Gaussians":
        """A deep copy (tensors cloned and detached, extras copied)."""
        return Gaussians(
            **{name: t.detach().clone() for name, t in self.tensors()},
            extras={k: v.copy() for k, v in self.extras.items()},
        )

    def to(self, device: torch.device | str | None = None, dtype: torch.dtype | None = None) -> "Gaussians":
        """The same Gaussians on another device and/or floating dtype."""
        return replace(self, **{name: t.to(device=device, dtype=dtype) for name, t in self.tensors()})

    def detach(self) -> "Gaussians":
        return replace(self, **{name: t.detach() for name, t in self.tensors()})

    @staticmethod
    def concat(parts: "list[Gaussians]") -> "Gaussians":
        """Concatenate scenes of one SH degree, device and dtype, in order.

        ``extras`` keep the keys every part has; a key missing from some part is filled with zeros of its dtype
        in that part's rows, so per-Gaussian metadata never misaligns.
        """
        if not parts:
            raise SceneValidationError("cannot concatenate an empty list of scenes")
        degrees = {p.sh_degree for p in parts}
        if len(degrees) > 1:
            raise SceneValidationError(
                f"cannot concatenate scenes of SH degrees {sorted(degrees)}; convert them to one degree first "
                "(see Gaussians.with_sh_degree)"
            )
        keys: list[str] = []
        for p in parts:
            keys += [k for k in p.extras if k not in keys]
        extras = {}
        for k in keys:
            dtype = next(p.extras[k].dtype for p in parts if k in p.extras)
            extras[k] = np.concatenate(
                [p.extras[k] if k in p.extras else np.zeros(len(p), dtype=dtype) for p in parts]
            )
        return Gaussians(
            **{name: torch.cat([getattr(p, name) for p in parts], dim=0) for name in TENSOR_FIELDS},
            extras=extras,
        )

    def with_sh_degree(self, degree: int) -> "Gaussians":
        """The same Gaussians with the higher-order SH block truncated or zero-padded to ``degree``."""
        k = VALID_SH_REST[degree]
        have = self.sh_rest.shape[1]
        if k <= have:
            rest = self.sh_rest[:, :k].clone()
        else:
            pad = torch.zeros(len(self), k - have, 3, device=self.device, dtype=self.dtype)
            rest = torch.cat([self.sh_rest, pad], dim=1)
        return replace(self, sh_rest=rest)

    # ------------------------------------------------------------------ summaries
    def bounding_box(self) -> tuple[Tensor, Tensor]:
        """(min (3,), max (3,)) of the centres; raises on an empty scene."""
        if len(self) == 0:
            raise SceneValidationError("an empty scene has no bounding box")
        return self.means.min(dim=0).values, self.means.max(dim=0).values

    def equal(self, other: "Gaussians") -> bool:
        """True when every field and extra is bit-for-bit identical.

        Compares the six tensors (shape, dtype and raw bytes, on any device) and the extras (the same keys, and
        for each the same shape, dtype and bytes). Bitwise means that a NaN equals a NaN with the same payload and
        sign only, and that -0.0 differs from 0.0.
        """
        if len(self) != len(other) or self.extras.keys() != other.extras.keys():
            return False
        for f in fields(self):
            if f.name == "extras":
                continue
            a, b = getattr(self, f.name), getattr(other, f.name)
            if a.shape != b.shape or a.dtype != b.dtype:
                return False
            if not torch.equal(_as_bytes(a), _as_bytes(b)):
                return False
        return all(
            self.extras[k].dtype == other.extras[k].dtype
            and self.extras[k].shape == other.extras[k].shape
            and self.extras[k].tobytes() == other.extras[k].tobytes()
            for k in self.extras
        )


def _as_bytes(t: Tensor) -> Tensor:
    """The raw bytes of a tensor, so that equality is bitwise (NaN == NaN, -0.0 != 0.0)."""
    if t.numel() == 0:  # empty blocks (sh_rest of degree 0) may carry strides that view() rejects
        return torch.zeros(0, dtype=torch.uint8)
    return t.detach().cpu().contiguous().view(torch.uint8)


def identity_quats(n: int, *, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32) -> Tensor:
    """(n, 4) identity rotations in wxyz order."""
    q = torch.zeros(n, 4, device=device, dtype=dtype)
    q[:, 0] = 1.0
    return q


LOGIT_0_1 = math.log(0.1 / 0.9)
"""logit(0.1), the opacity logit GaussEdit's initialization resets Gaussians to."""
