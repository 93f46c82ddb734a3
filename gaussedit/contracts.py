"""Output contracts of the component protocols, checked where a run calls a component and by the conformance kit.

Each ``check_*`` function raises a :class:`ContractViolation` whose message is one line, ``what; fix``: the same
line the kit (:mod:`gaussedit.testing`) fails with, because the kit calls these functions too. At run time the
engine turns a violation into a :class:`~gaussedit.registry.failures.PluginFailure` naming the component, its
entry point and distribution (exit code 1, report "failed", checkpoint kept; docs/hooks.md).

The run-time checks are cheap: types, shapes, dtypes, key names, value ranges of small tensors. Finiteness is the
numerical guard's (:mod:`gaussedit.run.numerics`, with its own policy); determinism, gradients' values and the
global RNG only the kit checks.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from typing import Any

import torch
from torch import Tensor


class ContractViolation(Exception):
    """A component's output broke its protocol's contract.

    Attributes:
        check: the kit's name of the broken check ("guidance-output", "denoiser-shape", ...).
        message: one line, ``what; fix``.
        component: ``(kind, entry-point name)`` of the component that broke it, when the raiser knows better than
            its caller (a ``compose`` term names its own guidance); else None.
    """

    def __init__(self, check: str, message: str, component: tuple[str, str] | None = None) -> None:
        super().__init__(message)
        self.check, self.message, self.component = check, message, component


@contextmanager
def component_boundary(kind: str, name: str) -> Iterator[None]:
    """Blame a :class:`ContractViolation` raised in the block (and naming no component yet) on ``kind``/``name``,
    the component whose output the block checks."""
    try:
        yield
    except ContractViolation as violation:
        if violation.component is None:
            violation.component = (kind, name)
        raise


def shape_of(value: Any) -> str:
    """``(2, 3)`` for a tensor, else the value's type name."""
    return str(tuple(value.shape)) if isinstance(value, Tensor) else type(value).__name__


def check_tensor(check: str, value: Any, what: str, shape: tuple[int, ...] | None = None, *,
                 floating: bool = True, fix: str = "") -> Tensor:  # fmt: skip
    """``value`` is a torch tensor of ``shape`` (when given) and of a floating dtype (when ``floating``)."""
    fix = f"; {fix}" if fix else ""
    if not isinstance(value, Tensor):
        raise ContractViolation(check, f"{what} is a {type(value).__name__}, not a torch.Tensor{fix}")
    if shape is not None and tuple(value.shape) != tuple(shape):
        raise ContractViolation(check, f"{what} has shape {shape_of(value)}, expected {tuple(shape)}{fix}")
    if floating and not value.is_floating_point():
        raise ContractViolation(check, f"{what} has dtype {value.dtype}, expected a floating dtype{fix}")
    return value


def check_guidance_output(out: Any) -> Mapping[str, Tensor]:
    """A :class:`~gaussedit.protocols.Guidance` call's result: a mapping of scalar floating tensors (any shape with
    one element), at least one ``loss_*`` term, and a gradient path from the ``loss_*`` terms to the images."""
    check = "guidance-output"
    if not isinstance(out, Mapping):
        raise ContractViolation(check, f"the guidance returned a {type(out).__name__}; return a dict of scalar tensors")
    for key, value in out.items():
        check_tensor(check, value, f"term {key!r}", fix="every term must be a finite tensor")
        if value.numel() != 1:
            raise ContractViolation(check, f"term {key!r} has shape {shape_of(value)}; every term must be a scalar")
    losses = [v for k, v in out.items() if str(k).startswith("loss_")]
    if not losses:
        raise ContractViolation(check, f"no 'loss_*' term among {sorted(out)}; name the optimised terms loss_<name>")
    if torch.is_grad_enabled() and not any(v.requires_grad for v in losses):
        raise ContractViolation("guidance-gradient", "the loss terms carry no gradient w.r.t. the images; compute "
                                "them from the images differentiably (the edit optimises the Gaussians through them)")
    return out


def check_noise_prediction(eps: Any, noisy: Tensor) -> Tensor:
    """A denoiser's ``predict_noise`` result: a floating tensor of the noisy latents' shape (the ε-prediction)."""
    if isinstance(eps, Tensor) and tuple(eps.shape) != tuple(noisy.shape):
        raise ContractViolation("denoiser-shape", f"the denoiser returned shape {shape_of(eps)} for noisy "
                                f"{shape_of(noisy)}; predict_noise must return the noisy input's shape (the "
                                "ε-prediction)")  # fmt: skip
    return check_tensor("denoiser", eps, "predict_noise(noisy, timesteps, conditioning)",
                        fix="return the (B, c, h, w) ε-prediction")  # fmt: skip


