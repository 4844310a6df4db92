"""Genetic algorithm as in the paper: each individual encodes link lengths and controller weights.

Per generation: elitism (the best ``elite`` survive unchanged), tournament selection of
parents, uniform crossover, Gaussian mutation with separate scales for the bounded
coordinates (morphology) and the unbounded ones (weights), projection onto the bounds.
All P problems evolve in lockstep with vectorised numpy (no loop over problems).

``device``: breed on a Warp device instead (the population then lives there and ``ask``
returns a ``wp.array`` for an objective that accepts one). The default "auto" does so when the
objective runs on a GPU and accepts device arrays.

``random``: who draws the random numbers of a device GA (solvers/ga_breeding.py). With "host",
the host draws them in the NumPy path's order, so the populations are bit-identical to the
NumPy GA's. With "device", the device draws them (counter-based): nothing but the losses
crosses the bus, and same seed ⇒ same result on the same device. The default "auto" picks
"device" on a GPU and "host" elsewhere. The NumPy GA, with no device, is the CPU reference.
"""

from __future__ import annotations

import dataclasses

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .base import Solver, check_float, check_int


RANDOM_SOURCES = ("auto", "host", "device")



@dataclasses.dataclass(frozen=True)
class RandomDraws:
    """Every random number of one generation, drawn before its losses are known."""

    contenders: list  # two (P, n_children, tournament) arrays of row indices: the mothers' and fathers' tournaments
    mask_bytes: np.ndarray  # uniform crossover: one bit per gene, packed (np.unpackbits order)
    crossing: np.ndarray  # (P, n_children) bool: the child is crossed at all
    positions: np.ndarray  # sorted flat indices of the mutated genes of the (P, n_children, d) children
    normals: np.ndarray  # a standard normal draw per mutated gene (times its coordinate's sigma: the step)


@dataclasses.dataclass(frozen=True)
class Breeding:
    """One generation's breeding inputs: per-problem row indices (P, k) of the elite, the mothers
    and the fathers (tournament winners), and the draws of RandomDraws."""

    elite_rows: np.ndarray
    mothers: np.ndarray
    fathers: np.ndarray
    mask_bytes: np.ndarray
    crossing: np.ndarray
    positions: np.ndarray
    normals: np.ndarray

