"""Hybrid: evolution over the bounded coordinates, gradient steps on the unbounded ones.

Blind to the arm: it sees only which coordinates have finite bounds (for the arm, the
morphology) and which do not (the controller weights). A population of ``popsize`` individuals
per problem; every generation each individual takes one projected-Adam step on its unbounded
coordinates (one ``value_and_grad`` per generation, charged like Adam's); every
``select_every`` generations the worse ``1 - survivors`` of the population are replaced by
copies of survivors (coordinates and Adam moments: the trained controller is inherited) whose
bounded coordinates are mutated (Gaussian, ``sigma_morphology`` x scale, projected), and, when
``sigma_weights`` > 0, whose unbounded ones are jittered.

Why this shape and not gradient-refined GA offspring: a GA child's weights come from crossover
of two parents and lose the descent made so far, while Adam needs tens of steps from one
start to pay off (docs/results.md, "Gradient versus evolution"); here selection acts on the
body only and every controller keeps its trajectory of steps.
"""

from __future__ import annotations

import numpy as np

from .base import Solver, check_float, check_int, on_device
from .updates import AdamState, adam_init, projected_adam_step


class Hybrid(Solver):
    name = "hybrid"
    uses_gradients = True
    population_option = "popsize"

    def __init__(self, dim, lower, upper, *, popsize: int = 8, lr: float = 0.05, max_grad_norm: float | None = 100.0,
                 select_every: int = 10, survivors: float = 0.5, sigma_morphology: float = 0.5,
                 sigma_weights: float = 0.0, init_sigma: float = 1.0, total_steps: int | None = None, device=None,
                 **kwargs):
        super().__init__(dim, lower, upper, **kwargs)
        self.popsize = check_int("popsize", popsize, 2)
        self.lr = check_float("lr", lr)
        self.max_grad_norm = None if max_grad_norm is None else check_float("max_grad_norm", max_grad_norm)
        self.select_every = check_int("select_every", select_every, 1)
        self.survivors = check_float("survivors", survivors, 0.0, 1.0)
        self.sigma_morphology = check_float("sigma_morphology", sigma_morphology, inclusive_low=True)
        self.sigma_weights = check_float("sigma_weights", sigma_weights, inclusive_low=True)
        init = check_float("init_sigma", init_sigma, inclusive_low=True)
        self.total_steps = total_steps  # accepted like Adam's (minimize passes it); the rate is constant
        noise = self.rng.standard_normal((self.n_problems, self.popsize, self.dim)) * init * self.scale
        noise[:, 0] = 0.0  # individual 0 is the given starting point
        self.X = self.project(self.x0[:, None] + noise)
        self.state = adam_init(self.X.shape)
        self._learned = ~self.bounded  # the coordinates the gradient steps move
        self._device = on_device(self, device, learned=self._learned)

    def ask(self):
        return self._device.x if self._device is not None else self.X.copy()

    def tell(self, X, losses, grads=None) -> None:
        if self._device is not None:
            self._device.adam_step(grads, np.isfinite(losses), self.lr, self.max_grad_norm, self.generation + 1)
            if (self.generation + 1) % self.select_every == 0:
                self._select(losses)
            return
        self.X, self.state = projected_adam_step(self.X, np.where(self._learned, grads, 0.0), self.state,
                                                 np.isfinite(losses)[..., None], self.lr, self.scale,
                                                 self.max_grad_norm, self.lower, self.upper)
        if (self.generation + 1) % self.select_every == 0:  # the base advances generation after tell
            self._select(losses)

    def _select(self, losses: np.ndarray) -> None:
        """Replace the worse individuals by mutated copies of the better ones (all problems at once)."""
        P, n = losses.shape
        keep = max(1, int(round(self.survivors * n)))
        if keep >= n:
            return
        order = np.argsort(losses, axis=1, kind="stable")  # +inf (NaN) last
        losers = order[:, keep:]
        parents = np.take_along_axis(order[:, :keep], self.rng.integers(0, keep, (P, n - keep)), axis=1)
        rows = np.arange(P)[:, None]
        sigma = np.where(self.bounded, self.sigma_morphology, self.sigma_weights)
        if self._device is not None:  # the same draws, applied on the device
            self._device.replace_rows(losers, parents, self.rng.standard_normal((P, n - keep, self.dim)), sigma)
            return
        noise = self.rng.standard_normal((P, n - keep, self.dim)) * self.scale
        children = self.project(self.X[rows, parents] + sigma * noise)
        self.X[rows, losers] = self.limit_morphology_step(children, self.X[rows, parents])
        m, v = self.state.m.copy(), self.state.v.copy()
        m[rows, losers], v[rows, losers] = m[rows, parents], v[rows, parents]
        self.state = AdamState(m, v, self.state.count)
