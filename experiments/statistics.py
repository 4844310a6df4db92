"""Paired statistics for solver and condition comparisons: bootstrap CIs and the signed-rank test.

Written here with NumPy (no SciPy dependency). Both take paired differences d_i (one per
target, or per seed): ``bootstrap_mean_ci`` resamples the pairs with a seeded generator (the
same data and seed give the same interval), ``signed_rank_test`` is Wilcoxon's two-sided test,
exact for up to ``EXACT_MAX`` non-zero differences without ties and the normal approximation
with tie and continuity corrections otherwise (zeros dropped, as Wilcoxon did).
"""

from __future__ import annotations

import math

import numpy as np

EXACT_MAX = 25
BOOTSTRAP_RESAMPLES = 2000


def bootstrap_mean_ci(d, level: float = 0.95, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0):
    """(mean, low, high) of the mean of d with a percentile bootstrap interval; NaN when d is empty."""
    d = np.asarray(d, np.float64).ravel()
    d = d[np.isfinite(d)]
    if d.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = d[rng.integers(0, d.size, (resamples, d.size))].mean(axis=1)
    alpha = (1.0 - level) / 2
    low, high = np.quantile(means, [alpha, 1.0 - alpha])
    return float(d.mean()), float(low), float(high)


def _exact_counts(n: int) -> np.ndarray:
    """counts[s] = number of subsets of {1..n} summing to s (the null distribution of W+)."""
    counts = np.zeros(n * (n + 1) // 2 + 1)
    counts[0] = 1.0
    for r in range(1, n + 1):
        counts[r:] = counts[r:] + counts[:-r].copy()
    return counts


def _ranks(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Average ranks (1-based) of a and the sizes of its groups of ties."""
    order = np.argsort(a, kind="stable")
    sorted_a = a[order]
    ranks = np.empty(a.size)
    i, ties = 0, []
    while i < a.size:
        j = i
        while j + 1 < a.size and sorted_a[j + 1] == sorted_a[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1.0
        if j > i:
            ties.append(j - i + 1)
        i = j + 1
    return ranks, np.array(ties, np.float64)


def signed_rank_test(d) -> dict:
    """Wilcoxon signed-rank test of paired differences d: {"n", "statistic" (W+), "p", "method"}."""
    d = np.asarray(d, np.float64).ravel()
    d = d[np.isfinite(d) & (d != 0)]
    n = d.size
    if n == 0:
        return {"n": 0, "statistic": math.nan, "p": 1.0, "method": "no non-zero differences"}
    ranks, ties = _ranks(np.abs(d))
    w = float(ranks[d > 0].sum())
    if n <= EXACT_MAX and ties.size == 0:
        counts = _exact_counts(n)
        total = counts.sum()
        k = int(round(w))
        p = 2.0 * min(counts[:k + 1].sum(), counts[k:].sum()) / total
        return {"n": n, "statistic": w, "p": float(min(1.0, p)), "method": "exact"}
    mean = n * (n + 1) / 4.0
    var = n * (n + 1) * (2 * n + 1) / 24.0 - float((ties ** 3 - ties).sum()) / 48.0
    z = (abs(w - mean) - 0.5) / math.sqrt(var) if var > 0 else 0.0
    p = math.erfc(max(z, 0.0) / math.sqrt(2.0))
    return {"n": n, "statistic": w, "p": float(min(1.0, p)), "method": "normal"}
