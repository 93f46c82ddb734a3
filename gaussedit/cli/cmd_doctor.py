"""``gaussedit doctor``: can this machine run what the user wants? One line per check: ok / warning / error, with
the fix (:mod:`gaussedit.doctor`).

Exit codes: 0 no error (warnings say what is unavailable and why); 1 an error (something gaussedit needs is
missing or broken); 2 bad input (a ``--model`` folder that is not a usable export: one line, nothing else).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from gaussedit.errors import GaussEditError


def register(sub: argparse._SubParsersAction) -> None:
    from gaussedit.doctor import DEFAULT_GAUSSIANS

    p = sub.add_parser(
        "doctor",
        help="check this machine: Python, dependencies, plugins, cpu kernels, threads, onnxruntime, CUDA, ffmpeg, ...",
        description="Check whether this machine can run gaussedit: Python and every dependency against its declared "
        "range, the plugins' entry points, the cpu renderer's compiled kernels, torch threads, onnxruntime and its "
        "providers, CUDA and gsplat, ffmpeg (turntables), viser (the web editor) and Ray (batch --ray). Each line "
        "is ok, warning or error with the fix. --model PATH also checks an ONNX export folder (layout, "
        "fingerprint, dtype, the torch twin's ops) and estimates the memory of an edit with it.",
    )
    p.add_argument("--model", metavar="PATH", help="an ONNX export folder to check (Stable Diffusion or MVDream)")
    p.add_argument("--model-name", default="sd-onnx", metavar="NAME",
                   help="the model component that reads --model (default sd-onnx; mvdream-onnx for MVDream)")
    p.add_argument("--config", metavar="PIPELINE", help="pipeline of --model's memory estimate (its resolution and "
                   "batch; default: the mock pipeline's settings with --model as the guidance's model)")
    p.add_argument("--gaussians", type=int, default=DEFAULT_GAUSSIANS, metavar="N",
                   help=f"scene size of the memory estimate (default {DEFAULT_GAUSSIANS})")
    p.add_argument("--json", action="store_true", help="print a JSON list of {check, status, detail, fix}")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from gaussedit.doctor import environment_checks, exit_code, model_checks
    from gaussedit.registry import Registry

    if args.gaussians < 1:
        raise GaussEditError(f"--gaussians {args.gaussians}: expected a positive count")
    registry = Registry()
    findings = []
    if args.model:  # bad input first: a folder that cannot be used is the only line
        findings = model_checks(registry, args.model_name, Path(args.model), pipeline=args.config,
                                gaussians=args.gaussians)  # fmt: skip
    findings = environment_checks(registry) + findings
    if args.json:
        json.dump([f.as_dict() for f in findings], sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        for finding in findings:
            print(finding.line())
    return exit_code(findings)
