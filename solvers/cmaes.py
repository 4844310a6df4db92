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

IMPLEMENTATIONS = ("auto", "pycma", "batched")


def _pycma():
    """pycma, imported where a strategy is made: with SciPy installed, its import takes over a
    second, which every command would pay through the solver registry."""
    import cma

    return cma


def _step_size_adaptation():
    """pycma switches from CSA to two-point adaptation (TPA) at 300 dimensions; CSA in every
    dimension keeps one algorithm for both implementations (and for the arm's 1444-1446
    dimensions)."""
    return _pycma().sigma_adaptation.CMAAdaptSigmaCSA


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
                from .cmaes_device import DeviceSeparableCMA

                self._device = DeviceSeparableCMA(self.engine, self.lower, self.upper, self.bounded, self.trust_region,
                                                  self.popsize, device)
            return
        bounds = [np.where(np.isfinite(self.lower), self.lower, -np.inf).tolist(),
                  np.where(np.isfinite(self.upper), self.upper, np.inf).tolist()]
        options = {
            "popsize": self.popsize, "seed": self.seed + 1, "bounds": bounds, "CMA_stds": self.scale.tolist(),
            "CMA_diagonal": self.diagonal, "verbose": -9, "maxiter": np.inf, "tolfun": 0.0, "tolflatfitness": 10**9,
            "tolx": 1e-14, "tolstagnation": 10**9, "AdaptSigma": _step_size_adaptation(),
        }
        np.random.seed(self.seed + 1)  # pycma samples from numpy's global generator
        self.strategies = [_pycma().CMAEvolutionStrategy(self.project(x0).tolist(), self.sigma0, dict(options))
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


class SeparableCMA:
    """pycma's separable CMA-ES update (``CMA_diagonal=True``) for P problems at once.

    State per problem: mean (P, N), step size sigma (P,), diagonal scaling (P, N) (the sampling
    standard deviations are sigma * scaling; pycma's ``sigma_vec.scaling``), evolution paths
    pc and ps (P, N). The strategy parameters (recombination and active weights, cc, c1, cmu,
    cs, damps) are read from a pycma instance of the same dimension and population.
    """

    def __init__(self, mean: np.ndarray, sigma0: float, scaling: np.ndarray, popsize: int):
        P, N = mean.shape
        template = _pycma().CMAEvolutionStrategy(np.zeros(N).tolist(), sigma0, {
            "CMA_diagonal": True, "popsize": popsize, "verbose": -9, "seed": 1, "AdaptSigma": _step_size_adaptation()})
        sp = template.sp
        sp.weights.finalize_negative_weights(N, sp.c1_sep, sp.cmu_sep, pos_def=False)
        template.adapt_sigma.initialize(template)
        self.weights = np.asarray(sp.weights, np.float64)  # (popsize,), the negative ones active
        self.mu, self.mueff = int(sp.weights.mu), float(sp.weights.mueff)
        self.cc, self.c1, self.cmu = float(sp.cc_sep), float(sp.c1_sep), float(sp.cmu_sep)
        self.cs, self.damps = float(template.adapt_sigma.cs), float(template.adapt_sigma.damps)
        self.chi_n = float(_pycma().utilities.math.Mh.chiN(N))
        self.N = N
        self.mean = np.array(mean, np.float64)
        self.sigma = np.full(P, float(sigma0))
        self.scaling = np.broadcast_to(np.asarray(scaling, np.float64), (P, N)).copy()
        self.pc = np.zeros((P, N))
        self.ps = np.zeros((P, N))
        self.iteration = 0

    def sample(self, z: np.ndarray) -> np.ndarray:
        """Candidates (P, n, N) from standard normal z (P, n, N)."""
        return self.mean[:, None] + (self.sigma[:, None] * self.scaling)[:, None] * z

    def update(self, X: np.ndarray, losses: np.ndarray) -> None:
        """One generation from the evaluated candidates X (P, n, N) and their losses (P, n)."""
        self.iteration += 1
        order = np.argsort(losses, axis=1, kind="stable")
        pop = np.take_along_axis(X, order[..., None], axis=1)
        mean_old = self.mean
        self.mean = np.einsum("i,pij->pj", self.weights[:self.mu], pop[:, :self.mu])
        shift = (self.mean - mean_old) / self.scaling / self.sigma[:, None]
        self.ps = (1 - self.cs) * self.ps + np.sqrt(self.cs * (2 - self.cs)) * np.sqrt(self.mueff) * shift
        squared = np.sum(self.ps ** 2, axis=1) / (1 - (1 - self.cs) ** (2 * self.iteration))
        hsig = (squared / self.N - 1 < 1 + 4.0 / (self.N + 1)).astype(np.float64)
        c1a = self.c1 * (1 - (1 - hsig ** 2) * self.cc * (2 - self.cc))
        self.pc = (1 - self.cc) * self.pc + (hsig * np.sqrt(self.cc * (2 - self.cc) * self.mueff))[:, None] * shift
        # exponential update of the scaling from the path and the sorted steps, log(2) x weights
        steps = (pop - mean_old[:, None]) / (self.sigma[:, None] * self.scaling)[:, None]
        w_steps = np.log(2) * self.cmu * self.weights  # (n,)
        w_path = np.log(2) * c1a  # (P,)
        z2_average = w_path[:, None] * self.pc ** 2 + np.einsum("i,pij->pj", w_steps, steps ** 2)
        self.scaling = self.scaling * np.exp((z2_average - (w_path + w_steps.sum())[:, None]) / 2)
        s = np.clip((np.linalg.norm(self.ps, axis=1) / self.chi_n - 1) * self.cs / self.damps, -1.0, 1.0)
        self.sigma = self.sigma * np.exp(s)
