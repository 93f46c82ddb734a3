"""``gaussedit ui [SCENE]``: the local web editor (viser), bound to 127.0.0.1, printing its URL on stdout.

Needs the ``ui`` extra (``pip install gaussedit[ui]``); without it the command prints one line saying so and exits
with code 2. Runs until Ctrl-C; a running edit is then stopped with a checkpoint. See docs/ui.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from gaussedit.errors import GaussEditError
from gaussedit.scene.up_axis import UP_CHOICES
from gaussedit.ui import DEFAULT_UP


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ui",
        help="a local web editor: place the ROI, run an edit with live progress and preview, save",
        description="Serve a web editor (viser) for SCENE (default: the built-in demo scene) and print its URL. "
        "Drag, rotate and size a box or sphere ROI with the live count of Gaussians inside and its --roi spec; "
        "fill in the prompt, category, concept file, pipeline and iterations; Run edits in a worker process "
        "(gaussedit edit --out WORKSPACE/runs/run-NNNN) with a progress bar and a preview every N steps; Stop "
        "keeps the checkpoint, Resume continues; Save writes the result as any supported format. The browser only "
        "sees files inside the scene's folder, the workspace and --allow folders. Needs pip install gaussedit[ui]; "
        "see docs/ui.md.",
    )
    p.add_argument("scene", nargs="?", help="scene file (.ply, .compressed.ply, .splat); default: the demo scene")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, default=8080, help="port (default 8080, the next free one if taken; 0: any)")
    p.add_argument("--workspace", "-w", default="gaussedit-ui", metavar="DIR",
                   help="folder for runs (DIR/runs/run-NNNN) and saved scenes (default ./gaussedit-ui)")  # fmt: skip
    p.add_argument("--allow", action="append", default=[], metavar="DIR",
                   help="another folder the page may read pipelines/concepts from and save to (repeatable)")  # fmt: skip
    p.add_argument("--up", choices=UP_CHOICES, default=DEFAULT_UP,
                   help="the scene's up axis, for the viewer and every run (default auto: the scene's cameras, else "
                   "estimated from the scene)")  # fmt: skip
    p.add_argument("--roi", metavar="SPEC", help="starting ROI (box:..., sphere:..., obb:...); default: mid-scene")
    p.add_argument("--config", "-c", default="mock", metavar="PIPELINE", help="starting pipeline (default mock)")
    p.add_argument("--prompt", "-p", default="a red sphere", metavar="TEXT", help="starting prompt")
    p.add_argument("--iterations", "-n", type=int, default=1200, help="starting iterations (default 1200)")
    p.add_argument("--preview-every", type=int, default=50, metavar="N",
                   help="preview (and checkpoint) every N iterations (default 50)")  # fmt: skip
    p.add_argument("--seed", type=int, help="seed of every run (default: the pipeline's)")
    p.add_argument("--view", choices=["splats", "rendered"], default="splats",
                   help="the 3D view: splats drawn by the browser (default), or rendered on the server and sent as "
                   "images, for a browser without a fast GPU (switchable on the page)")  # fmt: skip
    p.add_argument("--segmenter", default="region-grow", metavar="NAME",
                   help="what a click on the view segments with (default region-grow; e.g. sam-onnx)")
    p.add_argument("--segmenter-param", dest="segmenter_params", action="append", default=[], metavar="KEY=VALUE",
                   help="a segmenter parameter, TOML value (repeatable), e.g. path=\"sam\"")
    p.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY.PATH=VALUE",
        help="a pipeline override passed to every run (repeatable), e.g. --set edit.resolution=[32,32]",
    )  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gaussedit.ui.app import require_viser, serve
    from gaussedit.ui.state import UiConfig

    require_viser()  # before loading anything: the one-line "pip install gaussedit[ui]" error
    for flag, value in (("--iterations", args.iterations), ("--preview-every", args.preview_every)):
        if value < 1:
            raise GaussEditError(f"{flag} must be at least 1, got {value}")
    config = UiConfig(
        scene=Path(args.scene) if args.scene else None, workspace=Path(args.workspace),
        allow=tuple(Path(a) for a in args.allow), host=args.host, port=args.port, up=args.up, roi=args.roi,
        pipeline=args.config, prompt=args.prompt, iterations=args.iterations, preview_every=args.preview_every,
        seed=args.seed, overrides=tuple(args.overrides), view=args.view, segmenter=args.segmenter,
        segmenter_params=tuple(args.segmenter_params),
    )  # fmt: skip
    return serve(config)
