"""Export torch modules into the two ONNX folder layouts ``sd-onnx``/``mvdream-onnx`` load.

Both layouts hold one folder per component, each with a ``model.onnx``:

=================  =====================================================  ==========================================
folder             inputs -> outputs                                      notes
=================  =====================================================  ==========================================
``text_encoder/``  ``input_ids`` (B, L) int32/int64 -> ``last_hidden_state``  diffusers' script: int32; optimum: int64
                   (B, L, D), ``pooler_output`` (B, D)
``unet/``          ``sample`` (B, 4, h, w), ``timestep`` (B,) or (),       weights as external data: ``weights.pb``
                   ``encoder_hidden_states`` (B, L, D) [, ``camera``         (diffusers) or ``model.onnx_data``
                   (B, 16), ``num_frames`` ()] -> ``out_sample``             (optimum)
``vae_encoder/``   ``sample`` (B, 3, H, W) -> ``latent_sample`` (a sample   optimum: ``latent_parameters``
                   drawn in the graph) or ``latent_parameters`` (B, 8, h, w)  (mean, log-variance)
``vae_decoder/``   ``latent_sample`` (B, 4, h, w) -> ``sample`` (B, 3, H, W)
``tokenizer/``     ``vocab.json``, ``merges.txt``, configs
``scheduler/``     ``scheduler_config.json``
=================  =====================================================  ==========================================

plus ``model_index.json`` at the top (and, for optimum, a ``config.json`` per model folder: the VAE's holds
``scaling_factor``). :func:`export_module` is the one export call (the legacy TorchScript exporter, as diffusers
and optimum use, opset 17); :func:`export_tiny_pipeline` writes a whole tiny pipeline for tests and benchmarks.
Real Stable Diffusion and MVDream exports are made by ``examples/export/`` on a machine with the weights.
"""

from __future__ import annotations

import json
import logging
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Sequence

import torch
from torch import Tensor, nn

from gaussedit.models.tiny import (
    OrthogonalDecoder,
    OrthogonalEncoder,
    TinyTextEncoder,
    TinyUNet,
    TinyVAEDecoder,
    TinyVAEEncoder,
    write_tiny_clip_tokenizer,
)
from gaussedit.models.tokenizer import load_clip_tokenizer
from gaussedit.samplers.schedule import STABLE_DIFFUSION_SCHEDULE

logger = logging.getLogger(__name__)

Layout = Literal["diffusers", "optimum"]
LAYOUTS: tuple[str, ...] = ("diffusers", "optimum")
EXTERNAL_DATA = {"diffusers": "weights.pb", "optimum": "model.onnx_data"}
"""File name of a model folder's external weights, per layout."""

OPSET = 17


def export_module(
    module: nn.Module,
    args: Sequence[Tensor],
    path: str | Path,
    *,
    input_names: Sequence[str],
    output_names: Sequence[str],
    dynamic_axes: dict[str, dict[int, str]] | None = None,
    external_data: str | None = None,
    opset: int = OPSET,
) -> Path:
    """``torch.onnx.export`` (TorchScript exporter, as diffusers' and optimum's scripts) to ``path``.

    The exporter writes into a scratch folder beside ``path`` (a model over 2 GiB comes out of it as one file per
    tensor); the graph is then saved to ``path`` with its weights inline or, with ``external_data``, in that one
    file, and the scratch folder is removed. So the folder holds only files the graph references
    (:func:`referenced_files`). Peak memory: the module, plus one copy of its weights while the graph is saved.

    Args:
        module: in eval mode; exported as traced with ``args``.
        input_names, output_names: the graph's names.
        dynamic_axes: {name: {axis: symbol}}; axes left out are static.
        external_data: store every initializer in this file beside ``path`` (``weights.pb`` / ``model.onnx_data``).
        opset: ONNX opset.
    """
    import shutil
    import tempfile

    import onnx

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=".export-", dir=path.parent))
    try:
        traced = scratch / "model.onnx"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the exporter's deprecation and tracer warnings
            torch.onnx.export(
                module.eval(),
                tuple(args),
                str(traced),
                input_names=list(input_names),
                output_names=list(output_names),
                dynamic_axes=dynamic_axes or {},
                opset_version=opset,
                do_constant_folding=True,
                dynamo=False,
            )
        if external_data is None and not any(p.name != traced.name for p in scratch.iterdir()):
            traced.replace(path)
        else:
            model = onnx.load(str(traced))  # reads per-tensor files too
            for stale in (path, path.parent / external_data) if external_data else (path,):
                stale.unlink(missing_ok=True)
            onnx.save_model(
                model,
                str(path),
                save_as_external_data=external_data is not None,
                all_tensors_to_one_file=True,
                location=external_data,
                size_threshold=0,
            )
            if external_data is not None:  # onnx writes the data file owner-only; give it the graph's mode
                (path.parent / external_data).chmod(path.stat().st_mode & 0o777)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return path


