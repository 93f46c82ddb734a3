"""Learning a concept token from reference images: Custom Diffusion (Kumari et al. 2023) on any model.

The model supplies its differentiable pieces (:meth:`ConceptSupport.training_parts
<gaussedit.protocols.ConceptSupport.training_parts>`): text encoding with a replaceable token-embedding table,
ε-prediction with replaceable cross-attention K/V weights, and image encoding (no gradient). Each step:

1. draw ``batch_size`` reference images (with replacement), a random square crop of ``crop_scale`` of the shorter
   side and a horizontal flip with probability 1/2, resized to the model resolution (optional masks follow the
   same crop and flip);
2. encode them (the VAE runs without gradient), draw t ~ U{0, ..., T − 1} and ε ~ N(0, I), noise to x_t;
3. condition on ``prompt`` ("photo of a TOKEN CATEGORY" -> "photo of a <v1> horse") through the table
   [base rows; learned row];
4. loss = mean over pixels (masked: mask-weighted) of (ε̂ − ε)², plus ``prior_weight`` × the same loss on the
   prior-preservation images with ``prior_prompt`` ("photo of a horse"), when given;
5. one Adam step on the token row (``lr``) and, with ``train_kv``, on the ``attn2.to_k`` / ``attn2.to_v`` weights
   (``kv_lr``).

The row starts from the category word's own embedding. Every random draw comes from one generator seeded with
``seed``, so the same inputs and seed give the same concept, byte for byte (on one machine).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from gaussedit.concepts.concept import DEFAULT_TOKEN, Concept, ConceptTrainingParts
from gaussedit.errors import ConfigError
from gaussedit.protocols import DiffusionModel
from gaussedit.samplers.schedule import NoiseSchedule

logger = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".webp", ".bmp")


@dataclass
class LearnConfig:
    """Parameters of :func:`learn_concept` (the paper: 250 steps).

    Attributes:
        token: the added token ("<v1>").
        steps: optimisation steps.
        batch_size: images per step.
        lr: Adam learning rate of the token's embedding row.
        kv_lr: Adam learning rate of the cross-attention K/V weights.
        train_kv: fine-tune the K/V weights too (Custom Diffusion); false learns the token alone.
        prompt: training prompt; TOKEN and CATEGORY are replaced.
        prior_prompt: prompt of the prior-preservation images.
        prior_weight: weight of their loss.
        crop_scale: (lo, hi) fraction of the shorter image side of the random square crop.
        flip: random horizontal flips.
        seed: the only source of randomness.
    """

    token: str = DEFAULT_TOKEN
    steps: int = 250
    batch_size: int = 1
    lr: float = 5e-3
    kv_lr: float = 1e-5
    train_kv: bool = True
    prompt: str = "photo of a TOKEN CATEGORY"
    prior_prompt: str = "photo of a CATEGORY"
    prior_weight: float = 1.0
    crop_scale: tuple[float, float] = (0.8, 1.0)
    flip: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        from gaussedit.config.validate import check_finite

        check_finite(dataclasses.asdict(self), "learning")
        if self.steps < 1 or self.batch_size < 1:
            raise ConfigError(f"steps ({self.steps}) and batch size ({self.batch_size}) must be at least 1")
        lo, hi = self.crop_scale
        if not 0.0 < lo <= hi <= 1.0:
            raise ConfigError(f"crop_scale is {self.crop_scale}; use 0 < lo <= hi <= 1")
        if self.lr <= 0 or self.kv_lr < 0 or self.prior_weight < 0:
            raise ConfigError("lr must be positive, kv_lr and prior_weight non-negative")
        if "TOKEN" not in self.prompt:
            raise ConfigError(f"prompt {self.prompt!r} has no TOKEN placeholder; e.g. 'photo of a TOKEN CATEGORY'")


# ---------------------------------------------------------------------------------------------- images
def load_image(path: Path, *, mode: str = "RGB") -> Tensor:
    """(C, H, W) float32 in [0, 1] (C = 3 for "RGB", 1 for "L") from an image file, channel first as the learning
    loop crops them (:func:`gaussedit.io.images.load_image`)."""
    from gaussedit.io.images import load_image as read_image

    return read_image(path, mode=mode).permute(2, 0, 1).contiguous()


def image_files(folder: str | Path, what: str = "images") -> list[Path]:
    """The image files of a folder (or one file), sorted by name.

    Raises:
        ConfigError: no such folder, or no image in it.
    """
    folder = Path(folder)
    if folder.is_file():
        return [folder]
    if not folder.is_dir():
        raise ConfigError(f"{what}: {folder} is not a folder or an image file")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not files:
        raise ConfigError(f"{what}: {folder} holds no image ({', '.join(IMAGE_SUFFIXES)})")
    return files


def load_masks(folder: str | Path, images: Sequence[Path]) -> list[Tensor]:
    """One (1, H, W) mask per reference image: the file with the same stem in ``folder``."""
    by_stem = {p.stem: p for p in image_files(folder, "masks")}
    masks = []
    for image in images:
        if image.stem not in by_stem:
            raise ConfigError(f"masks: no mask named {image.stem}.* in {folder} for {image.name}")
        masks.append(load_image(by_stem[image.stem], mode="L"))
    return masks


def images_digest(paths: Sequence[Path]) -> str:
    """SHA-256 (16 hex characters) of the files' bytes in order (the cache key of ``edit --image``)."""
    h = hashlib.sha256()
    for path in paths:
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _augment(
    image: Tensor, mask: Tensor | None, size: tuple[int, int], config: LearnConfig, g: torch.Generator
) -> tuple[Tensor, Tensor | None]:
    """Random square crop + flip, resized to ``size`` (H, W): image (3, H, W), mask (1, H, W) or None."""
    _, h, w = image.shape
    u = torch.rand(4, generator=g, dtype=torch.float64).tolist()
    lo, hi = config.crop_scale
    side = max(1, int(round(min(h, w) * (lo + (hi - lo) * u[0]))))
    top = int(u[1] * (h - side + 1)) if h > side else 0
    left = int(u[2] * (w - side + 1)) if w > side else 0
    flip = config.flip and u[3] < 0.5

    def crop(x: Tensor, mode: str) -> Tensor:
        x = x[:, top : top + side, left : left + side]
        if flip:
            x = x.flip(-1)
        antialias = mode == "bilinear"
        return F.interpolate(
            x[None], size=size, mode=mode, antialias=antialias, align_corners=False if antialias else None
        )[0]

    return crop(image, "bilinear"), (crop(mask, "bilinear") if mask is not None else None)


