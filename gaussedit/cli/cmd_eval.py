"""``gaussedit eval ORIGINAL EDITED --prompt-original T --prompt-edit T``: the paper's edit metrics.

Renders both scenes from the same orbit, computes CLIP directional similarity and DINO similarity
(:func:`gaussedit.evaluation.evaluate_scenes`) and writes ``eval.json``, ``contact_sheet.png`` and
``turntable.gif``. Exit codes: 0 done; 2 user error (one line on stderr, nothing written).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from gaussedit.cli.args import finite_float
from gaussedit.errors import GaussEditError
from gaussedit.scene.up_axis import UP_CHOICES

logger = logging.getLogger(__name__)

DEFAULT_OUT_NAME = "eval"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "eval",
        help="measure an edit: CLIP directional similarity and DINO similarity (as the paper)",
        description="Render ORIGINAL and EDITED from the same N orbit views (white background, the 'cpu' renderer), "
        "then compute CLIP directional similarity (edited vs original renders, --prompt-edit vs --prompt-original) "
        "and DINO similarity (edited renders vs --reference, else vs the original's renders of the same view). "
        "The orbit is centred on --roi when given, else on the ORIGINAL scene's robust bounds. Writes eval.json, "
        "contact_sheet.png (original | edited per view) and turntable.gif (the edited scene) to --out (default: a "
        "folder 'eval' next to EDITED). See docs/evaluation.md.",
    )
    p.add_argument("original", help="the scene before the edit (.ply, .compressed.ply, .splat)")
    p.add_argument("edited", help="the scene after the edit (.ply, .compressed.ply, .splat)")
    p.add_argument("--prompt-original", required=True, metavar="TEXT", help='describes ORIGINAL, e.g. "a blue cube"')
    p.add_argument("--prompt-edit", required=True, metavar="TEXT", help='describes EDITED, e.g. "a red cube"')
    p.add_argument("--reference", metavar="IMG", help="reference image for DINO similarity (PNG/JPEG, on a plain "
                   "background; transparency becomes white)")  # fmt: skip
    p.add_argument("--views", type=int, default=8, metavar="N", help="evaluation views (default 8)")
    p.add_argument("--size", type=int, default=128, metavar="PX", help="pixels per view (default 128)")
    p.add_argument("--encoders", metavar="PIPELINE", help="encoders TOML with [clip] and [dino] sections, or a "
                   "built-in name (default: mock-encoders, i.e. mock-clip and mock-dino)")  # fmt: skip
    p.add_argument("--roi", metavar="SPEC", help="centre the views on this region: box:XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX, "
                   "sphere:CX,CY,CZ,R, obb:CX,CY,CZ,HX,HY,HZ,QW,QX,QY,QZ or select:FILE (a gaussedit select file of ORIGINAL)")  # fmt: skip
    p.add_argument("--layer", dest="layers", action="append", default=[], metavar="FILE",
                   help="the edit's layer (repeatable, in order; default: EDITED's run folder's layer.safetensors "
                   "when it is ORIGINAL's): the regions of the preservation figures (PSNR/SSIM outside them)")
    p.add_argument("--elevation", type=finite_float, default=20.0, help="camera elevation in degrees (default 20)")
    p.add_argument("--fov", type=finite_float, default=50.0, help="horizontal field of view in degrees (default 50)")
    p.add_argument("--up", default="auto", choices=UP_CHOICES,
                   help="world up axis of the orbit (default auto: ORIGINAL's cameras, else estimated from it)")  # fmt: skip
    p.add_argument("--out", "-o", metavar="DIR", help=f"output folder (default: '{DEFAULT_OUT_NAME}' beside EDITED); "
                   "must be new or empty unless --force")  # fmt: skip
    p.add_argument("--force", action="store_true", help="write into a non-empty --out folder")
    p.set_defaults(func=run)


def default_out_dir(edited: str) -> Path:
    """``eval`` in the folder of EDITED (``run/edited.ply`` -> ``run/eval``)."""
    return Path(edited).parent / DEFAULT_OUT_NAME


def run(args: argparse.Namespace) -> int:
    from gaussedit.evaluation import evaluate_scenes

    if not Path(args.original).exists() or not Path(args.edited).exists():
        missing = args.original if not Path(args.original).exists() else args.edited
        raise GaussEditError(f"{missing}: no such scene file")
    out = Path(args.out) if args.out else default_out_dir(args.edited)
    report = evaluate_scenes(
        args.original, args.edited, prompt_original=args.prompt_original, prompt_edit=args.prompt_edit,
        reference=args.reference, views=args.views, encoders=args.encoders, roi=args.roi, size=args.size,
        elevation_deg=args.elevation, fov_deg=args.fov, up_axis=args.up, out_dir=out, force=args.force,
        layers=args.layers, run_layer=Path(args.edited).parent / "layer.safetensors",
    )  # fmt: skip
    clip, dino = report["clip_directional"], report["dino"]
    clip_text = "undefined (zero image or text direction)" if clip["mean"] is None else f"{clip['mean_x100']:.2f}"
    dino_text = "undefined" if dino["mean"] is None else f"{dino['mean_x100']:.2f}"
    logger.info("CLIP directional similarity x100: %s; DINO similarity x100: %s; wrote %s", clip_text, dino_text, out)
    return 0