def referenced_files(model_path: str | Path) -> set[Path]:
    """``model_path`` and the external-data files its initializers name (read from the graph, not the data)."""
    from gaussedit_onnx.fingerprint import external_files

    return {Path(model_path), *external_files(Path(model_path))}


class SampledEncoder(nn.Module):
    """diffusers' export of a VAE encoder: ``mean + exp(0.5 · logvar) · randn_like(mean)``, drawn in the graph."""

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder

    def forward(self, sample: Tensor) -> Tensor:
        mean, logvar = self.encoder(sample).chunk(2, dim=1)
        return mean + torch.exp(0.5 * logvar.clamp(-30.0, 20.0)) * torch.randn_like(mean)


class NumFramesUNet(nn.Module):
    """A UNet export that also takes MVDream's ``num_frames`` input (checked to be the frames it was built for)."""

    def __init__(self, unet: TinyUNet) -> None:
        super().__init__()
        self.unet = unet

    def forward(
        self, sample: Tensor, timestep: Tensor, encoder_hidden_states: Tensor, camera: Tensor, num_frames: Tensor
    ):
        out = self.unet(sample, timestep, encoder_hidden_states, camera)
        return out + 0.0 * (num_frames.to(out.dtype) - self.unet.frames)


@dataclass
class TinyPipeline:
    """What :func:`export_tiny_pipeline` wrote and the torch modules it exported (for comparisons).

    Attributes:
        folder: the export folder.
        unet, text_encoder, vae_encoder, vae_decoder: the fp32 torch modules (``vae_encoder`` returns moments).
        resolution: (H, W) of the images.
        scaling_factor: the VAE's latent scaling.
    """

    folder: Path
    unet: nn.Module
    text_encoder: nn.Module
    vae_encoder: nn.Module
    vae_decoder: nn.Module
    resolution: tuple[int, int]
    scaling_factor: float
    options: dict[str, Any] = field(default_factory=dict)