class GA(Solver):
    name = "ga"

    def __init__(self, dim, lower, upper, *, popsize: int = 64, elite: int = 2, tournament: int = 3,
                 crossover_rate: float = 0.9, mutation_rate: float = 0.1, sigma_weights: float = 0.5,
                 sigma_morphology: float = 0.5, init_sigma: float = 1.0, device="auto", random: str = "auto", **kwargs):
        super().__init__(dim, lower, upper, **kwargs)
        self.popsize = check_int("popsize", popsize, 2)
        self.elite = check_int("elite", elite, 0, self.popsize - 1)
        self.tournament = check_int("tournament", tournament, 1, self.popsize)
        self.crossover_rate = check_float("crossover_rate", crossover_rate, 0.0, 1.0, inclusive_low=True)
        self.mutation_rate = check_float("mutation_rate", mutation_rate, 0.0, 1.0)
        self.sigma = np.where(self.bounded, check_float("sigma_morphology", sigma_morphology),
                              check_float("sigma_weights", sigma_weights)) * self.scale
        init = check_float("init_sigma", init_sigma, inclusive_low=True)
        if random not in RANDOM_SOURCES:
            raise ValueError(f"random is {random!r}; expected one of {', '.join(RANDOM_SOURCES)}")
        P, n = self.n_problems, self.popsize
        noise = self.rng.standard_normal((P, n, self.dim)) * init * self.scale
        noise[:, 0] = 0.0  # individual 0 is the given starting point
        self.population = self.project(self.x0[:, None] + noise)
        self._spare = self._children = self._fathers = self._executor = None
        self._device = None
        self._prefetched = self._draw_thread = None
        if device is not None and device != "auto":  # "auto" without an objective: the host
            from .ga_breeding import DeviceBreeding

            self._device = DeviceBreeding(self.population, self.lower, self.upper, self.sigma, self.elite,
                                          self.trust_region, device)
            self.population = None
            on_gpu = self._device.device.is_cuda
            self.random = "device" if random == "device" or (random == "auto" and on_gpu) else "host"
        else:
            self.random = "host"  # the NumPy GA draws on the host whatever was asked
        # threads pay off only for large populations x genomes (memory-bound copies)
        self._threads = max(1, min(os.cpu_count() or 1, 8)) if self.n_problems * self.popsize * self.dim >= 1 << 20 else 1

    def ask(self):
        """The current population (P, popsize, dim): a read-only view, or the device's wp.array
        (the GA keeps evolving its buffer; do not write to it)."""
        if self._device is not None:
            return self._device.population
        view = self.population.view()
        view.flags.writeable = False
        return view

    def tell(self, X, losses, grads=None) -> None:
        if self._device is not None and self.random == "device":
            seeds = self.rng.integers(0, 2**31 - 1, size=2)  # the generation's tournaments and genes
            self._device.breed_counter(losses, seeds, self.tournament, self.crossover_rate, self.mutation_rate)
        elif self._device is not None:
            shape = self._device.population.shape
            self._device.breed(self._draws(losses, *shape))  # steps scaled there
            self._prefetch_draws(*shape)
        else:
            self.population, self._spare = self._next_generation(self.population, losses, self._spare), self.population

    def _random_draws(self, P: int, n: int, d: int) -> "RandomDraws":
        """Every random number of one generation, in one fixed order; none depends on the losses,
        so the device path draws them while the objective runs (same stream, same numbers)."""
        n_children = n - self.elite
        contenders = [self.rng.integers(0, n, size=(P, n_children, self.tournament)) for _ in range(2)]
        # uniform crossover: one random bit per gene (cheaper than a float draw per gene)
        mask_bytes = np.frombuffer(self.rng.bytes((P * n_children * d + 7) // 8), dtype=np.uint8)
        crossing = (self.rng.random((P * n_children, 1), dtype=np.float32) < self.crossover_rate).reshape(P, n_children)
        # Gaussian mutation of each gene with probability mutation_rate: the gaps between
        # mutated genes are geometric, so drawing them gives the exact Bernoulli pattern
        hit = self._bernoulli_positions(P * n_children * d, self.mutation_rate)
        normal = self.rng.standard_normal(hit.size)  # times sigma of the gene's coordinate: the step
        return RandomDraws(contenders, mask_bytes, crossing, hit, normal)

    def _draws(self, losses: np.ndarray, P: int, n: int, d: int) -> "Breeding":
        """One generation's breeding inputs: the random draws, with the tournaments decided by the losses."""
        if self._prefetched is not None:
            draws, self._prefetched = self._prefetched.result(), None
        else:
            draws = self._random_draws(P, n, d)
        rows = np.arange(P)[:, None, None]
        order = np.argsort(losses, axis=1, kind="stable")
        mothers, fathers = (np.take_along_axis(c, np.argmin(losses[rows, c], axis=2)[:, :, None], axis=2)[:, :, 0]
                            for c in draws.contenders)  # tournament winners
        return Breeding(order[:, :self.elite], mothers, fathers, draws.mask_bytes, draws.crossing, draws.positions,
                        draws.normals)

    def _prefetch_draws(self, P: int, n: int, d: int) -> None:
        """Draw the next generation's random numbers in a background thread (numpy releases the
        GIL) while the device evaluates; _draws waits for them, so the order never changes."""
        if self._draw_thread is None:
            self._draw_thread = ThreadPoolExecutor(1, thread_name_prefix="ga-draws")
        self._prefetched = self._draw_thread.submit(self._random_draws, P, n, d)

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
        plan = self._draws(losses, P, n, d)
        elite_rows, mothers, fathers, hit = plan.elite_rows, plan.mothers, plan.fathers, plan.positions
        step = plan.normals * self.sigma[hit % d]
        mothers, fathers = rows * n + mothers, rows * n + fathers  # rows of the flat population
        mask = np.unpackbits(plan.mask_bytes)[: P * n_children * d].reshape(P, n_children, d).view(bool)
        mask &= plan.crossing[:, :, None]
        split = np.searchsorted(hit, np.arange(P + 1) * (n_children * d))
        flat_pop = pop.reshape(P * n, d)

        def breed(lo: int, hi: int) -> None:
            out[lo:hi, : self.elite] = pop[rows[lo:hi], elite_rows[lo:hi]]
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
