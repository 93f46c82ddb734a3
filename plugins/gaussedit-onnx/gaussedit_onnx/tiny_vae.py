"""``vae_gradient = "tiny"``: a TAESD-style tiny encoder for a cheap image gradient, loaded or distilled.

SD's VAE encoder costs ~1 TFLOP per 512² image forward and as much again for the backward SDS needs, on a CPU
most of an iteration. TAESD (Ollin Boer Bohan, madebyollin/taesd) showed that a few 64-channel conv blocks map
images to the same latent space at ~1/100 of the cost. :class:`TinyEncoder` is that architecture:

    conv(3, w), Block, [conv(w, w, stride 2, no bias), Block x 3] x 3, conv(w, c)

with ``Block(x) = relu(conv(relu(conv(relu(conv(x))))) + x)`` (3 x 3 convs, padding 1). It takes images in
[-1, 1] (mapped to TAESD's [0, 1] inside) and returns **scaled** latents, ``(mean - shift) * scaling`` of the
real encoder, as TAESD and diffusers' ``AutoencoderTiny`` do.

Where the tiny encoder comes from (model parameter ``tiny_encoder``):

* a ``.safetensors`` file or a folder holding one: TAESD's ``taesd_encoder`` weights (keys ``0.weight``,
  ``1.conv.0.weight``, ...) or diffusers' ``AutoencoderTiny`` ``diffusion_pytorch_model.safetensors`` (keys
  ``encoder.layers.0.weight``, ...; the decoder's are ignored); the width and latent channels are read from the
  weights;
* an ONNX graph (a ``.onnx`` file or a folder with ``model.onnx``): input ``sample`` (B, 3, H, W) in [-1, 1]
  -> first output (B, c, H/8, W/8) scaled latents, evaluated by the torch twin for gradients;
* ``""`` (default): **distilled** from the model's own VAE encoder on renders of the scene at the start of the
  run (:func:`distill_tiny_encoder`; the engine calls :meth:`TinyCodec.adapt_to_scene`), cached by the
  export's fingerprint, the scene key and the options in ``$GAUSSEDIT_CACHE_DIR/tiny_encoders/``.

Agreement with the real encoder is measured on held-out renders and reported (:class:`TinyAgreement`): the
latent error ``||t(x) - E(x)|| / ||E(x)||`` and the cosine between the tiny encoder's image gradient ``J_tᵀ g``
and the exact one ``J_Eᵀ g`` (the twin) for a seeded latent gradient g.

``tiny_values = "tiny"`` (default) feeds the UNet the tiny encoder's latents; ``"exact"`` feeds it the real
encoder's (one onnxruntime forward more) and takes only the gradient from the tiny one (a straight-through
estimate: ``E(x) + t(x) - sg(t(x))``).
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from gaussedit.errors import ConfigError

logger = logging.getLogger(__name__)

TINY_CACHE = "tiny_encoders"
"""Subfolder of the cache directory holding distilled tiny encoders."""


def _conv(n_in: int, n_out: int, **kwargs: Any) -> nn.Conv2d:
    return nn.Conv2d(n_in, n_out, 3, padding=1, **kwargs)


class Block(nn.Module):
    """TAESD's residual block: three 3 x 3 convs with ReLUs, an identity skip, a final ReLU."""

    def __init__(self, width: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(_conv(width, width), nn.ReLU(), _conv(width, width), nn.ReLU(), _conv(width, width))
        self.skip = nn.Identity()
        self.fuse = nn.ReLU()

    def forward(self, x: Tensor) -> Tensor:
        return self.fuse(self.conv(x) + self.skip(x))


class TinyEncoder(nn.Module):
    """TAESD's encoder: (B, 3, H, W) in [-1, 1] -> (B, c, H/8, W/8) scaled latents (see the module docstring).

    Args:
        latent_channels: c (4 for SD 1.x/2.x).
        width: channels of every block (TAESD: 64).
        linear: add a linear path, a 1 x 1 conv of the 8 x 8-averaged image (``linear``; a distilled encoder
            starts from the least-squares fit of it to the real latents, SD's well-known near-linear relation
            between latents and colour, and its blocks learn the rest). TAESD's own weights have none.
    """

    def __init__(self, latent_channels: int = 4, width: int = 64, linear: bool = False) -> None:
        super().__init__()
        layers: list[nn.Module] = [_conv(3, width), Block(width)]
        for _ in range(3):
            layers += [_conv(width, width, stride=2, bias=False), Block(width), Block(width), Block(width)]
        layers.append(_conv(width, latent_channels))
        self.layers = nn.Sequential(*layers)
        self.linear = nn.Conv2d(3, latent_channels, 1) if linear else None
        self.latent_channels, self.width = latent_channels, width

    def forward(self, sample: Tensor) -> Tensor:
        x = sample.add(1.0).mul(0.5)
        out = self.layers(x)
        if self.linear is not None:
            out = out + self.linear(F.avg_pool2d(x, 8))
        return out


def _tiny_state_dict(tensors: dict[str, Tensor], source: str) -> dict[str, Tensor]:
    """TAESD or AutoencoderTiny encoder keys -> :class:`TinyEncoder` keys (``layers.*``)."""
    for prefix in ("encoder.layers.", "layers.", ""):
        picked = {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix) and k[len(prefix):][:1].isdigit()}
        if "0.weight" in picked:
            return {f"layers.{k}": v for k, v in picked.items()}
    raise ConfigError(
        f"{source} holds no TAESD encoder weights (expected keys like '0.weight', '1.conv.0.weight' or "
        "'encoder.layers.0.weight'); pass TAESD's taesd_encoder.safetensors or diffusers' AutoencoderTiny weights"
    )


