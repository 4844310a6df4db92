"""CMA-ES: pycma (``cma.CMAEvolutionStrategy``, one instance per problem) or pycma's separable
update batched over all problems in NumPy.

``implementation="pycma"``: bounds go to pycma's ``bounds`` option (its boundary handler
repairs samples into the box; infinite bounds for the weights mean unbounded). The separable
(diagonal) variant ``CMA_diagonal`` is the default above 100 dimensions, where full covariance
learning would be slow. pycma treats seed 0 as "from the clock", so its seed is ``seed + 1``.

``implementation="batched"`` (the default where the separable variant is used): the same
update as pycma's ``CMA_diagonal`` (recombination, the paths, active weights, the exponential
update of the diagonal scaling and CSA, with the strategy parameters read from pycma; both
implementations use CSA in every dimension, where pycma alone would switch to TPA at 300), for all P
problems at once, so its cost does not grow with a per-instance Python overhead (pycma's is
~11 ms per instance and generation at 1446 dimensions). It samples with its own generator and
repairs samples into the box by projection, then updates from the repaired points. A test
holds it equal, step for step on identical samples, to pycma (tests/test_cmaes_batched.py).

``device``: the batched engine on a Warp device (solvers/cmaes_device.py). The candidates
then stay there, and ``ask`` returns a ``wp.array`` for an objective that accepts one. The
default "auto" does so when the objective runs on a GPU and accepts device arrays. The
normal draws are then the device's counter-based ones. pycma always runs on the host.
"""

from __future__ import annotations

import numpy as np

from .base import Solver, check_float, check_int
from .separable_cma import SeparableCMA, pycma, step_size_adaptation

IMPLEMENTATIONS = ("auto", "pycma", "batched")


class CMAES(Solver):
    name = "cmaes"

    def __init__(self, dim, lower, upper, *, popsize: int | None = None, sigma0: float = 1.0,
                 diagonal: bool | None = None, implementation: str = "auto", device="auto", **kwargs):
        super().__init__(dim, lower, upper, **kwargs)
        self.popsize = check_int("popsize", popsize, 2) if popsize is not None else 4 + int(3 * np.log(self.dim))
        self.sigma0 = check_float("sigma0", sigma0)
        self.diagonal = self.dim > 100 if diagonal is None else bool(diagonal)
        if implementation not in IMPLEMENTATIONS:
            raise ValueError(f"implementation={implementation!r} is unknown; allowed: {list(IMPLEMENTATIONS)}")
        if implementation == "batched" and not self.diagonal:
            raise ValueError("implementation='batched' is the separable CMA-ES: it needs diagonal=True "
                             f"(or dim > 100; dim is {self.dim})")
        self.implementation = ("batched" if self.diagonal else "pycma") if implementation == "auto" else implementation
        self._asked = None
        self._device = None
        if self.implementation == "batched":
            self.engine = SeparableCMA(self.project(self.x0), self.sigma0, self.scale, self.popsize)
            if device is not None and device != "auto":  # "auto" without an objective: the host
                from .cmaes_device import DeviceSeparableCMA  # Warp only for a population on a device

                self._device = DeviceSeparableCMA(self.engine, self.lower, self.upper, self.bounded, self.trust_region,
                                                  self.popsize, device)
            return
        bounds = [np.where(np.isfinite(self.lower), self.lower, -np.inf).tolist(),
                  np.where(np.isfinite(self.upper), self.upper, np.inf).tolist()]
        options = {
            "popsize": self.popsize, "seed": self.seed + 1, "bounds": bounds, "CMA_stds": self.scale.tolist(),
            "CMA_diagonal": self.diagonal, "verbose": -9, "maxiter": np.inf, "tolfun": 0.0, "tolflatfitness": 10**9,
            "tolx": 1e-14, "tolstagnation": 10**9, "AdaptSigma": step_size_adaptation(),
        }
        np.random.seed(self.seed + 1)  # pycma samples from numpy's global generator
        self.strategies = [pycma().CMAEvolutionStrategy(self.project(x0).tolist(), self.sigma0, dict(options))
                           for x0 in self.x0]

    def means(self) -> np.ndarray:
        """(P, dim) the current means of the search distributions."""
        if self._device is not None:
            return self._device.means()
        if self.implementation == "batched":
            return self.engine.mean.copy()
        return np.stack([np.asarray(es.mean) for es in self.strategies])

    def ask(self):
        """Candidates (P, popsize, dim): a NumPy array, or the device engine's wp.array (do not
        write to it; the next ask overwrites it)."""
        if self._device is not None:
            self._asked = self._device.sample(self._device.draw(self.rng.integers(0, 2**31 - 1)))
            return self._asked
        if self.implementation == "batched":
            X = self.engine.sample(self.rng.standard_normal((self.n_problems, self.popsize, self.dim)))
        else:
            X = np.stack([np.asarray(es.ask()) for es in self.strategies])
        if self.trust_region is not None:
            X = self.limit_morphology_step(X, self.means()[:, None])
        self._asked = self.project(X)
        return self._asked.copy()

    def tell(self, X, losses, grads=None) -> None:
        if self._asked is None:
            raise ValueError("tell() called before ask()")
        if self._device is not None:
            self._device.update(self._asked, losses)
            self._asked = None
            return
        if self.implementation == "batched":
            self.engine.update(self._asked, losses)  # +inf ranks last, as the stand-in below does
            self._asked = None
            return
        # pycma needs finite values: worst-ranked stand-in for +inf
        finite_max = np.where(np.isfinite(losses), losses, -np.inf).max(axis=1, keepdims=True)
        stand_in = np.where(np.isfinite(finite_max), np.abs(finite_max) * 2 + 1e6, 1e12)
        values = np.where(np.isfinite(losses), losses, stand_in)
        for es, x, f in zip(self.strategies, self._asked, values):
            es.tell(list(x), f.tolist())
        self._asked = None

    def stop(self) -> bool:
        if self.implementation == "batched":
            return False  # budgets end the run (pycma's own criteria are switched off above too)
        return all(bool(es.stop()) for es in self.strategies)
