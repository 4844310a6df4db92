"""Paired statistics for comparing two conditions over a target grid (the paper's conventions).

Delta conventions: for errors ``delta = err_control - err_codesign`` (positive = co-design
better); for success ``delta = succ_codesign - succ_control``; sector and ring bars use
``mean_codesign - mean_control`` (negative = co-design better), as the paper's Fig. 5.
"""

from __future__ import annotations

import math

import numpy as np

N_SECTORS = 8
RING_EDGES = (0.0, 0.10, 0.15, 0.20, math.inf)  # m, distance of the target from the base


def sector_index(targets) -> np.ndarray:
    """Eight 45-degree sectors 0..7 counter-clockwise from +x around the base."""
    t = np.asarray(targets, dtype=float)
    angle = np.mod(np.arctan2(t[..., 1], t[..., 0]), 2 * math.pi)
    return np.minimum((angle // (math.pi / 4)).astype(int), N_SECTORS - 1)


def ring_index(targets, edges=RING_EDGES) -> np.ndarray:
    r = np.linalg.norm(np.asarray(targets, dtype=float), axis=-1)
    return np.clip(np.searchsorted(edges, r, side="right") - 1, 0, len(edges) - 2)


def grouped_mean(values, groups, n_groups) -> np.ndarray:
    """Mean of values per group (NaN for empty groups)."""
    values = np.asarray(values, dtype=float)
    out = np.full(n_groups, np.nan)
    for g in range(n_groups):
        sel = groups == g
        if sel.any():
            out[g] = values[sel].mean()
    return out


def bootstrap_ci(values, statistic=np.mean, n_resamples: int = 2000, confidence: float = 0.95, seed: int = 0):
    """Percentile bootstrap confidence interval of statistic(values); (nan, nan) for empty input."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, values.size, size=(n_resamples, values.size))
    stats = statistic(values[idx], axis=1)
    alpha = (1 - confidence) / 2
    return float(np.quantile(stats, alpha)), float(np.quantile(stats, 1 - alpha))


def _normal_sf(z: float) -> float:
    return 0.5 * math.erfc(z / math.sqrt(2))


EXACT_MAX = 25  # non-zero differences up to which (without ties) the exact null distribution is used


def _exact_signed_rank_p(w_plus: float, n: int) -> float:
    """Two-sided p of W+ under the exact null: counts[s] = subsets of {1..n} summing to s."""
    counts = np.zeros(n * (n + 1) // 2 + 1)
    counts[0] = 1.0
    for r in range(1, n + 1):
        counts[r:] = counts[r:] + counts[:-r].copy()
    k = int(round(w_plus))
    return float(min(1.0, 2.0 * min(counts[:k + 1].sum(), counts[k:].sum()) / counts.sum()))


def wilcoxon_signed_rank(differences) -> dict:
    """Two-sided Wilcoxon signed-rank test of paired differences (zeros dropped): exact for up
    to EXACT_MAX differences without ties, else the normal approximation with tie and
    continuity corrections. Returns statistic (W+), z, p, n and the method."""
    d = np.asarray(differences, dtype=float)
    d = d[np.isfinite(d) & (d != 0)]
    n = d.size
    if n == 0:
        return {"statistic": math.nan, "z": math.nan, "p": math.nan, "n": 0, "method": "no differences"}
    absd = np.abs(d)
    order = np.argsort(absd, kind="stable")
    ranks = np.empty(n)
    sorted_abs = absd[order]
    i = 0
    tie_term = 0.0
    while i < n:  # average ranks over ties
        j = i
        while j + 1 < n and sorted_abs[j + 1] == sorted_abs[i]:
            j += 1
        ranks[order[i:j + 1]] = 0.5 * (i + j) + 1
        t = j - i + 1
        tie_term += t**3 - t
        i = j + 1
    w_plus = ranks[d > 0].sum()
    mean = n * (n + 1) / 4
    var = n * (n + 1) * (2 * n + 1) / 24 - tie_term / 48
    if var <= 0:
        return {"statistic": float(w_plus), "z": 0.0, "p": 1.0, "n": n, "method": "normal"}
    z = (w_plus - mean - 0.5 * np.sign(w_plus - mean)) / math.sqrt(var)
    if n <= EXACT_MAX and tie_term == 0:
        return {"statistic": float(w_plus), "z": float(z), "p": _exact_signed_rank_p(w_plus, n), "n": n,
                "method": "exact"}
    return {"statistic": float(w_plus), "z": float(z), "p": float(min(1.0, 2 * _normal_sf(abs(z)))), "n": n,
            "method": "normal"}


def mean_and_ci(values, seed: int = 0) -> tuple[float, float, float]:
    """(mean, low, high): the mean of the finite values and its 95 % percentile-bootstrap interval."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return math.nan, math.nan, math.nan
    return (float(v.mean()), *bootstrap_ci(v, seed=seed))


def ecdf(values) -> tuple[np.ndarray, np.ndarray]:
    v = np.sort(np.asarray(values, dtype=float))
    return v, np.arange(1, v.size + 1) / max(v.size, 1)


def paired_summary(control, codesign, higher_is_better: bool = False, seed: int = 0) -> dict:
    """Paired per-target comparison with the paper's Delta convention (positive = co-design better)."""
    control = np.asarray(control, dtype=float)
    codesign = np.asarray(codesign, dtype=float)
    delta = codesign - control if higher_is_better else control - codesign
    ok = np.isfinite(delta)
    delta = delta[ok]
    return {
        "n": int(delta.size),
        "control_mean": float(np.mean(control[ok])) if delta.size else math.nan,
        "codesign_mean": float(np.mean(codesign[ok])) if delta.size else math.nan,
        "delta_mean": float(np.mean(delta)) if delta.size else math.nan,
        "delta_mean_ci": bootstrap_ci(delta, np.mean, seed=seed),
        "delta_median": float(np.median(delta)) if delta.size else math.nan,
        "delta_median_ci": bootstrap_ci(delta, np.median, seed=seed),
        "codesign_win_rate": float(np.mean(delta > 0)) if delta.size else math.nan,
        "control_win_rate": float(np.mean(delta < 0)) if delta.size else math.nan,
        "wilcoxon": wilcoxon_signed_rank(delta),
    }
