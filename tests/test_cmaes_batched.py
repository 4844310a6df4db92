"""The batched separable CMA-ES is pycma's separable CMA-ES: fed pycma's own samples and the
same losses, its mean, step size and diagonal covariance agree with pycma's to 1e-10 after
every generation, for several problems at once."""

import warnings

import cma
import numpy as np
import pytest

import solvers
from solvers.separable_cma import SeparableCMA
from solvers.problems import Rosenbrock, Sphere


def _elli(X):
    return np.sum(10.0 ** (6 * np.arange(X.shape[-1]) / (X.shape[-1] - 1)) * X ** 2, axis=-1)


@pytest.mark.parametrize("N, popsize", [(10, 12), (40, 64), (400, 64)])  # 400: above pycma's TPA switch
def test_batched_separable_cmaes_matches_pycma_step_for_step(N, popsize):
    P, generations, sigma0 = 3, 60, 0.5
    rng = np.random.default_rng(0)
    x0 = rng.normal(size=(P, N))
    scale = rng.uniform(0.5, 2.0, N)
    references = [cma.CMAEvolutionStrategy(x0[p].tolist(), sigma0, {
        "CMA_diagonal": True, "popsize": popsize, "CMA_stds": scale.tolist(), "verbose": -9, "seed": p + 1,
        "tolfun": 0, "tolx": 0, "tolflatfitness": 10**9, "tolstagnation": 10**9,
        "AdaptSigma": cma.sigma_adaptation.CMAAdaptSigmaCSA}) for p in range(P)]
    ours = SeparableCMA(x0.copy(), sigma0, scale, popsize)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(generations):
            X = np.stack([np.asarray(es.ask()) for es in references])  # pycma's samples, fed to both
            f = _elli(X) * np.arange(1, P + 1)[:, None]
            for es, x, fp in zip(references, X, f):
                es.tell(list(x), fp.tolist())
            ours.update(X, f)
            for p, es in enumerate(references):
                np.testing.assert_allclose(ours.mean[p], es.mean, rtol=1e-10, atol=1e-12)
                assert ours.sigma[p] == pytest.approx(es.sigma, rel=1e-10)
                np.testing.assert_allclose(ours.scaling[p] ** 2, np.asarray(es.sigma_vec.scaling) ** 2, rtol=1e-10)
    assert np.all(ours.sigma < sigma0)  # it converged somewhere: the comparison covers adaptation


@pytest.mark.parametrize("problem", [Sphere(120), Rosenbrock(101)])
def test_both_implementations_minimise_and_the_batched_is_the_default_when_separable(problem):
    assert solvers.CMAES(120, -np.ones(120), np.ones(120)).implementation == "batched"
    assert solvers.CMAES(5, -np.ones(5), np.ones(5)).implementation == "pycma"
    for implementation in ("batched", "pycma"):
        r = solvers.minimize(problem, "cmaes", budget=150, seed=0, implementation=implementation, popsize=16)
        first = r.history_columns()["best_loss"][0]
        assert r.best_loss < 0.5 * first, implementation


def test_batched_needs_the_separable_variant():
    with pytest.raises(ValueError, match="implementation"):
        solvers.CMAES(5, -np.ones(5), np.ones(5), implementation="batched")
    with pytest.raises(ValueError, match="implementation='fast'"):
        solvers.CMAES(5, -np.ones(5), np.ones(5), implementation="fast")
