"""``gaussedit concept learn``: learn a concept token (V*) from reference images with Custom Diffusion.

The model is the primary guidance model of a pipeline (``--config``, ``--set``), e.g. ``sd-mvdream`` with its
Stable Diffusion path set. Writes one safetensors file (atomically; an existing file only with ``--force``).
Exit codes: 0 done; 2 user error (one line on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from gaussedit.cli.args import finite_float
from gaussedit.edit.concept_setup import primary_model
from gaussedit.errors import GaussEditError

logger = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("concept", help="learn and inspect concept tokens (image prompts)",
                       description="Concept tokens (V*) for image prompts; see docs/concepts.md.")  # fmt: skip
    concept_sub = p.add_subparsers(dest="concept_command", metavar="ACTION", parser_class=type(p))
    concept_sub.required = True
    learn = concept_sub.add_parser(
        "learn",
        help="learn a concept token from reference images (Custom Diffusion)",
        description="Learn a token (default <v1>) for CATEGORY from the images in DIR with the denoising loss of the "
        "pipeline's primary guidance model: the token's embedding row (from the category word) and, unless "
        "--no-kv, the cross-attention K/V weights. Writes a safetensors concept file.",
    )
    learn.add_argument("--images", required=True, metavar="DIR", help="folder of reference images (or one image)")
    learn.add_argument("--category", required=True, metavar="WORD", help='the category word, e.g. "horse"')
    learn.add_argument("--out", "-o", required=True, metavar="FILE", help="concept file to write (.safetensors)")
    learn.add_argument("--config", "-c", default="sd-mvdream", metavar="PIPELINE",
                       help="pipeline whose primary guidance model learns (default sd-mvdream)")  # fmt: skip
    learn.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
                       help="override a pipeline key, e.g. --set guidance.model_params.path=/models/sd15")  # fmt: skip
    learn.add_argument("--token", default="<v1>", help="the added token (default <v1>)")
    learn.add_argument("--steps", type=int, default=250, help="optimisation steps (default 250, as the paper)")
    learn.add_argument("--batch-size", type=int, default=1, help="images per step (default 1)")
    learn.add_argument("--lr", type=finite_float, default=5e-3, help="learning rate of the token row (default 5e-3)")
    learn.add_argument("--kv-lr", type=finite_float, default=1e-5, help="learning rate of the K/V weights (default 1e-5)")
    learn.add_argument("--no-kv", action="store_true", help="learn the token alone, not the K/V weights")
    learn.add_argument("--masks", metavar="DIR", help="masks with the images' names: the loss counts where set")
    learn.add_argument("--prior", metavar="DIR", help="prior-preservation images of the category")
    learn.add_argument("--prior-weight", type=finite_float, default=1.0, help="weight of the prior loss (default 1)")
    learn.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    learn.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    learn.set_defaults(func=run_learn_command)


def learn_config_from_args(args: argparse.Namespace):
    from gaussedit.concepts.learn import LearnConfig

    return LearnConfig(
        token=args.token, steps=args.steps, batch_size=args.batch_size, lr=args.lr, kv_lr=args.kv_lr,
        train_kv=not args.no_kv, prior_weight=args.prior_weight, seed=args.seed,
    )  # fmt: skip


def run_learn_command(args: argparse.Namespace) -> int:
    from gaussedit.concepts.files import save_concept
    from gaussedit.concepts.learn import image_files, images_digest, learn_concept, load_image, load_masks

    out = Path(args.out)
    if out.exists() and not args.force:
        raise GaussEditError(f"{out} exists; pass --force to overwrite it")
    if out.suffix != ".safetensors":
        raise GaussEditError(f"--out {out} must end in .safetensors (concepts are saved as safetensors)")
    config = learn_config_from_args(args)
    files = image_files(args.images)
    images = [load_image(p) for p in files]
    masks = load_masks(args.masks, files) if args.masks else None
    prior = [load_image(p) for p in image_files(args.prior, "prior images")] if args.prior else None
    model = primary_model(args.config, args.overrides)
    concept = learn_concept(
        model, images, args.category, config, masks=masks, prior_images=prior,
        progress=not getattr(args, "quiet", False), source=images_digest(files),
    )  # fmt: skip
    save_concept(concept, out)
    logger.info("wrote %s: token %s for %r (fingerprint %s)", out, concept.token, concept.category, concept.fingerprint)
    return 0
