"""Genetic algorithm as in the paper: each individual encodes link lengths and controller weights.

Per generation: elitism (the best ``elite`` survive unchanged), tournament selection of
parents, uniform crossover, Gaussian mutation with separate scales for the bounded
coordinates (morphology) and the unbounded ones (weights), projection onto the bounds.
All P problems evolve in lockstep with vectorised numpy (no loop over problems).
"""

from __future__ import annotations

import numpy as np

from .base import Solver, check_float, check_int


class GA(Solver):
    name = "ga"

    def __init__(self, dim, lower, upper, *, popsize: int = 64, elite: int = 2, tournament: int = 3,
                 crossover_rate: float = 0.9, mutation_rate: float = 0.1, sigma_weights: float = 0.5,
                 sigma_morphology: float = 0.5, init_sigma: float = 1.0, **kwargs):
        super().__init__(dim, lower, upper, **kwargs)
        self.popsize = check_int("popsize", popsize, 2)
        self.elite = check_int("elite", elite, 0, self.popsize - 1)
        self.tournament = check_int("tournament", tournament, 1, self.popsize)
        self.crossover_rate = check_float("crossover_rate", crossover_rate, 0.0, 1.0, inclusive_low=True)
        self.mutation_rate = check_float("mutation_rate", mutation_rate, 0.0, 1.0)
        self.sigma = np.where(self.bounded, check_float("sigma_morphology", sigma_morphology),
                              check_float("sigma_weights", sigma_weights)) * self.scale
        init = check_float("init_sigma", init_sigma, inclusive_low=True)
        P, n = self.n_problems, self.popsize
        noise = self.rng.standard_normal((P, n, self.dim)) * init * self.scale
        noise[:, 0] = 0.0  # individual 0 is the given starting point
        self.population = self.project(self.x0[:, None] + noise)
        self.losses = None

    def ask(self) -> np.ndarray:
        return self.population.copy()

    def tell(self, losses, grads=None) -> None:
        losses, _ = self._check_tell(self.population, losses)
        self._record_best(self.population, losses)
        self.population = self._next_generation(self.population, losses)
        self.generation += 1

    def _next_generation(self, pop: np.ndarray, losses: np.ndarray) -> np.ndarray:
        P, n, d = pop.shape
        rows = np.arange(P)[:, None]
        order = np.argsort(losses, axis=1, kind="stable")
        elites = pop[rows, order[:, : self.elite]]
        n_children = n - self.elite

        def select(count):
            contenders = self.rng.integers(0, n, size=(P, count, self.tournament))
            winner = np.argmin(losses[rows[:, :, None], contenders], axis=2)
            return np.take_along_axis(contenders, winner[:, :, None], axis=2)[:, :, 0]

        mothers = pop[rows, select(n_children)]
        fathers = pop[rows, select(n_children)]
        cross = self.rng.random((P, n_children, 1)) < self.crossover_rate
        mask = (self.rng.random((P, n_children, d)) < 0.5) & cross
        children = np.where(mask, fathers, mothers)
        mutate = self.rng.random((P, n_children, d)) < self.mutation_rate
        children = children + mutate * self.rng.standard_normal((P, n_children, d)) * self.sigma
        children = self.limit_morphology_step(children, mothers)
        return self.project(np.concatenate([elites, children], axis=1))
