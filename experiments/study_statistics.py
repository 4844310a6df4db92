"""The study's comparisons: one estimate and one test per comparison, both from the same
bootstrap, clustered by seed, and Holm's correction across the comparisons of a table.

A comparison is a paired difference d[seed, target] (the same targets under every seed). The
estimate is its mean over seeds and targets. The bootstrap resamples seeds with replacement
and, within each resampled seed, targets with replacement (two stages: seeds are the
independent replicates, targets vary within them). The 95 % interval is the percentile
interval of the resampled means, and the p-value is the two-sided bootstrap p-value of the
same distribution, 2 min(P*(mean <= 0), P*(mean >= 0)) with a +1 correction, so an interval
excludes 0 exactly when p < 0.05 (up to the resampling's granularity). The effect size d_z is
the mean over the standard deviation of the differences, with its interval from the same
resamples. An interval has zero width only when every difference is the same.
"""

from __future__ import annotations

import numpy as np

RESAMPLES = 4000
CONFIDENCE = 0.95


def clustered_bootstrap(differences, resamples: int = RESAMPLES, seed: int = 0) -> dict:
    """differences (n_seeds, n_targets): the estimate, its interval, p-value and effect size."""
    d = np.asarray(differences, np.float64)
    if d.ndim != 2 or d.size == 0 or not np.all(np.isfinite(d)):
        raise ValueError(f"differences has shape {d.shape} or non-finite entries; expected finite (n_seeds, n_targets)")
    n_seeds, n_targets = d.shape
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, n_seeds, (resamples, n_seeds))
    targets = rng.integers(0, n_targets, (resamples, n_seeds, n_targets))
    sample = d[seeds[:, :, None], targets]  # (resamples, n_seeds, n_targets)
    means = sample.mean(axis=(1, 2))
    sds = sample.reshape(resamples, -1).std(axis=1, ddof=1) if d.size > 1 else np.zeros(resamples)
    alpha = (1 - CONFIDENCE) / 2
    low, high = np.quantile(means, [alpha, 1 - alpha])
    below, above = np.count_nonzero(means <= 0), np.count_nonzero(means >= 0)
    p = min(1.0, 2 * (min(below, above) + 1) / (resamples + 1))
    sd = float(d.std(ddof=1)) if d.size > 1 else 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        effects = np.where(sds > 0, means / sds, 0.0)
    e_low, e_high = np.quantile(effects, [alpha, 1 - alpha])
    return {"mean": float(d.mean()), "ci95": [float(low), float(high)], "p": p,
            "effect_dz": float(d.mean() / sd) if sd > 0 else 0.0, "effect_ci95": [float(e_low), float(e_high)],
            "seeds": n_seeds, "targets": n_targets}


def holm(p_values) -> np.ndarray:
    """Holm's step-down adjusted p-values (the family-wise error rate of the whole family)."""
    p = np.asarray(p_values, np.float64)
    order = np.argsort(p, kind="stable")
    m = len(p)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adjusted[i] = running
    return adjusted


def with_holm(comparisons: list[dict]) -> list[dict]:
    """The comparisons of one table, each with its Holm-adjusted p-value (p_holm)."""
    adjusted = holm([c["p"] for c in comparisons]) if comparisons else []
    return [{**c, "p_holm": float(a)} for c, a in zip(comparisons, adjusted)]
