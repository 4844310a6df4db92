"""The GA's device-drawn random numbers (random="device", solvers/ga_breeding.py), on Warp's CPU
device: same seed ⇒ same populations; each generation's breeding obeys the NumPy breeding's
rules (elites, parents by tournament, crossover, mutation rate and scale, trust region, bounds);
and on an analytic problem it optimises as the NumPy GA does."""

import numpy as np
import pytest

import solvers
from solvers.problems import Sphere

DIM, P, POP, ELITE = 200, 6, 16, 2


def _ga(seed=4, random="device", trust_region=None, **kw):
    lower, upper = np.full(DIM, -np.inf), np.full(DIM, np.inf)
    lower[:2], upper[:2] = 0.05, 0.3
    x0 = np.zeros((P, DIM))
    x0[:, :2] = 0.15
    return solvers.GA(DIM, lower, upper, seed=seed, n_problems=P, x0=x0, popsize=POP, elite=ELITE,
                      trust_region=trust_region, device="cpu", random=random, **kw)


def _losses(X):
    return (X - 0.1) ** 2 @ np.linspace(1.0, 2.0, DIM)


def _run(ga, generations=4):
    history = []
    for _ in range(generations):
        X = ga.ask().numpy()
        history.append(X.copy())
        ga.advance(ga.ask(), _losses(X))
    return history


def test_same_seed_same_populations_and_another_seed_others():
    first, second, other = _run(_ga(seed=4)), _run(_ga(seed=4)), _run(_ga(seed=5))
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[-1], other[-1])


def test_auto_draws_on_the_host_on_the_cpu_and_random_is_checked():
    assert _ga(random="auto").random == "host"
    assert _ga(random="device").random == "device"
    with pytest.raises(ValueError, match="random is 'gpu'; expected one of auto, host, device"):
        _ga(random="gpu")


@pytest.mark.parametrize("trust_region", [None, 0.01])
def test_one_generation_follows_the_breeding_rules(trust_region):
    ga = _ga(trust_region=trust_region, mutation_rate=0.1, crossover_rate=0.9, sigma_weights=0.5)
    X = ga.ask().numpy()
    losses = _losses(X)
    losses[0, 3] = np.nan  # NaN ranks worst
    ga.advance(ga.ask(), losses)
    Y = ga.ask().numpy()
    order = np.argsort(np.where(np.isfinite(losses), losses, np.inf), axis=1, kind="stable")
    rows = np.arange(P)[:, None]
    np.testing.assert_array_equal(Y[:, :ELITE], X[rows, order[:, :ELITE]])  # elites, best first
    children = Y[:, ELITE:]
    # every unbounded gene of a child is some parent's gene, or that plus a mutation step
    parent_genes = X[:, None, :, :]  # (P, 1, POP, DIM)
    inherited = np.any(children[:, :, None, 2:] == parent_genes[..., 2:], axis=2)
    mutated = 1.0 - inherited.mean()
    assert 0.08 < mutated < 0.12, mutated  # mutation_rate 0.1 (crossover keeps values: no false hits)
    assert np.all(children[..., :2] >= 0.05) and np.all(children[..., :2] <= 0.3)  # the bounds
    if trust_region is not None:  # within trust_region of some parent's value (the mother's)
        gap = np.abs(children[:, :, None, :2] - X[:, None, :, :2]).min(axis=2)
        assert gap.max() <= trust_region + 1e-15


def test_mutation_steps_are_normal_with_the_gene_scale():
    """From a population of identical rows (init_sigma 0) every change is a mutation step:
    N(0, (sigma_weights * scale)^2) on the weights, on a fraction mutation_rate of the genes."""
    ga = _ga(init_sigma=0.0, mutation_rate=0.2, sigma_weights=0.5)
    X = ga.ask().numpy()
    ga.advance(ga.ask(), _losses(X))
    steps = (ga.ask().numpy() - X)[:, ELITE:, 2:] / (0.5 * ga.scale[2])
    hit = steps != 0.0
    assert 0.18 < hit.mean() < 0.22, hit.mean()
    z = steps[hit]  # ~4200 draws: mean within 0.05, spread within 4 % of N(0, 1)
    assert abs(z.mean()) < 0.05 and 0.96 < z.std() < 1.04, (z.mean(), z.std())


def test_device_random_optimises_as_the_numpy_ga_does():
    """Sphere in 20 dimensions, 8 problems, 60 generations: the two streams reach the same quality
    (best-loss medians within a factor 2 of each other), far below the start."""
    sphere = Sphere(dim=20)
    bests = {}
    for random in ("host", "device"):
        ga = solvers.GA(20, sphere.lower, sphere.upper, seed=1, n_problems=8, x0=np.full((8, 20), 2.0),
                        scale=sphere.scale, popsize=32, device="cpu", random=random)
        for _ in range(60):
            X = ga.ask().numpy()
            ga.advance(ga.ask(), sphere.evaluate(X))
        bests[random] = ga.result()[1]
    start = sphere.evaluate(np.full(20, 2.0))
    for random, best in bests.items():
        assert np.median(best) < 0.05 * start, (random, np.median(best))
    ratio = np.median(bests["device"]) / np.median(bests["host"])
    assert 0.5 < ratio < 2.0, ratio
