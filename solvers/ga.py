"""Genetic algorithm as in the paper: each individual encodes link lengths and controller weights.

Per generation: elitism (the best ``elite`` survive unchanged), tournament selection of
parents, uniform crossover, Gaussian mutation with separate scales for the bounded
coordinates (morphology) and the unbounded ones (weights), projection onto the bounds.
All P problems evolve in lockstep with vectorised numpy (no loop over problems).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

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
        self._spare = self._children = self._fathers = self._executor = None
        # threads pay off only for large populations x genomes (memory-bound copies)
        self._threads = max(1, min(os.cpu_count() or 1, 8)) if self.n_problems * self.popsize * self.dim >= 1 << 20 else 1

    def ask(self) -> np.ndarray:
        """The current population (P, popsize, dim), read-only (the GA keeps evolving its buffer)."""
        view = self.population.view()
        view.flags.writeable = False
        return view

    def tell(self, losses, grads=None) -> None:
        losses, _ = self._check_tell(self.population, losses)
        self._record_best(self.population, losses)
        self.population, self._spare = self._next_generation(self.population, losses, self._spare), self.population
        self.generation += 1

    def _next_generation(self, pop: np.ndarray, losses: np.ndarray, out: np.ndarray | None) -> np.ndarray:
        """Next population written into `out` (a reused buffer: large fresh arrays cost page faults).

        Every random number is drawn first, in one fixed order; the memory-bound copying (the
        genomes are ~1400 wide) then runs over slices of the problems in parallel threads (numpy
        releases the GIL), so the result does not depend on the number of threads."""
        P, n, d = pop.shape
        n_children = n - self.elite
        if out is None:
            out = np.empty_like(pop)
        if self._children is None:
            self._children = np.empty((P, n_children, d))
            self._fathers = np.empty((P, n_children, d))
        rows = np.arange(P)[:, None]
        order = np.argsort(losses, axis=1, kind="stable")

        def select(count):
            contenders = self.rng.integers(0, n, size=(P, count, self.tournament))
            winner = np.argmin(losses[rows[:, :, None], contenders], axis=2)
            chosen = np.take_along_axis(contenders, winner[:, :, None], axis=2)[:, :, 0]
            return rows * n + chosen  # (P, count) rows of the flat population

        mothers, fathers = select(n_children), select(n_children)
        # uniform crossover: one random bit per gene (cheaper than a float draw per gene)
        bits = np.unpackbits(np.frombuffer(self.rng.bytes((P * n_children * d + 7) // 8), dtype=np.uint8))
        mask = bits[: P * n_children * d].reshape(P, n_children, d).view(bool)
        mask &= (self.rng.random((P * n_children, 1), dtype=np.float32) < self.crossover_rate).reshape(P, n_children, 1)
        # Gaussian mutation of each gene with probability mutation_rate: the gaps between
        # mutated genes are geometric, so drawing them gives the exact Bernoulli pattern
        hit = self._bernoulli_positions(P * n_children * d, self.mutation_rate)
        step = self.rng.standard_normal(hit.size) * self.sigma[hit % d]
        split = np.searchsorted(hit, np.arange(P + 1) * (n_children * d))
        flat_pop = pop.reshape(P * n, d)

        def breed(lo: int, hi: int) -> None:
            out[lo:hi, : self.elite] = pop[rows[lo:hi], order[lo:hi, : self.elite]]
            children = np.take(flat_pop, mothers[lo:hi], axis=0, out=self._children[lo:hi], mode="clip")
            parents = children.copy() if self.trust_region is not None else None
            np.take(flat_pop, fathers[lo:hi], axis=0, out=self._fathers[lo:hi], mode="clip")
            np.copyto(children, self._fathers[lo:hi], where=mask[lo:hi])
            a, b = split[lo], split[hi]
            children.reshape(-1)[hit[a:b] - lo * n_children * d] += step[a:b]
            if self.trust_region is not None:
                children = self.limit_morphology_step(children, parents)
            out[lo:hi, self.elite:] = children
            self.project(out[lo:hi], inplace=True)

        bounds = np.linspace(0, P, min(P, self._threads) + 1).astype(int)
        if len(bounds) == 2:
            breed(0, P)
        else:
            list(self._pool().map(lambda lh: breed(*lh), zip(bounds[:-1], bounds[1:])))
        return out

    def _pool(self) -> ThreadPoolExecutor:
        if self._executor is None:
            self._executor = ThreadPoolExecutor(self._threads, thread_name_prefix="ga")
        return self._executor

    def _bernoulli_positions(self, size: int, rate: float) -> np.ndarray:
        """Sorted indices i < size, each included independently with probability rate."""
        if rate >= 1.0:
            return np.arange(size)
        expected = size * rate
        draws = int(expected + 6 * np.sqrt(expected) + 16)
        positions = np.cumsum(self.rng.geometric(rate, size=draws)) - 1
        while positions[-1] < size:  # rare: extend the process
            more = np.cumsum(self.rng.geometric(rate, size=draws)) + positions[-1]
            positions = np.concatenate([positions, more])
        return positions[positions < size]
