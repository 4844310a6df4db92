"""pycma's separable CMA-ES update (``CMA_diagonal=True``) batched over P problems in NumPy: the
engine of ``CMAES(implementation="batched")`` on the host, and the reference of its device twin
(cmaes_device.py)."""

from __future__ import annotations

import numpy as np


def pycma():
    """pycma, imported where a strategy is made: with SciPy installed, its import takes over a
    second, which every command would pay through the solver registry."""
    import cma

    return cma


def step_size_adaptation():
    """pycma switches from CSA to two-point adaptation (TPA) at 300 dimensions; CSA in every
    dimension keeps one algorithm for both implementations (and for the arm's 1444-1446
    dimensions)."""
    return pycma().sigma_adaptation.CMAAdaptSigmaCSA


class SeparableCMA:
    """pycma's separable CMA-ES update (``CMA_diagonal=True``) for P problems at once.

    State per problem: mean (P, N), step size sigma (P,), diagonal scaling (P, N) (the sampling
    standard deviations are sigma * scaling; pycma's ``sigma_vec.scaling``), evolution paths
    pc and ps (P, N). The strategy parameters (recombination and active weights, cc, c1, cmu,
    cs, damps) are read from a pycma instance of the same dimension and population.
    """

    def __init__(self, mean: np.ndarray, sigma0: float, scaling: np.ndarray, popsize: int):
        P, N = mean.shape
        template = pycma().CMAEvolutionStrategy(np.zeros(N).tolist(), sigma0, {
            "CMA_diagonal": True, "popsize": popsize, "verbose": -9, "seed": 1, "AdaptSigma": step_size_adaptation()})
        sp = template.sp
        sp.weights.finalize_negative_weights(N, sp.c1_sep, sp.cmu_sep, pos_def=False)
        template.adapt_sigma.initialize(template)
        self.weights = np.asarray(sp.weights, np.float64)  # (popsize,), the negative ones active
        self.mu, self.mueff = int(sp.weights.mu), float(sp.weights.mueff)
        self.cc, self.c1, self.cmu = float(sp.cc_sep), float(sp.c1_sep), float(sp.cmu_sep)
        self.cs, self.damps = float(template.adapt_sigma.cs), float(template.adapt_sigma.damps)
        self.chi_n = float(pycma().utilities.math.Mh.chiN(N))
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
