"""Find and check the files of an ONNX export folder (diffusers' conversion script or optimum's exporter).

Both layouts are accepted; which one a folder is follows from its VAE encoder's output (``latent_sample``:
diffusers, sampled in the graph; ``latent_parameters``: optimum, mean and log-variance). Everything a model
needs is checked before any weights are loaded, and a missing piece is one ConfigError that names it and lists the
accepted layouts (:data:`ACCEPTED_LAYOUTS`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from gaussedit.errors import ConfigError
from gaussedit.models.files import read_json_object

logger = logging.getLogger(__name__)

MODEL_FOLDERS = ("text_encoder", "unet", "vae_encoder", "vae_decoder")
"""Model sub-folders, each with a ``model.onnx``."""

ACCEPTED_LAYOUTS = (
    "accepted layouts: diffusers ONNX (text_encoder/, unet/ with model.onnx + weights.pb, vae_encoder/ -> "
    "latent_sample, vae_decoder/, tokenizer/, scheduler/, model_index.json) or optimum (the same folders with "
    "model.onnx + model.onnx_data, vae_encoder/ -> latent_parameters); see docs/models.md"
)


@dataclass
class ExportFolder:
    """The checked files of one export.

    Attributes:
        root: the folder.
        models: model folder name -> its ``model.onnx``.
        tokenizer: the ``tokenizer/`` folder.
        scheduler: ``scheduler/scheduler_config.json`` as a dict ({} when absent).
        vae_config: the VAE's ``config.json`` (optimum; {} when absent).
        unet_config: the UNet's ``config.json`` ({} when absent).
        index: ``model_index.json`` ({} when absent).
    """

    root: Path
    models: dict[str, Path]
    tokenizer: Path
    scheduler: dict[str, Any] = field(default_factory=dict)
    vae_config: dict[str, Any] = field(default_factory=dict)
    unet_config: dict[str, Any] = field(default_factory=dict)
    index: dict[str, Any] = field(default_factory=dict)

    def label(self, name: str) -> str:
        """``unet/model.onnx`` style label for messages."""
        return f"{self.models[name].parent.name}/{self.models[name].name}"


def check_external_data(model_path: Path) -> None:
    """Every external-data file a ``model.onnx`` refers to exists beside it (reads the graph, not the weights)."""
    import onnx

    try:
        model = onnx.load(str(model_path), load_external_data=False)
    except Exception as exc:  # protobuf decode errors have many types
        raise ConfigError(f"{model_path} is not a readable ONNX model ({type(exc).__name__}); re-export it") from None
    locations = set()
    for tensor in model.graph.initializer:
        if tensor.data_location == onnx.TensorProto.EXTERNAL:
            locations.update(e.value for e in tensor.external_data if e.key == "location")
    for location in sorted(locations):
        if not (model_path.parent / location).is_file():
            raise ConfigError(
                f"{model_path.parent.name}/{model_path.name} stores its weights in {location}, which is missing "
                f"from {model_path.parent}; copy the whole export folder"
            )


def find_export(path: str | Path, *, what: str = "model") -> ExportFolder:
    """Check an export folder and return its files.

    Raises:
        ConfigError: the folder or one of its parts is missing (the message lists :data:`ACCEPTED_LAYOUTS`).
    """
    if not str(path).strip():
        raise ConfigError(
            f"{what}: path is not set; point model_params.path at an ONNX export folder ({ACCEPTED_LAYOUTS})"
        )
    root = Path(path).expanduser()
    if not root.is_dir():
        raise ConfigError(f"{what}: {root} is not a folder; point path at an ONNX export folder ({ACCEPTED_LAYOUTS})")
    models = {}
    for name in MODEL_FOLDERS:
        file = root / name / "model.onnx"
        if not file.is_file():
            raise ConfigError(f"{what}: {root} is missing {name}/model.onnx; {ACCEPTED_LAYOUTS}")
        check_external_data(file)
        models[name] = file
    tokenizer = root / "tokenizer"
    has_bpe = (tokenizer / "vocab.json").is_file() and (tokenizer / "merges.txt").is_file()
    if not (has_bpe or (tokenizer / "tokenizer.json").is_file()):
        raise ConfigError(
            f"{what}: {root} is missing tokenizer/vocab.json + tokenizer/merges.txt (or tokenizer/tokenizer.json); "
            f"{ACCEPTED_LAYOUTS}"
        )
    scheduler = read_json_object(root / "scheduler" / "scheduler_config.json", missing_ok=True)
    if not scheduler:
        logger.warning("%s has no scheduler/scheduler_config.json: using Stable Diffusion's training schedule", root)
    vae_config = read_json_object(root / "vae_decoder" / "config.json", missing_ok=True)
    vae_config = vae_config or read_json_object(root / "vae_encoder" / "config.json", missing_ok=True)
    return ExportFolder(
        root=root,
        models=models,
        tokenizer=tokenizer,
        scheduler=scheduler,
        vae_config=vae_config,
        unet_config=read_json_object(root / "unet" / "config.json", missing_ok=True),
        index=read_json_object(root / "model_index.json", missing_ok=True),
    )