def export_tiny_pipeline(
    folder: str | Path,
    *,
    layout: Layout = "diffusers",
    dtype: Literal["fp32", "fp16"] = "fp32",
    batch: int | None = None,
    scalar_timestep: bool = False,
    float_timestep: bool | None = None,
    ids_dtype: torch.dtype | None = None,
    multiview: bool = False,
    frames: int = 4,
    num_frames_input: bool = False,
    orthogonal_vae: bool = False,
    resolution: int = 64,
    max_length: int = 77,
    pad_token: str = "<|endoftext|>",
    scaling_factor: float = 0.18215,
    prediction_type: str = "epsilon",
    seed: int = 0,
) -> TinyPipeline:
    """Export a tiny Stable Diffusion (or MVDream) pipeline with the real layouts' names, dtypes and axes.

    Args:
        folder: created; its components as in the module docstring.
        layout: "diffusers" (``weights.pb``, ``latent_sample`` sampled in the graph, int32 ids, float timestep)
            or "optimum" (``model.onnx_data``, ``latent_parameters``, int64 ids, int64 timestep).
        dtype: "fp16" exports the UNet, VAE and text encoder in half precision (inputs and outputs too).
        batch: None for a dynamic batch axis, or the one static batch size of every model.
        scalar_timestep: the UNet takes one timestep () for the whole batch.
        float_timestep, ids_dtype: override the layout's timestep and id dtypes.
        multiview: add MVDream's ``camera`` input (and multi-view attention over ``frames`` views).
        num_frames_input: with ``multiview``, also take a ``num_frames`` int64 scalar input.
        orthogonal_vae: a VAE at full resolution whose decoder exactly inverts its encoder.
        resolution: image size (latents are resolution / 8, or the same with ``orthogonal_vae``).
        max_length, pad_token: the tokenizer's sequence length and pad token.
        scaling_factor: written to the VAE config (optimum) or left at the SD default (diffusers, no config).
        prediction_type: written to the scheduler config.
        seed: weight seed.
    """
    folder = Path(folder)
    if layout not in LAYOUTS:
        raise ValueError(f"layout is {layout!r}; use one of {LAYOUTS}")
    folder.mkdir(parents=True, exist_ok=True)
    tokenizer = load_clip_tokenizer(
        write_tiny_clip_tokenizer(folder / "tokenizer", max_length=max_length, pad_token=pad_token)
    )
    text_encoder = TinyTextEncoder(tokenizer.vocab_size, max_length=max_length, seed=seed).eval()
    unet = TinyUNet(camera=multiview, frames=frames if multiview else 1, seed=seed + 1).eval()
    if orthogonal_vae:
        vae_encoder: nn.Module = OrthogonalEncoder(seed=seed + 2)
        vae_decoder: nn.Module = OrthogonalDecoder(vae_encoder)
        latent = resolution
    else:
        vae_encoder, vae_decoder = TinyVAEEncoder(seed=seed + 2), TinyVAEDecoder(seed=seed + 3)
        latent = resolution // 8
    vae_encoder.eval(), vae_decoder.eval()

    half = dtype == "fp16"
    fdt = torch.float16 if half else torch.float32
    ids_dtype = ids_dtype or (torch.int32 if layout == "diffusers" else torch.int64)
    float_timestep = (layout == "diffusers") if float_timestep is None else float_timestep
    b = batch or (frames if multiview else 2)
    dyn = batch is None

    def axes(**named: dict[int, str]) -> dict[str, dict[int, str]]:
        return {k: v for k, v in named.items()} if dyn else {}

    def cast(m: nn.Module) -> nn.Module:
        import copy

        return copy.deepcopy(m).to(fdt) if half else m

    ids = tokenizer([""] * b).to(ids_dtype)
    export_module(
        cast(text_encoder),
        [ids],
        folder / "text_encoder" / "model.onnx",
        input_names=["input_ids"],
        output_names=["last_hidden_state", "pooler_output"],
        dynamic_axes=axes(input_ids={0: "batch"}),
    )
    t_dtype = fdt if float_timestep else torch.int64
    timestep = torch.tensor(500, dtype=t_dtype) if scalar_timestep else torch.full((b,), 500, dtype=t_dtype)
    unet_args: list[Tensor] = [
        torch.randn(b, 4, latent, latent).to(fdt),
        timestep,
        torch.randn(b, max_length, 32).to(fdt),
    ]
    unet_inputs = ["sample", "timestep", "encoder_hidden_states"]
    unet_axes = {"sample": {0: "batch", 2: "height", 3: "width"}, "encoder_hidden_states": {0: "batch"}}
    if not scalar_timestep:
        unet_axes["timestep"] = {0: "batch"}
    unet_module: nn.Module = cast(unet)
    if multiview:
        unet_args.append(torch.randn(b, 16).to(fdt))
        unet_inputs.append("camera")
        unet_axes["camera"] = {0: "batch"}
        if num_frames_input:
            unet_module = NumFramesUNet(unet_module)
            unet_args.append(torch.tensor(frames, dtype=torch.int64))
            unet_inputs.append("num_frames")
    export_module(
        unet_module,
        unet_args,
        folder / "unet" / "model.onnx",
        input_names=unet_inputs,
        output_names=["out_sample"],
        dynamic_axes=unet_axes if dyn else {},
        external_data=EXTERNAL_DATA[layout],
    )
    encoder_module = SampledEncoder(cast(vae_encoder)) if layout == "diffusers" else cast(vae_encoder)
    export_module(
        encoder_module,
        [torch.rand(b, 3, resolution, resolution).to(fdt) * 2 - 1],
        folder / "vae_encoder" / "model.onnx",
        input_names=["sample"],
        output_names=["latent_sample" if layout == "diffusers" else "latent_parameters"],
        dynamic_axes=axes(sample={0: "batch", 2: "height", 3: "width"}),
    )
    export_module(
        cast(vae_decoder),
        [torch.randn(b, 4, latent, latent).to(fdt)],
        folder / "vae_decoder" / "model.onnx",
        input_names=["latent_sample"],
        output_names=["sample"],
        dynamic_axes=axes(latent_sample={0: "batch", 2: "height", 3: "width"}),
    )
    scheduler = {"_class_name": "DDIMScheduler", **STABLE_DIFFUSION_SCHEDULE, "prediction_type": prediction_type}
    _write_json(folder / "scheduler" / "scheduler_config.json", scheduler)
    index = {
        "_class_name": "MVDreamPipeline" if multiview else "OnnxStableDiffusionPipeline",
        "text_encoder": ["onnxruntime", "OnnxRuntimeModel"],
        "unet": ["onnxruntime", "OnnxRuntimeModel"],
        "vae_encoder": ["onnxruntime", "OnnxRuntimeModel"],
        "vae_decoder": ["onnxruntime", "OnnxRuntimeModel"],
        "tokenizer": ["transformers", "CLIPTokenizer"],
        "scheduler": ["diffusers", "DDIMScheduler"],
    }
    _write_json(folder / "model_index.json", index)
    if layout == "optimum":
        vae_config = {"scaling_factor": scaling_factor, "sample_size": resolution, "latent_channels": 4}
        _write_json(folder / "vae_encoder" / "config.json", vae_config)
        _write_json(folder / "vae_decoder" / "config.json", vae_config)
        _write_json(folder / "unet" / "config.json", {"sample_size": latent, "in_channels": 4})
    elif scaling_factor != 0.18215:
        raise ValueError("the diffusers layout carries no VAE config; keep scaling_factor at 0.18215")
    options = dict(layout=layout, dtype=dtype, batch=batch, scalar_timestep=scalar_timestep, multiview=multiview)
    return TinyPipeline(
        folder, unet, text_encoder, vae_encoder, vae_decoder, (resolution, resolution), scaling_factor, options
    )


def _write_json(path: Path, data: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2), encoding="utf-8")