RENDER_FIX = "renders are (C, H, W, 3) and alphas (C, H, W, 1), channel last like gsplat"


def check_render_output(out: Any, cameras: int, height: int, width: int, channels: int, dtype: torch.dtype) -> tuple:
    """A :class:`~gaussedit.protocols.Renderer` ``rasterize`` result: ``(renders, alphas, meta)`` with renders
    (C, H, W, channels) and alphas (C, H, W, 1) in the inputs' ``dtype``, and meta a dict; alphas in [0, 1]."""
    if not (isinstance(out, tuple) and len(out) == 3):
        raise ContractViolation("render", f"rasterize returned {type(out).__name__}; return (renders, alphas, meta)")
    rgb, alpha, meta = out
    check_tensor("render", rgb, "renders", (cameras, height, width, channels), fix=RENDER_FIX)
    check_tensor("render", alpha, "alphas", (cameras, height, width, 1), fix=RENDER_FIX)
    if not isinstance(meta, Mapping):
        raise ContractViolation("render", f"meta is a {type(meta).__name__}; return a dict (possibly empty)")
    if rgb.dtype != dtype:
        raise ContractViolation("render", f"renders have dtype {rgb.dtype} for {dtype} inputs; render in the "
                                "inputs' dtype")  # fmt: skip
    return out


def check_alpha_range(alpha: Tensor) -> None:
    """Alphas lie in [0, 1] (1e-5 of slack)."""
    lo, hi = float(alpha.min()), float(alpha.max())
    if lo < -1e-5 or hi > 1 + 1e-5:
        raise ContractViolation("render", f"alphas span [{lo:.4g}, {hi:.4g}]; they must be in [0, 1]")


def check_refined_images(out: Any, images: Tensor) -> Tensor:
    """A :class:`~gaussedit.protocols.Refiner` ``refine`` result: (B, H, W, 3) images of the input's shape, dtype
    and device, in [0, 1], without gradient."""
    check_tensor("refine", out, "the refined images", tuple(images.shape),
                 fix="return (B, H, W, 3) images of the input's size")  # fmt: skip
    if out.dtype != images.dtype or out.device != images.device:
        raise ContractViolation("refine", f"refined images are {out.dtype} on {out.device}; return the input's "
                                "dtype and device")  # fmt: skip
    lo, hi = float(out.min()), float(out.max())
    if lo < -1e-6 or hi > 1 + 1e-6:
        raise ContractViolation("refine", f"refined images span [{lo:.4g}, {hi:.4g}]; clamp to [0, 1]")
    if out.requires_grad:
        raise ContractViolation("refine", "refined images carry a gradient; refine under torch.no_grad() and "
                                "return plain targets")  # fmt: skip
    return out


def check_sampled_cameras(cams: Any, batch: int) -> Any:
    """A :class:`~gaussedit.protocols.ViewSampler` ``sample(batch, ...)`` result: ``batch`` cameras with (batch, 4, 4)
    viewmats and (batch, 3, 3) intrinsics."""
    from gaussedit.cameras.camera import Cameras

    if not isinstance(cams, Cameras):
        raise ContractViolation("sample", f"sample returned a {type(cams).__name__}; return gaussedit.cameras.Cameras")
    if len(cams) != batch:
        raise ContractViolation("sample", f"sample({batch}) returned {len(cams)} cameras; return exactly batch "
                                "cameras")  # fmt: skip
    check_tensor("sample", cams.viewmats, "viewmats", (batch, 4, 4))
    check_tensor("sample", cams.Ks, "Ks", (batch, 3, 3))
    return cams


def check_segment_mask(out: Any, size: tuple[int, int], name: str = "the segmenter") -> Tensor:
    """A :class:`~gaussedit.segment.protocol.Segmenter` ``segment`` result: an (H, W) floating mask of the image's
    ``size`` (H, W), in [0, 1], without gradient; returned as float32 on the CPU."""
    check_tensor("segment", out, f"the mask of {name}", tuple(size), fix="return an (H, W) float mask of the "
                 "image's size")  # fmt: skip
    if out.requires_grad:
        raise ContractViolation("segment", f"the mask of {name} carries a gradient; segment under torch.no_grad()")
    lo, hi = float(out.min()), float(out.max())
    if not (lo >= -1e-6 and hi <= 1 + 1e-6):
        raise ContractViolation("segment", f"the mask of {name} spans [{lo:.4g}, {hi:.4g}]; return values in [0, 1]")
    return out.detach().to("cpu", torch.float32).clamp(0.0, 1.0)
