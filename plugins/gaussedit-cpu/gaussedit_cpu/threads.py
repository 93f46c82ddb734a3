"""Numba threading: scoped thread settings, and passive OpenMP waiting for numba's thread pool.

numba's default ``omp`` threading layer loads its own OpenMP runtime at the first parallel kernel. libgomp
threads spin for a long while after every parallel region (tens of milliseconds with the ``pause`` latency of
recent CPUs), which on a machine shared with other processes makes every kernel launch wait for descheduled
spinners: on two busy cores the renderer measured 6x slower. ``OMP_WAIT_POLICY=PASSIVE`` makes them sleep
instead and costs a thread wake-up per parallel region (~0.1 ms on the 2-core VM). libgomp reads the variable
once, when it loads, so it is set here, at import, unless the user set it. It only takes effect where numba
loads a runtime of its own: where torch links the same (system) libgomp, as in this project's venv, ``import
torch`` has already loaded and configured it, and only the environment at start-up counts (the benchmarks set
it for their workers).
"""

from __future__ import annotations

import os
from contextlib import contextmanager
from typing import Iterator

import torch  # noqa: F401  (load torch's OpenMP runtime first, with the environment as the user left it)

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402


GAUSSIAN_CHUNK = 1024
"""Gaussians a numba thread takes at a time in the per-Gaussian loops (dynamic scheduling, so that a thread
descheduled by other processes does not hold the others up; the compositing's tile chunk size, a couple of
iterations per task, would cost more in scheduling than the work: 4.5 ms of the 7 ms of projecting 50k)."""


@contextmanager
def chunk_size(size: int) -> Iterator[None]:
    """Run a block with ``size`` iterations per numba task (the thread count left as it is)."""
    old = numba.set_parallel_chunksize(size)
    try:
        yield
    finally:
        numba.set_parallel_chunksize(old)


@contextmanager
def numba_threads(num_threads: int | None, chunk_size: int) -> Iterator[None]:
    """Run a block with ``num_threads`` numba threads (None: all) and ``chunk_size`` iterations per task."""
    previous = numba.get_num_threads()
    wanted = numba.config.NUMBA_NUM_THREADS if num_threads is None else num_threads
    numba.set_num_threads(max(1, min(int(wanted), numba.config.NUMBA_NUM_THREADS)))
    old_chunk = numba.set_parallel_chunksize(chunk_size)
    try:
        yield
    finally:
        numba.set_parallel_chunksize(old_chunk)
        numba.set_num_threads(previous)
