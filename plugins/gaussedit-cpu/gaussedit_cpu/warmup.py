"""Compile every kernel specialization once and store it in numba's on-disk cache.

``python -m gaussedit_cpu.warmup`` (run by ``make setup``) renders a tiny scene forward and backward in each
render mode with plain colours and SH, and with frozen rows and the prefix render in the same pass.
Afterwards every process loads the same cached machine code.

This is a start-up speed measure only: compiling every kernel takes tens of seconds, loading them from the
cache well under one. It is not needed for correctness: a kernel compiled in the running process and the same
kernel loaded from the cache give the same bits (no fast-math flags, fixed summation orders; the module
docstring of :mod:`gaussedit_cpu.kernels` explains why they once did not), which
tests/e2e/test_numba_cache_determinism.py checks with an empty and a warm cache.
"""

from __future__ import annotations

import logging
import time
from typing import Callable

import torch

logger = logging.getLogger(__name__)

SPECIALIZATIONS = 14
"""What :func:`warm_up` compiles: 3 colour layouts in each of RGB, RGB+ED, RGB+D, plain colours in ED and D, and
the frozen-rows one-pass prefix render."""


def warm_up(progress: Callable[[str], None] | None = None) -> float:
    """Run every specialization the renderer uses; return the seconds it took. ``progress`` is called with the
    name of each specialization as it starts (a cold one compiles for seconds to tens of seconds)."""
    from gaussedit_cpu.renderer import CpuRenderer, CpuRendererConfig, build_renderer

    start = time.perf_counter()
    renderer = CpuRenderer(CpuRendererConfig())
    g = torch.Generator().manual_seed(0)
    n = 64
    means = torch.rand(n, 3, generator=g) * 2 - 1
    means[:, 2] += 3
    base = [means, torch.randn(n, 4, generator=g), torch.rand(n, 3, generator=g) * 0.1 + 0.02, torch.rand(n, generator=g)]
    viewmats = torch.eye(4)[None].repeat(2, 1, 1)
    Ks = torch.tensor([[20.0, 0, 16], [0, 20, 16], [0, 0, 1]])[None].repeat(2, 1, 1)
    for mode in ("RGB", "RGB+ED", "RGB+D", "ED", "D"):
        for colors, degree in ((torch.rand(n, 3, generator=g), None), (torch.rand(n, 6, generator=g), None),
                               (torch.randn(n, 4, 3, generator=g), 1)):  # fmt: skip
            if mode in ("ED", "D") and colors.shape[-1] != 3:
                continue
            if progress is not None:
                progress(f"{mode}, {'SH degree 1' if degree else f'{colors.shape[-1]} colour channels'}")
            params = [t.clone().requires_grad_() for t in (*base, colors)]
            d = 0 if mode in ("ED", "D") else (3 if colors.ndim == 3 else colors.shape[-1])
            backgrounds = torch.rand(2, d, generator=g) if d else None
            renders, alphas, _ = renderer.rasterize(
                *params, viewmats, Ks, 32, 32, sh_degree=degree, render_mode=mode, backgrounds=backgrounds
            )
            (renders.sum() + alphas.sum()).backward()
    # frozen rows, and the edit engine's render of all Gaussians with the frozen prefix alone in the same pass
    if progress is not None:
        progress("frozen rows and the one-pass prefix render")
    one_pass = build_renderer(CpuRendererConfig(one_pass_prefix=True))
    params = [t.clone().requires_grad_() for t in (*base, torch.randn(n, 4, 3, generator=g))]
    (main, _, _), _ = one_pass.rasterize_with_prefix(
        *params, viewmats, Ks, 32, 32, sh_degree=1, frozen_rows=n // 2, backgrounds=torch.rand(2, 3, generator=g),
        prefix_backgrounds=torch.rand(2, 3, generator=g),
    )  # fmt: skip
    main.sum().backward()
    return time.perf_counter() - start


def main() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logger.info("gaussedit-cpu: compiling the CPU renderer's kernels once (a minute or two on 2 cores; every later "
                "run loads them from numba's cache in under a second)")
    count = [0]

    def progress(what: str) -> None:
        count[0] += 1
        logger.info("gaussedit-cpu: [%d/%d] %s", count[0], SPECIALIZATIONS, what)

    logger.info("gaussedit-cpu: kernels compiled and cached in %.1f s", warm_up(progress))


if __name__ == "__main__":
    main()