def load_tiny_encoder(path: str | Path) -> nn.Module:
    """A tiny encoder from ``path`` (safetensors or ONNX, see the module docstring), in eval mode, no grad on
    its weights.

    Raises:
        ConfigError: nothing usable at ``path``, or weights of another shape.
    """
    path = Path(path).expanduser()
    if path.is_dir():
        candidates = [path / "model.onnx", path / "diffusion_pytorch_model.safetensors",
                      path / "taesd_encoder.safetensors", *sorted(path.glob("*.safetensors"))]  # fmt: skip
        found = next((c for c in candidates if c.is_file()), None)
        if found is None:
            raise ConfigError(f"tiny_encoder {path} has no model.onnx or .safetensors file; see docs/models.md")
        path = found
    if not path.is_file():
        raise ConfigError(f"tiny_encoder {path} does not exist; give a TAESD .safetensors or ONNX file, or '' to distil")
    if path.suffix == ".onnx":
        from gaussedit_onnx.graph import load_model
        from gaussedit_onnx.twin import OnnxTwin

        twin = OnnxTwin(load_model(path, label=path.name), name=f"tiny encoder {path.name}")
        if "sample" not in twin.input_names:
            raise ConfigError(f"tiny encoder {path} takes {twin.input_names}; expected one input 'sample' (B, 3, H, W)")
        return _TwinTiny(twin).eval()
    if path.suffix != ".safetensors":
        raise ConfigError(f"tiny_encoder {path}: use a .safetensors or .onnx file (no pickles are loaded)")
    from safetensors.torch import load_file

    state = _tiny_state_dict(load_file(str(path)), str(path))
    if "layers.14.weight" not in state:
        raise ConfigError(f"{path}: the TAESD encoder has 15 layers; this file's encoder has another shape")
    module = TinyEncoder(latent_channels=state["layers.14.weight"].shape[0], width=state["layers.0.weight"].shape[0])
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise ConfigError(f"{path}: weights do not fit TAESD's encoder ({str(exc).splitlines()[0]})") from None
    return module.eval().requires_grad_(False)


class _TwinTiny(nn.Module):
    def __init__(self, twin: nn.Module) -> None:
        super().__init__()
        self.twin = twin

    def forward(self, sample: Tensor) -> Tensor:
        return self.twin(sample=sample)[0]


@dataclass
class DistillOptions:
    """How a tiny encoder is distilled from the real one.

    Attributes:
        steps: Adam steps. width: channels of the student (TAESD: 64; 32 is 4x cheaper).
        crop: side of the square training crops (pixels, a multiple of 8). batch: crops per step.
        crops: distinct crops the teacher encodes (its cost: one real-encoder call per crop).
        lr: Adam's learning rate. seed: crops and initial weights.
        linear: start from the least-squares linear map of 8 x 8-averaged colour to the real latents, the
            blocks' last conv at zero (:class:`TinyEncoder`'s ``linear``).
    """

    steps: int = 400
    width: int = 32
    crop: int = 64
    batch: int = 8
    crops: int = 96
    lr: float = 2e-3
    seed: int = 0
    linear: bool = True

    def __post_init__(self) -> None:
        if self.crop % 8 or self.crop < 16:
            raise ConfigError(f"tiny_distill crop is {self.crop}; use a multiple of 8, at least 16")
        if min(self.steps, self.width, self.batch, self.crops) < 1 or not self.lr > 0:
            raise ConfigError("tiny_distill steps, width, batch and crops must be positive, and lr > 0")


@dataclass
class TinyAgreement:
    """The tiny encoder against the real one on held-out images (see the module docstring)."""

    latent_error: float
    gradient_cosine: float | None
    images: int
    size: tuple[int, int]
    distill_seconds: float | None = None
    cached: bool = False


