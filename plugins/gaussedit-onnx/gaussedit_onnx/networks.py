"""The two graphs SDS calls every iteration, behind gaussedit's protocols: :class:`OnnxTextEncoder` (CLIP token ids
to hidden states) and :class:`OnnxUNet` (noise prediction, in chunks of rows the memory allows). Both are built
by :func:`gaussedit_onnx.models.load_onnx_model` and rebuilt with a concept's overrides by
:mod:`gaussedit_onnx.concepts`."""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch
from torch import Tensor

from gaussedit.cameras.camera import Cameras
from gaussedit.errors import ConfigError
from gaussedit.models.mvdream import CAMERA_DIM, mvdream_camera_from_context
from gaussedit.models.prediction import check_prediction_type, epsilon_from_prediction
from gaussedit.models.tokenizer import ClipTokenizer
from gaussedit_onnx.batching import RowBudget, padded, run_in_batches
from gaussedit_onnx.session import OnnxSession, TensorSpec

logger = logging.getLogger(__name__)


class OnnxTextEncoder:
    """Prompts -> (B, L, D) float32 conditioning with the export's tokenizer and text encoder."""

    def __init__(self, session: OnnxSession, tokenizer: ClipTokenizer) -> None:
        spec = session.require("input_ids", 2, "token ids (B, L)", float_only=False)
        length = spec.shape[1]
        if length is not None and length != tokenizer.max_length:
            tokenizer = tokenizer.with_max_length(length)
        self.session, self.tokenizer, self.batch = session, tokenizer, spec.static_batch
        self.output = session.output("last_hidden_state").name

    def encode(self, texts: list[str]) -> Tensor:
        ids = self.tokenizer(list(texts))

        def run(rows: slice, pad: int) -> Tensor:
            return self.session.run({"input_ids": padded(ids[rows], pad)}, [self.output])[self.output]

        return run_in_batches(len(texts), self.batch, run)


class OnnxUNet:
    """ε-prediction with an onnxruntime UNet (``sample``, ``timestep``, ``encoder_hidden_states`` [, ``camera``,
    ``num_frames``] -> first output), implementing :class:`~gaussedit.protocols.Denoiser`.

    Args:
        session: the UNet session.
        alphas_cumprod: (T,) ᾱ of the training schedule (for v- and x0-prediction exports).
        prediction_type: from the scheduler config.
        camera: MVDream: feed ``camera`` (B, 16) from the cameras and the scene frame in the context.
        frames: views per sample (static batches must hold whole samples).
        azimuth_offset_deg: MVDream camera azimuth offset.
    """

    def __init__(
        self,
        session: OnnxSession,
        *,
        alphas_cumprod: Tensor,
        prediction_type: str = "epsilon",
        camera: bool = False,
        frames: int = 1,
        azimuth_offset_deg: float = 0.0,
        budget: RowBudget | None = None,
    ) -> None:
        self.session = session
        self.budget = budget or RowBudget(session.label)
        self.sample = session.require("sample", 4, "noisy latents (B, 4, h, w)", float_only=True)
        self.timestep = session.require("timestep", (0, 1), "timesteps (B,) or one scalar ()")
        self.hidden = session.require("encoder_hidden_states", 3, "text conditioning (B, L, D)", float_only=True)
        if camera:
            spec = session.require("camera", 2, "MVDream camera (B, 16)", float_only=True)
            if spec.shape[1] not in (None, CAMERA_DIM):
                raise ConfigError(f"{session.label} input 'camera' has width {spec.shape[1]}; MVDream's is 16")
        elif "camera" in session.inputs:
            raise ConfigError(f"{session.label} takes a 'camera' input: this is an MVDream export; use mvdream-onnx")
        self.num_frames: TensorSpec | None = session.inputs.get("num_frames")
        self.batch = self.sample.static_batch
        if self.batch is not None and self.batch % frames:
            raise ConfigError(
                f"{session.label} has a static batch of {self.batch}, not a multiple of frames = {frames}; "
                "re-export with a dynamic batch axis or a multiple of the frames"
            )
        # One timestep for the whole call: a scalar input, or a (1,) vector under a batch that can be larger.
        self.shared_timestep = self.timestep.rank == 0 or (self.timestep.shape[0] == 1 and self.batch != 1)
        self.alphas_cumprod = alphas_cumprod
        self.prediction_type = check_prediction_type(prediction_type)
        self.camera, self.frames, self.azimuth_offset_deg = camera, frames, azimuth_offset_deg
        self.output = session.output("out_sample").name

    def _feeds(self, noisy: Tensor, timesteps: Tensor, conditioning: Tensor, camera: Tensor | None) -> dict[str, Any]:
        if self.shared_timestep:
            t = timesteps[:1].reshape(self.timestep.shape if self.timestep.rank else ())
        else:
            t = timesteps
        feeds: dict[str, Any] = {"sample": noisy, "timestep": t, "encoder_hidden_states": conditioning}
        if camera is not None:
            feeds["camera"] = camera
        if self.num_frames is not None:
            feeds["num_frames"] = np.full(self.num_frames.shape if self.num_frames.rank else (), self.frames)
        return feeds

    def _run(self, noisy: Tensor, timesteps: Tensor, conditioning: Tensor, camera: Tensor | None) -> Tensor:
        def run(rows: slice, pad: int = 0) -> Tensor:
            cam = None if camera is None else padded(camera[rows], pad)
            feeds = self._feeds(
                padded(noisy[rows], pad), padded(timesteps[rows], pad), padded(conditioning[rows], pad), cam
            )
            return self.session.run(feeds, [self.output])[self.output]

        if self.batch is not None:
            return run_in_batches(noisy.shape[0], self.batch, run)
        # A dynamic batch: as many rows per call as the budget allows (frames of one sample stay together).
        groups = noisy.shape[0] // self.frames
        if self.frames > 1 and groups * self.frames == noisy.shape[0]:
            f = self.frames
            return self.budget.run(
                groups, (tuple(noisy.shape[1:]), f), lambda s: run(slice(s.start * f, s.stop * f))
            )
        return self.budget.run(noisy.shape[0], tuple(noisy.shape[1:]), run)

    def predict_noise(
        self,
        noisy: Tensor,
        timesteps: Tensor,
        conditioning: Tensor,
        *,
        cameras: Cameras | None = None,
        context: dict[str, Any] | None = None,
    ) -> Tensor:
        """(B, 4, h, w) ε̂ for (B, 4, h, w) noisy latents at (B,) int64 timesteps (see :class:`Denoiser`)."""
        camera = None
        if self.camera:
            if cameras is None:
                raise ValueError("mvdream-onnx needs the cameras of the batch")
            camera = mvdream_camera_from_context(cameras, context, azimuth_offset_deg=self.azimuth_offset_deg)
        ts = timesteps.cpu()
        if not self.shared_timestep:
            out = self._run(noisy, ts, conditioning, camera)
        else:  # one call per distinct timestep (rows keep their order)
            out = torch.empty(noisy.shape, dtype=torch.float32)
            for value in torch.unique(ts):
                rows = (ts == value).nonzero().flatten()
                cam = None if camera is None else camera[rows]
                out[rows] = self._run(noisy[rows], ts[rows], conditioning[rows], cam)
        out = out.to(noisy.device, noisy.dtype)
        return epsilon_from_prediction(out, noisy, timesteps, self.alphas_cumprod, self.prediction_type)
