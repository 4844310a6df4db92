"""Worlds split over CPU threads: Warp's CPU kernels are single-threaded and release the GIL."""

from __future__ import annotations

import os
import threading

import numpy as np


def run_sliced(work, n: int, threads: int) -> int:
    """work(lo, hi) over [0, n) split into `threads` contiguous slices, each on its own thread (the
    slices are independent, so the result does not depend on the split). Returns the number of
    slices run."""
    threads = max(1, min(threads, n))
    bounds = np.linspace(0, n, threads + 1).astype(int)
    slices = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:])]
    if len(slices) == 1:
        work(*slices[0])
        return 1
    workers = [threading.Thread(target=work, args=sl) for sl in slices]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    return len(slices)


def cpu_thread_count(requested: int | None) -> int:
    """The CPU threads an engine splits its worlds over: as requested, else one per core."""
    return max(1, requested or os.cpu_count() or 1)