def random_crops(images: Tensor, count: int, size: int, generator: torch.Generator) -> Tensor:
    """``count`` seeded (size x size) crops of (N, 3, H, W) images, each from a random image, half flipped."""
    n, _, h, w = images.shape
    size = min(size, h - h % 8, w - w % 8)
    idx = torch.randint(0, n, (count,), generator=generator)
    ys = torch.randint(0, h - size + 1, (count,), generator=generator)
    xs = torch.randint(0, w - size + 1, (count,), generator=generator)
    flips = torch.rand(count, generator=generator) < 0.5
    out = torch.stack([images[i, :, y : y + size, x : x + size] for i, y, x in zip(idx.tolist(), ys.tolist(), xs.tolist())])
    out[flips] = out[flips].flip(-1)
    return out


def distill_tiny_encoder(
    teacher: Callable[[Tensor], Tensor], images: Tensor, latent_channels: int, options: DistillOptions
) -> TinyEncoder:
    """A :class:`TinyEncoder` trained to reproduce ``teacher`` (images in [-1, 1] -> scaled latents, no grad) on
    seeded crops of ``images`` (N, 3, H, W) in [-1, 1]: L2 on the latents plus an L2 on their 2x-downsampled
    means (the low frequencies SDS is most sensitive to). Deterministic for a seed on CPU."""
    g = torch.Generator().manual_seed(options.seed)
    crops = random_crops(images, options.crops, options.crop, g)
    with torch.no_grad():
        targets = torch.cat([teacher(crops[i : i + 8]) for i in range(0, len(crops), 8)])
    torch.manual_seed(options.seed)  # nn.Conv2d's own initialisation, seeded
    student = TinyEncoder(latent_channels, options.width, linear=options.linear)
    if student.linear is not None:
        _fit_linear(student, crops, targets)
    optimizer = torch.optim.Adam(student.parameters(), lr=options.lr)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, options.steps)
    for _ in range(options.steps):
        pick = torch.randint(0, len(crops), (options.batch,), generator=g)
        pred, target = student(crops[pick]), targets[pick]
        loss = F.mse_loss(pred, target) + F.mse_loss(F.avg_pool2d(pred, 2), F.avg_pool2d(target, 2))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
    return student.eval().requires_grad_(False)


def _fit_linear(student: TinyEncoder, crops: Tensor, targets: Tensor) -> None:
    """The linear path set to the least-squares map of averaged colour to the targets; the blocks' output at 0."""
    pooled = F.avg_pool2d(crops.add(1.0).mul(0.5), 8)  # (N, 3, h, w), as the forward computes it
    n = pooled.shape[0] * pooled.shape[2] * pooled.shape[3]
    design = torch.cat([pooled.permute(0, 2, 3, 1).reshape(n, 3), torch.ones(n, 1)], dim=1).double()
    wanted = targets.permute(0, 2, 3, 1).reshape(n, -1).double()
    solution = torch.linalg.lstsq(design, wanted).solution.float()  # (4, c): 3 colour weights and a bias
    with torch.no_grad():
        student.linear.weight.copy_(solution[:3].T.reshape(student.linear.weight.shape))
        student.linear.bias.copy_(solution[3])
        last = student.layers[-1]
        last.weight.zero_()
        last.bias.zero_()


def measure_tiny_agreement(
    tiny: nn.Module, teacher: Callable[[Tensor], Tensor], exact: Callable[[Tensor], Tensor] | None, images: Tensor,
    seed: int = 1,
) -> TinyAgreement:
    """Latent error on ``images`` and, with ``exact`` (a differentiable real encoder giving scaled latents), the
    cosine of the two image gradients for a seeded latent gradient g (see :class:`TinyAgreement`)."""
    with torch.no_grad():
        t, e = tiny(images), teacher(images)
    error = float((t - e).norm() / e.norm().clamp_min(1e-12))
    cosine = None
    if exact is not None:
        g = torch.randn(e.shape, generator=torch.Generator().manual_seed(seed))
        grads = []
        for fn in (tiny, exact):
            x = images.clone().requires_grad_(True)
            (fn(x) * g).sum().backward()
            grads.append(x.grad.flatten())
        cosine = float(F.cosine_similarity(grads[0], grads[1], dim=0))
    return TinyAgreement(error, cosine, int(images.shape[0]), (int(images.shape[2]), int(images.shape[3])))


