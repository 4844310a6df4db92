"""CMA-ES through ``cma.CMAEvolutionStrategy`` (pycma), one instance per problem, evaluated in lockstep.

Bounds go to pycma's ``bounds`` option (its boundary handler repairs samples into the box;
infinite bounds for the weights mean unbounded). This differs from the gradient solver,
which projects (clips) after each step. The separable (diagonal) variant ``CMA_diagonal``
is the default above 100 dimensions, where full covariance learning would be slow.
pycma treats seed 0 as "from the clock", so the seed given to pycma is ``seed + 1``.
"""

from __future__ import annotations

import cma
import numpy as np

from .base import Solver, check_float, check_int


class CMAES(Solver):
    name = "cmaes"

    def __init__(self, dim, lower, upper, *, popsize: int | None = None, sigma0: float = 1.0,
                 diagonal: bool | None = None, **kwargs):
        super().__init__(dim, lower, upper, **kwargs)
        self.popsize = check_int("popsize", popsize, 2) if popsize is not None else 4 + int(3 * np.log(self.dim))
        self.sigma0 = check_float("sigma0", sigma0)
        self.diagonal = self.dim > 100 if diagonal is None else bool(diagonal)
        bounds = [np.where(np.isfinite(self.lower), self.lower, -np.inf).tolist(),
                  np.where(np.isfinite(self.upper), self.upper, np.inf).tolist()]
        options = {
            "popsize": self.popsize, "seed": self.seed + 1, "bounds": bounds, "CMA_stds": self.scale.tolist(),
            "CMA_diagonal": self.diagonal, "verbose": -9, "maxiter": np.inf, "tolfun": 0.0, "tolflatfitness": 10**9,
            "tolx": 1e-14, "tolstagnation": 10**9,
        }
        np.random.seed(self.seed + 1)  # pycma samples from numpy's global generator
        self.strategies = [cma.CMAEvolutionStrategy(self.project(x0).tolist(), self.sigma0, dict(options))
                           for x0 in self.x0]
        self._asked = None
        self._means = None

    def ask(self) -> np.ndarray:
        X = np.stack([np.asarray(es.ask()) for es in self.strategies])
        if self.trust_region is not None:
            self._means = np.stack([np.asarray(es.mean) for es in self.strategies])
            X = self.limit_morphology_step(X, self._means[:, None])
        self._asked = self.project(X)
        return self._asked.copy()

    def tell(self, losses, grads=None) -> None:
        if self._asked is None:
            raise ValueError("tell() called before ask()")
        losses, _ = self._check_tell(self._asked, losses)
        self._record_best(self._asked, losses)
        # pycma needs finite values: worst-ranked stand-in for +inf
        finite_max = np.where(np.isfinite(losses), losses, -np.inf).max(axis=1, keepdims=True)
        stand_in = np.where(np.isfinite(finite_max), np.abs(finite_max) * 2 + 1e6, 1e12)
        values = np.where(np.isfinite(losses), losses, stand_in)
        for es, X, f in zip(self.strategies, self._asked, values):
            es.tell(list(X), f.tolist())
        self._asked = None
        self.generation += 1

    def stop(self) -> bool:
        return all(bool(es.stop()) for es in self.strategies)