# ---------------------------------------------------------------------------------------------- learning
def _expand(template: str, token: str, category: str) -> str:
    return " ".join(template.replace("TOKEN", token).replace("CATEGORY", category).split())


def learn_concept(
    model: DiffusionModel,
    images: Sequence[Tensor],
    category: str,
    config: LearnConfig | None = None,
    *,
    masks: Sequence[Tensor] | None = None,
    prior_images: Sequence[Tensor] | None = None,
    progress: bool = False,
    source: str = "",
) -> Concept:
    """Learn ``config.token`` for ``category`` from reference images (see the module docstring).

    Args:
        model: a model with concept support (``model.concepts``).
        images: (3, H, W) float images in [0, 1], any sizes.
        category: the category word ("horse"); the row starts from its embedding.
        config: the parameters.
        masks: optional (1, H, W) masks in [0, 1], one per image: the loss counts only where they are set.
        prior_images: optional prior-preservation images of the category.
        progress: show a rich progress bar on a terminal.
        source: recorded in the concept's metadata (e.g. the images' digest).

    Raises:
        ConfigError: the model takes no concepts, no images, a mask count that does not match, an empty category.
    """
    config = config or LearnConfig()
    if model.concepts is None:
        raise ConfigError(f"model {model.name!r} cannot learn concept tokens; use sd-onnx, a torch-module model or "
                          "mock-concept")  # fmt: skip
    if not images:
        raise ConfigError("no reference images given")
    if masks is not None and len(masks) != len(images):
        raise ConfigError(f"{len(masks)} masks for {len(images)} images; give one mask per image")
    category = category.strip()
    if not category:
        raise ConfigError("no category given: pass --category WORD (e.g. --category horse)")
    parts: ConceptTrainingParts = model.concepts.training_parts(model, config.token, 1)
    g = torch.Generator().manual_seed(config.seed)
    schedule = NoiseSchedule(**parts.schedule)
    row = parts.init_rows(category).detach().clone().to(torch.float32).requires_grad_(True)
    weights = {k: v.detach().clone().requires_grad_(config.train_kv) for k, v in parts.attention.items()}
    groups = [{"params": [row], "lr": config.lr}]
    if config.train_kv and weights:
        groups.append({"params": list(weights.values()), "lr": config.kv_lr})
    optimizer = torch.optim.Adam(groups)
    prompt = _expand(config.prompt, config.token, category)
    prior_prompt = _expand(config.prior_prompt, config.token, category)
    ids = parts.tokenizer([prompt])
    prior_ids = parts.tokenizer([prior_prompt])
    size = tuple(parts.resolution)

    def denoising_loss(
        batch: list[Tensor], batch_masks: list[Tensor] | None, token_ids: Tensor, table: Tensor
    ) -> Tensor:
        x = parts.encode_images(torch.stack(batch) * 2.0 - 1.0)
        t = torch.randint(0, schedule.num_train_timesteps, (x.shape[0],), generator=g).to(x.device)
        noise = torch.randn(x.shape, generator=g, dtype=x.dtype).to(x.device)
        noisy = schedule.add_noise(x, noise, t)
        cond = parts.encode_text(token_ids.expand(x.shape[0], -1), table)
        err = (parts.predict_noise(noisy, t, cond, weights) - noise) ** 2
        if batch_masks is None:
            return err.mean()
        m = F.interpolate(torch.stack(batch_masks), size=err.shape[-2:], mode="bilinear", align_corners=False)
        return (err * m).sum() / (m.sum() * err.shape[1]).clamp_min(1e-8)

    bar = _Progress(config.steps, enabled=progress)
    loss_value = float("nan")
    for step in range(config.steps):
        picks = torch.randint(0, len(images), (config.batch_size,), generator=g).tolist()
        batch, batch_masks = [], [] if masks is not None else None
        for k in picks:
            image, mask = _augment(images[k][:3], masks[k] if masks is not None else None, size, config, g)
            batch.append(image)
            if batch_masks is not None:
                batch_masks.append(mask)
        table = torch.cat([parts.base_table, row])
        loss = denoising_loss(batch, batch_masks, ids, table)
        if prior_images:
            prior_picks = torch.randint(0, len(prior_images), (config.batch_size,), generator=g).tolist()
            prior = [_augment(prior_images[k][:3], None, size, config, g)[0] for k in prior_picks]
            loss = loss + config.prior_weight * denoising_loss(prior, None, prior_ids, table)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        loss_value = float(loss.detach())
        bar.update(step + 1, loss_value)
    bar.close()
    logger.info("learned %s for %r in %d steps (final loss %.4f)", config.token, category, config.steps, loss_value)
    metadata = {
        "steps": str(config.steps), "seed": str(config.seed), "lr": repr(config.lr), "kv_lr": repr(config.kv_lr),
        "train_kv": str(config.train_kv), "prompt": prompt, "images": str(len(images)), "source": source,
        "model": model.name, "final_loss": f"{loss_value:.6g}",
    }  # fmt: skip
    attention = {k: v.detach().clone() for k, v in weights.items()} if config.train_kv else {}
    return Concept(
        token=config.token,
        embedding=row.detach().clone(),
        category=category,
        attention=attention,
        base_model=model.fingerprint,
        metadata=metadata,
    )


class _Progress:
    """A rich progress bar on a terminal, else a log line every 50 steps."""

    def __init__(self, total: int, *, enabled: bool) -> None:
        self.total, self._bar, self._task = total, None, None
        if enabled and sys.stderr.isatty():
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(
                TextColumn("[bold]concept[/bold]"), BarColumn(), MofNCompleteColumn(),
                TextColumn("loss {task.fields[loss]}"), TimeRemainingColumn(), transient=True,
            )  # fmt: skip
            self._task = self._bar.add_task("learn", total=total, loss="-")
            self._bar.start()

    def update(self, done: int, loss: float) -> None:
        if self._bar is not None:
            self._bar.update(self._task, completed=done, loss=f"{loss:.4f}")
        elif done % 50 == 0 or done == self.total:
            logger.info("concept step %d/%d: loss %.4f", done, self.total, loss)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
