"""Helpers of the ONNX model tests: cameras, the torch reference of a tiny export, exporting a module the way
diffusers / optimum do and running onnxruntime."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

from gaussedit.cameras.camera import Cameras, intrinsics_from_fov, look_at
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit.models.torch_modules import LatentScaling, TorchModules, diffusion_model_from_modules


def ring_cameras(n: int, size: int = 64, elevation: float = 0.3) -> Cameras:
    """n cameras on a circle around the origin, 360/n degrees apart."""
    angles = torch.arange(n, dtype=torch.float32) * (2 * torch.pi / n)
    eyes = torch.stack([2 * angles.cos(), 2 * angles.sin(), torch.full_like(angles, elevation)], dim=1)
    K = intrinsics_from_fov(50.0, size, size).expand(n, 3, 3).clone()
    return Cameras(look_at(eyes, torch.zeros(n, 3)), K, size, size)


def torch_reference(pipe, *, timestep_dtype: torch.dtype = torch.int64) -> object:
    """The DiffusionModel of the very modules the export was made from (fp32, full autograd)."""
    tokenizer = load_clip_tokenizer(pipe.folder / "tokenizer")
    return diffusion_model_from_modules(
        TorchModules(
            unet=pipe.unet,
            text_encoder=pipe.text_encoder,
            tokenizer=tokenizer,
            vae_encoder=pipe.vae_encoder,
            vae_decoder=pipe.vae_decoder,
            scaling=LatentScaling(pipe.scaling_factor),
            resolution=pipe.resolution,
            multiview=bool(pipe.options["multiview"]),
            frames=4 if pipe.options["multiview"] else 1,
            timestep_dtype=timestep_dtype,
            name="torch-reference",
        )
    )


def export(module: nn.Module, args: tuple, path: Path, input_names: list[str], output_names: list[str],
           dynamic_axes: dict[str, dict[int, str]]) -> Path:
    """Export with the legacy TorchScript exporter at opset 17 (its deprecation and tracer warnings silenced)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module.eval(), args, str(path), input_names=input_names, output_names=output_names,
                          dynamic_axes=dynamic_axes, opset_version=17, dynamo=False)
    return path


def ort_run(model_or_path: onnx.ModelProto | Path, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    source = model_or_path.SerializeToString() if isinstance(model_or_path, onnx.ModelProto) else str(model_or_path)
    return ort.InferenceSession(source, providers=["CPUExecutionProvider"]).run(None, feeds)
