"""Timing helpers shared by every ``flinglab bench`` target: medians and tails, never single runs."""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np


def summarise_s(samples_s: list[float] | np.ndarray) -> dict[str, float]:
    """Median, mean, p99 and max of durations given in seconds, reported in microseconds."""
    a = np.asarray(samples_s, dtype=float) * 1e6
    return {
        "n": int(a.size),
        "median_us": float(np.median(a)),
        "mean_us": float(a.mean()),
        "p99_us": float(np.percentile(a, 99)),
        "max_us": float(a.max()),
    }


def time_calls(fn: Callable[[], object], *, repeat: int, warmup: int = 3) -> dict[str, float]:
    """Call ``fn`` ``warmup`` times untimed, then ``repeat`` times timed, and summarise."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return summarise_s(samples)
