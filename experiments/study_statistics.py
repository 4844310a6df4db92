"""The study's comparisons: one estimate and one test per comparison, both from the same
bootstrap, clustered by seed, and Holm's correction across the comparisons of a table.

A comparison is a paired difference d[seed, target] (the same targets under every seed). The
estimate is its mean over seeds and targets. The bootstrap resamples seeds with replacement
and, within each resampled seed, targets with replacement (two stages: seeds are the
independent replicates, targets vary within them). The 95 % interval is the percentile
interval of the resampled means, and the p-value is the two-sided bootstrap p-value of the
same distribution, 2 min(P*(mean <= 0), P*(mean >= 0)) with a +1 correction, so an interval
excludes 0 exactly when p < 0.05 (up to the resampling's granularity). A table of m comparisons
resamples max(4000, 200 m) times, so that its smallest p, 2 / (resamples + 1), still reaches
0.01 after Holm's correction multiplies it by m. The effect size d_z is
the mean over the standard deviation of the differences, with its interval from the same
resamples. An interval has zero width only when every difference is the same.
"""

from __future__ import annotations

import functools

import numpy as np

RESAMPLES = 4000
CONFIDENCE = 0.95


@functools.lru_cache(maxsize=2)
def _draws(seed: int, resamples: int, n_seeds: int, n_targets: int) -> np.ndarray:
    """(resamples, n_seeds, n_targets) flat indices into a (n_seeds, n_targets) table: the
    resampled seeds, then targets within each. A table's cells and metrics of one shape share
    them, so they are drawn once (the same draws as each call making its own)."""
    rng = np.random.default_rng(seed)
    seeds = rng.integers(0, n_seeds, (resamples, n_seeds))
    targets = rng.integers(0, n_targets, (resamples, n_seeds, n_targets))
    flat = (seeds[:, :, None] * n_targets + targets).astype(np.intp)
    flat.flags.writeable = False
    return flat


def clustered_bootstrap(differences, resamples: int = RESAMPLES, seed: int = 0, effect: bool = True) -> dict:
    """differences (n_seeds, n_targets): the estimate, its interval, p-value and (effect=True) the
    effect size with its interval."""
    d = np.asarray(differences, np.float64)
    if d.ndim != 2 or d.size == 0 or not np.all(np.isfinite(d)):
        raise ValueError(f"differences has shape {d.shape} or non-finite entries; expected finite (n_seeds, n_targets)")
    n_seeds, n_targets = d.shape
    sample = d.ravel()[_draws(seed, resamples, n_seeds, n_targets)]  # (resamples, n_seeds, n_targets)
    means = sample.mean(axis=(1, 2))
    alpha = (1 - CONFIDENCE) / 2
    low, high = np.quantile(means, [alpha, 1 - alpha])
    below, above = np.count_nonzero(means <= 0), np.count_nonzero(means >= 0)
    p = min(1.0, 2 * (min(below, above) + 1) / (resamples + 1))
    out = {"mean": float(d.mean()), "ci95": [float(low), float(high)], "p": p, "seeds": n_seeds,
           "targets": n_targets, "resamples": resamples}
    if effect:
        sds = sample.reshape(resamples, -1).std(axis=1, ddof=1) if d.size > 1 else np.zeros(resamples)
        sd = float(d.std(ddof=1)) if d.size > 1 else 0.0
        with np.errstate(divide="ignore", invalid="ignore"):
            effects = np.where(sds > 0, means / sds, 0.0)
        e_low, e_high = np.quantile(effects, [alpha, 1 - alpha])
        out.update(effect_dz=float(d.mean() / sd) if sd > 0 else 0.0, effect_ci95=[float(e_low), float(e_high)])
    return out


def resamples_for(comparisons: int) -> int:
    """Resamples for a table of `comparisons`: enough that Holm's correction can reach 0.01."""
    return max(RESAMPLES, 200 * comparisons)


def smallest_p(resamples: int) -> float:
    """The smallest p-value a bootstrap of `resamples` resolves."""
    return 2 / (resamples + 1)


def compared(pairs: list, seed: int, effect: bool = True) -> list[dict]:
    """The comparisons of one table: each (label, differences) pair as its label with the clustered
    bootstrap of its differences, at the table's resamples_for(len(pairs)), and Holm's p."""
    resamples = resamples_for(len(pairs))
    boots = [None] * len(pairs)
    for i in sorted(range(len(pairs)), key=lambda i: np.shape(pairs[i][1])):  # one shape's draws, then the next's
        boots[i] = clustered_bootstrap(pairs[i][1], resamples=resamples, seed=seed, effect=effect)
    return with_holm([{**label, **boot} for (label, _), boot in zip(pairs, boots)])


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


def break_even_cost(costs, gradient: dict, evolutionary: dict, resamples: int = 2000, seed: int = 0) -> dict:
    """The gradient cost at which the best gradient solver's mean error equals the best
    evolutionary solver's, with its interval from the same clustered bootstrap.

    costs: the charged costs (ascending) the gradient solvers ran at; gradient: name -> (n_costs,
    n_seeds, n_targets) errors; evolutionary: name -> (n_seeds, n_targets) errors (their runs do
    not depend on the cost). The best gradient error is interpolated linearly in log2(cost)
    between the measured costs; the estimate is the largest cost at which it is still at most
    the evolutionary one. It is +inf where the gradient wins at every measured cost and 0 where
    it loses at every one (the interval then says "beyond the measured range")."""
    costs = np.asarray(costs, np.float64)
    g = np.stack([np.asarray(v, np.float64) for v in gradient.values()])  # (solvers, costs, seeds, targets)
    e = np.stack([np.asarray(v, np.float64) for v in evolutionary.values()])  # (solvers, seeds, targets)
    n_seeds, n_targets = e.shape[1:]

    def crossing(best_g: np.ndarray, best_e: float) -> float:
        margin = best_g - best_e  # <= 0: the gradient solver at least as good
        if margin[0] > 0:
            return 0.0
        above = np.nonzero(margin > 0)[0]
        if not above.size:
            return np.inf
        k = above[0]  # the first cost where the gradient loses; interpolate from k - 1
        x0, x1 = np.log2(costs[k - 1]), np.log2(costs[k])
        return float(2 ** (x0 + (x1 - x0) * (-margin[k - 1]) / (margin[k] - margin[k - 1])))

    estimate = crossing(g.mean(axis=(2, 3)).min(axis=0), float(e.mean(axis=(1, 2)).min()))
    rng = np.random.default_rng(seed)
    draws = np.empty(resamples)
    for b in range(resamples):
        s_idx = rng.integers(0, n_seeds, n_seeds)
        t_idx = rng.integers(0, n_targets, (n_seeds, n_targets))
        best_g = g[:, :, s_idx[:, None], t_idx].mean(axis=(2, 3)).min(axis=0)
        best_e = float(e[:, s_idx[:, None], t_idx].mean(axis=(1, 2)).min())
        draws[b] = crossing(best_g, best_e)
    alpha = (1 - CONFIDENCE) / 2
    low, high = np.quantile(draws, [alpha, 1 - alpha], method="inverted_cdf")
    return {"break_even": estimate, "ci95": [float(low), float(high)], "costs": costs.tolist(),
            "best_gradient": g.mean(axis=(2, 3)).min(axis=0).tolist(), "best_evolutionary": float(e.mean(axis=(1, 2)).min())}