class TinyCodec:
    """An :class:`~gaussedit.protocols.ImageCodec` whose encoder is a tiny one (decoder: the model's own).

    Args:
        tiny: a loaded tiny encoder (scaled latents), or None: distilled by :meth:`adapt_to_scene`.
        teacher: the real encoder, images in [-1, 1] -> scaled latents, no grad (onnxruntime).
        exact: the real encoder with gradients (the twin; for the agreement figure), or None.
        decoder: scaled latents -> images, as the model's codec decodes.
        latent_channels: c.
        fingerprint: the export's, for the cache key.
        options: distillation options; values: "tiny" or "exact" (see the module docstring).
        cache_root: the cache folder (default ``gaussedit.concepts.cache.cache_dir()``).

    Attributes:
        agreement: the last :class:`TinyAgreement` measured (None before).
    """

    def __init__(
        self,
        tiny: nn.Module | None,
        *,
        teacher: Callable[[Tensor], Tensor],
        exact: Callable[[], Callable[[Tensor], Tensor]] | None,
        decoder: Callable[[Tensor], Tensor],
        latent_channels: int,
        fingerprint: str,
        options: DistillOptions,
        values: str = "tiny",
        cache_root: Path | None = None,
    ) -> None:
        self.tiny, self.teacher, self.exact_factory, self.decoder = tiny, teacher, exact, decoder
        self.latent_channels, self.fingerprint, self.options, self.values = latent_channels, fingerprint, options, values
        self.cache_root = cache_root
        self.agreement: TinyAgreement | None = None

    # --------------------------------------------------------------------------------------- adaptation
    def cache_key(self, scene_key: str) -> str:
        text = json.dumps({"export": self.fingerprint, "scene": scene_key, "options": asdict(self.options)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:20]

    def adapt_to_scene(self, images: Tensor, scene_key: str) -> dict[str, Any]:
        """Distil the tiny encoder on ``images`` (N, 3, H, W) in [-1, 1] (renders of the scene at the model's
        resolution), or load it from the cache; measure its agreement on the held-out last image. A tiny encoder
        loaded from a file is only measured. Returns the figures for the report."""
        held_out, train = images[-1:], images[:-1] if images.shape[0] > 1 else images
        cached = False
        seconds: float | None = None
        if self.tiny is None or getattr(self, "_distilled_for", None) not in (None, scene_key):
            from safetensors.torch import load_file, save

            from gaussedit.concepts.cache import cache_dir
            from gaussedit.io.atomic import atomic_write

            path = (self.cache_root or cache_dir()) / TINY_CACHE / f"{self.cache_key(scene_key)}.safetensors"
            if path.is_file():
                state = load_file(str(path))
                tiny = TinyEncoder(self.latent_channels, self.options.width, linear="linear.weight" in state)
                tiny.load_state_dict(state)
                self.tiny, cached = tiny.eval().requires_grad_(False), True
            else:
                start = time.perf_counter()
                self.tiny = distill_tiny_encoder(self.teacher, train, self.latent_channels, self.options)
                seconds = round(time.perf_counter() - start, 1)
                path.parent.mkdir(parents=True, exist_ok=True)
                state = {k: v.contiguous() for k, v in self.tiny.state_dict().items()}
                with atomic_write(path) as f:
                    f.write(save(state, metadata={"export": self.fingerprint, "scene": scene_key}))
            self._distilled_for = scene_key
        exact = self.exact_factory() if self.exact_factory is not None else None
        probe = F.interpolate(held_out, size=(128, 128), mode="bilinear", antialias=True, align_corners=False)
        agreement = measure_tiny_agreement(self.tiny, self.teacher, exact, probe)
        agreement.distill_seconds, agreement.cached = seconds, cached
        self.agreement = agreement
        logger.info(
            "tiny encoder: latent error %.3f, image-gradient cosine vs the exact encoder %s (%s)",
            agreement.latent_error, "n/a" if agreement.gradient_cosine is None else f"{agreement.gradient_cosine:.3f}",
            "cached" if cached else (f"distilled in {seconds:.0f} s" if seconds is not None else "loaded"),
        )  # fmt: skip
        return asdict(agreement)

    # --------------------------------------------------------------------------------------- codec
    def encode(self, images: Tensor) -> Tensor:
        """(B, 3, H, W) in [-1, 1] -> (B, c, h, w) scaled latents, differentiable through the tiny encoder."""
        if self.tiny is None:
            logger.warning("tiny encoder not adapted to a scene yet: distilling on the %d images of this call",
                           images.shape[0])  # fmt: skip
            self.adapt_to_scene(images.detach(), "first-call")
        latents = self.tiny(images)
        if self.values == "exact":
            with torch.no_grad():
                real = self.teacher(images.detach())
            latents = real + latents - latents.detach()
        return latents

    def decode(self, latents: Tensor) -> Tensor:
        """(B, c, h, w) scaled latents -> (B, 3, H, W) in [-1, 1] (the model's decoder)."""
        return self.decoder(latents)
