"""Seeded random streams: one :class:`torch.Generator` per (seed, stream, key...), so no generator state is stored.

Iteration ``i`` of a run with seed ``s`` gets its own generator, seeded from ``(s, STREAM_LOOP, i)``
(:func:`iteration_generator`); every draw of that iteration comes from it, in a fixed order. A resumed run
therefore needs no stored generator state to continue with the same bytes, and a change in how many numbers one
iteration draws (e.g. a densification step) never shifts the draws of later iterations. Other parts of a run
(initialization, evaluation, adaptation, refinement) draw from streams of their own ids.
"""

from __future__ import annotations

import numpy as np
import torch

STREAM_INIT = 0
"""Stream id of the initialization's generator."""
STREAM_LOOP = 1
"""Stream id of the loop's per-iteration generators."""
STREAM_EVAL = 2
"""Stream id of evaluation draws."""
STREAM_ADAPT = 3
"""Stream id of the views a scene-adaptive codec is fitted on (gaussedit.edit.adapt)."""


def derive_seed(seed: int, *keys: int) -> int:
    """A 63-bit seed from a base seed and integer keys (numpy's SeedSequence, so nearby keys are unrelated)."""
    words = np.random.SeedSequence([seed & 0xFFFFFFFFFFFFFFFF, *keys]).generate_state(2, dtype=np.uint32)
    return int((int(words[0]) << 31) ^ int(words[1])) & 0x7FFFFFFFFFFFFFFF


def make_generator(seed: int, *keys: int, device: torch.device | str = "cpu") -> torch.Generator:
    """A :class:`torch.Generator` on ``device`` seeded with :func:`derive_seed` ``(seed, *keys)``."""
    generator = torch.Generator(device=device)
    generator.manual_seed(derive_seed(seed, *keys))
    return generator


def iteration_generator(seed: int, iteration: int, device: torch.device | str = "cpu") -> torch.Generator:
    """The generator of 0-based loop iteration ``iteration``."""
    return make_generator(seed, STREAM_LOOP, iteration, device=device)
