"""gaussedit.allocator: large freed blocks are reused (no page faults on the next step), user settings win."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from gaussedit.allocator import USER_SETTINGS

# One "step" allocates and fills four 16 MB blocks (an edit step's images and slots), then frees them; the page
# faults of the third step are counted.
PROBE = """
import resource, sys
import numpy as np
from gaussedit.allocator import tune_allocator
tuned = tune_allocator() if sys.argv[1] == "tune" else False
def step():
    blocks = [np.empty(4 * 2**20, dtype=np.float32) for _ in range(4)]
    for b in blocks:
        b.fill(1.0)
    del blocks
step()
step()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
step()
print(tuned, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _probe(mode: str, env: dict[str, str]) -> tuple[bool, int]:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, env=env, check=True)
    tuned, faults = out.stdout.split()
    return tuned == "True", int(faults)


def _clean_env() -> dict[str, str]:
    return {k: v for k, v in os.environ.items() if k not in USER_SETTINGS}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the tuning is for glibc on Linux")
def test_a_freed_large_block_is_reused_without_page_faults():
    env = _clean_env()
    tuned, faults = _probe("tune", env)
    assert tuned and faults < 100  # 64 MB is 16384 pages of 4 KiB
    untuned, default_faults = _probe("no", env)
    assert not untuned and default_faults > 1000  # glibc's default returns freed memory and faults it in again


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the tuning is for glibc on Linux")
@pytest.mark.parametrize("name", USER_SETTINGS)
def test_the_users_own_allocator_settings_win(name):
    value = "glibc.malloc.check=0" if name == "GLIBC_TUNABLES" else "131072"
    tuned, _ = _probe("tune", _clean_env() | {name: value})
    assert not tuned
