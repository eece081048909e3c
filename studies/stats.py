"""The statistics the studies report: moving averages (Figs. 4, 5), post-convergence samples, Welch's
t-test (Table 1's, ``core.evaluation.welch``: the one ``flinglab evaluate`` and Review report), and the
bootstrap of execution-time stop rules (Fig. 7).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

from core.evaluation import welch

MOVING_WINDOW = 10  # paper, Fig. 4: "moving window averaging (window size = 10)"
POST_CONVERGENCE_FRAC = 0.2  # the last fifth of a run's budget is its post-convergence sample


def moving_average(x: Sequence[float], window: int = MOVING_WINDOW) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return a
    c = np.concatenate([[0.0], np.cumsum(a)])
    idx = np.arange(1, a.size + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def post_convergence(x: Sequence[float], frac: float = POST_CONVERGENCE_FRAC) -> list[float]:
    """The last ``frac`` of a run's trials (at least one)."""
    n = len(x)
    k = max(1, math.ceil(frac * n))
    return [float(v) for v in list(x)[n - k:]]


def mean_std(x: Sequence[float]) -> tuple[float, float]:
    a = np.asarray(x, dtype=float)
    if a.size == 0:
        return math.nan, math.nan
    return float(a.mean()), float(a.std(ddof=1)) if a.size > 1 else 0.0


def welch_p(a: Sequence[float], b: Sequence[float]) -> float:
    """Two-sided p of Welch's t-test (``core.evaluation.welch``); nan where it is undefined (either side
    with fewer than two values, or no spread at all)."""
    test = welch(a, b)
    return math.nan if test is None else test[1]


def paired_greater_p(a: Sequence[float], b: Sequence[float]) -> float:
    """One-sided p of a paired t-test that ``a`` exceeds ``b`` (pairs: the same garment and seed); nan
    with fewer than two pairs or no spread in the differences (the statistic is undefined)."""
    from scipy import stats

    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if d.size < 2 or d.std() == 0:
        return math.nan
    return float(stats.ttest_rel(a, b, alternative="greater").pvalue)


def bootstrap_stopping(executions: Sequence[float], should_stop: Callable[[list[float], np.random.Generator],
                       bool], budget: int, n_boot: int, rng: np.random.Generator) -> tuple[float, float]:
    """Replay a stop rule on ``n_boot`` sequences of flings drawn with replacement from
    ``executions``; returns (mean flings used, mean coverage where it stopped: the last fling's)."""
    pool = np.asarray(executions, dtype=float)
    flings, final = np.empty(n_boot), np.empty(n_boot)
    for b in range(n_boot):
        draws = pool[rng.integers(0, pool.size, budget)]
        seq: list[float] = []
        for value in draws:
            seq.append(float(value))
            if should_stop(seq, rng):
                break
        flings[b], final[b] = len(seq), seq[-1]
    return float(flings.mean()), float(final.mean())


def spearman(a: Sequence[float], b: Sequence[float]) -> float:
    from scipy.stats import spearmanr

    if len(a) < 3:
        return math.nan
    return float(spearmanr(a, b).statistic)
