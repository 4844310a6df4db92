"""The GA's breeding step as Warp kernels, for a population that lives on a device.

Two sources of random numbers:

- ``DeviceBreeding.breed`` (random="host"): the host draws every random number, in the same
  order as the NumPy breeding, so the stream and with it the result are the same. Only the
  work proportional to the population runs on the device: selection copies, crossover,
  mutation, trust region and projection. What crosses the bus per generation is the draws
  (~1.7 bytes per gene: crossover bits, mutation positions and normal draws, scaled on the
  device) instead of the whole float64 population (8 bytes per gene). Every operation is a
  float64 copy, one float64 addition or a min/max, so the device population is bit-identical
  to the NumPy one (tests/test_solvers.py).
- ``DeviceBreeding.breed_counter`` (random="device"): the device draws them with Warp's
  counter-based PCG. Each draw is a hash of (a per-generation seed, the index of the
  tournament or gene it serves), so it depends on no thread order. Two launches breed a
  generation and nothing else crosses the bus: the losses go up (8 bytes per individual) and
  the host draws two seeds. Same seed ⇒ same populations on the same device. The stream is not
  NumPy's, so the populations differ from the host path's; their statistics are the same
  (tests/test_ga_device_random.py).
"""

from __future__ import annotations

import numpy as np
import warp as wp


@wp.kernel(enable_backward=False)
def _select_and_cross(
    elite: int,
    population_in: wp.array3d(dtype=wp.float64),
    elite_rows_in: wp.array2d(dtype=int),
    mothers_in: wp.array2d(dtype=int),
    fathers_in: wp.array2d(dtype=int),
    mask_bits_in: wp.array(dtype=wp.uint8),
    crossing_in: wp.array2d(dtype=wp.uint8),
    population_out: wp.array3d(dtype=wp.float64),
):
    """Elites copied; child c takes each gene from its father where the crossover bit is set
    (bit k of the draw is bit 7 - k % 8 of byte k // 8, as np.unpackbits reads it)."""
    p, i, g = wp.tid()
    if i < elite:
        population_out[p, i, g] = population_in[p, elite_rows_in[p, i], g]
    else:
        c = i - elite
        n_children = mothers_in.shape[1]
        bit = (p * n_children + c) * population_in.shape[2] + g
        source = mothers_in[p, c]
        if crossing_in[p, c] != wp.uint8(0):
            if (int(mask_bits_in[bit // 8]) >> (7 - bit % 8)) & 1 != 0:
                source = fathers_in[p, c]
        population_out[p, i, g] = population_in[p, source, g]


@wp.kernel(enable_backward=False)
def _scale_steps(
    dim: int,
    positions_in: wp.array(dtype=wp.int64),
    normals_in: wp.array(dtype=wp.float64),
    sigma_in: wp.array(dtype=wp.float64),
    steps_out: wp.array(dtype=wp.float64),
):
    """steps_out[j] = normal * sigma of the gene's coordinate. A kernel of its own: fused into
    the addition below, the compiler could contract the two into one FMA (not bit-identical)."""
    j = wp.tid()
    steps_out[j] = normals_in[j] * sigma_in[int(positions_in[j] % wp.int64(dim))]


@wp.kernel(enable_backward=False)
def _mutate(
    elite: int,
    n_children: int,
    positions_in: wp.array(dtype=wp.int64),
    steps_in: wp.array(dtype=wp.float64),
    population_out: wp.array3d(dtype=wp.float64),
):
    """population_out[child gene at flat position] += step (positions are distinct: no races)."""
    j = wp.tid()
    d = wp.int64(population_out.shape[2])
    per_problem = wp.int64(n_children) * d
    pos = positions_in[j]
    p = int(pos // per_problem)
    rest = pos - wp.int64(p) * per_problem
    population_out[p, elite + int(rest // d), int(rest % d)] += steps_in[j]


@wp.kernel(enable_backward=False)
def _bound(
    elite: int,
    trust_region: wp.float64,
    columns_in: wp.array(dtype=int),
    lower_in: wp.array(dtype=wp.float64),
    upper_in: wp.array(dtype=wp.float64),
    population_in: wp.array3d(dtype=wp.float64),
    mothers_in: wp.array2d(dtype=int),
    population_out: wp.array3d(dtype=wp.float64),
):
    """The bounded columns: children within +- trust_region of their mother's value (when
    trust_region > 0), then every row clipped onto [lower, upper]."""
    p, i, k = wp.tid()
    g = columns_in[k]
    x = population_out[p, i, g]
    if trust_region > wp.float64(0.0) and i >= elite:
        ref = population_in[p, mothers_in[p, i - elite], g]
        x = wp.min(wp.max(x, ref - trust_region), ref + trust_region)
    population_out[p, i, g] = wp.min(wp.max(x, lower_in[k]), upper_in[k])


@wp.kernel(enable_backward=False)
def _gather_rows(population_in: wp.array3d(dtype=wp.float64), rows_in: wp.array(dtype=int),
                 out: wp.array2d(dtype=wp.float64)):
    p, g = wp.tid()
    out[p, g] = population_in[p, rows_in[p], g]


# ---- random="device": counter-based draws (Warp's PCG hash of seed and counter) --------------------
@wp.func
def _finite_or_inf(x: wp.float64):
    out = x
    if not wp.isfinite(x):
        out = wp.float64(wp.inf)
    return out


@wp.kernel(enable_backward=False)
def _rank_and_tournaments(
    seed: int,
    elite: int,
    tournament: int,
    crossover_rate: float,
    losses_in: wp.array2d(dtype=wp.float64),
    elite_rows_out: wp.array2d(dtype=int),
    mothers_out: wp.array2d(dtype=int),
    fathers_out: wp.array2d(dtype=int),
    crossing_out: wp.array2d(dtype=int),
):
    """Thread (p, i): the elite slot of row i (its rank by (loss, index), if below elite), and for
    child i (< n - elite) two tournaments of `tournament` uniform contenders (the first of the
    smallest losses wins, NaN counting as +inf) and whether it crosses over."""
    p, i = wp.tid()
    n = losses_in.shape[1]
    li = _finite_or_inf(losses_in[p, i])
    rank = int(0)
    for j in range(n):
        lj = _finite_or_inf(losses_in[p, j])
        if lj < li or (lj == li and j < i):
            rank += 1
    if rank < elite:
        elite_rows_out[p, rank] = i
    if i < n - elite:
        state = wp.rand_init(seed, p * n + i)
        for parent in range(2):
            best = int(wp.randi(state, 0, n))
            for _ in range(tournament - 1):
                c = int(wp.randi(state, 0, n))
                if _finite_or_inf(losses_in[p, c]) < _finite_or_inf(losses_in[p, best]):
                    best = c
            if parent == 0:
                mothers_out[p, i] = best
            else:
                fathers_out[p, i] = best
        crossing_out[p, i] = int(wp.randf(state) < crossover_rate)


@wp.kernel(enable_backward=False)
def _breed_genes(
    seed: int,
    elite: int,
    mutation_rate: float,
    trust_region: wp.float64,
    sigma_in: wp.array(dtype=wp.float64),
    bounded_in: wp.array(dtype=int),
    lower_in: wp.array(dtype=wp.float64),
    upper_in: wp.array(dtype=wp.float64),
    population_in: wp.array3d(dtype=wp.float64),
    elite_rows_in: wp.array2d(dtype=int),
    mothers_in: wp.array2d(dtype=int),
    fathers_in: wp.array2d(dtype=int),
    crossing_in: wp.array2d(dtype=int),
    population_out: wp.array3d(dtype=wp.float64),
):
    """Gene (p, i, g): elites copied; a child takes each gene from its father with probability
    1/2 where it crosses over (else from its mother), adds sigma_g N(0, 1) with probability
    mutation_rate, stays within trust_region of its mother's value (bounded columns, when > 0)
    and is clipped onto [lower_g, upper_g] — the NumPy breeding's steps, in its order."""
    p, i, g = wp.tid()
    if i < elite:
        population_out[p, i, g] = population_in[p, elite_rows_in[p, i], g]
        return
    c = i - elite
    n_children = mothers_in.shape[1]
    dim = population_in.shape[2]
    state = wp.rand_init(seed, (p * n_children + c) * dim + g)
    mother = population_in[p, mothers_in[p, c], g]
    x = mother
    take_father = wp.randf(state) < 0.5
    if crossing_in[p, c] != 0 and take_father:
        x = population_in[p, fathers_in[p, c], g]
    if wp.randf(state) < mutation_rate:
        x += wp.float64(wp.randn(state)) * sigma_in[g]
    if trust_region > wp.float64(0.0) and bounded_in[g] != 0:
        x = wp.min(wp.max(x, mother - trust_region), mother + trust_region)
    population_out[p, i, g] = wp.min(wp.max(x, lower_in[g]), upper_in[g])


class DeviceBreeding:
    """Population buffers (P, n, dim) float64 on `device` and the kernels that breed them."""

    def __init__(self, population: np.ndarray, lower: np.ndarray, upper: np.ndarray, sigma: np.ndarray, elite: int,
                 trust_region: float | None, device):
        self.device = wp.get_device(device)
        self.population = wp.array(population, dtype=wp.float64, device=self.device)
        self.spare = wp.empty_like(self.population)
        self.elite = elite
        self.trust_region = 0.0 if trust_region is None else float(trust_region)
        # the columns the NumPy path touches: project() clips those with a finite bound; the
        # trust region touches the bounded ones, which are among them
        cols = np.flatnonzero(np.isfinite(lower) | np.isfinite(upper)).astype(np.int32)
        bounded = np.isfinite(lower[cols]) & np.isfinite(upper[cols])
        if self.trust_region and not np.all(bounded):
            raise ValueError("the device GA's trust region needs every clipped column to be bounded on both sides")
        dev = self.device
        self.sigma = wp.array(sigma, dtype=wp.float64, device=dev)
        self.columns = wp.array(cols, dtype=int, device=dev)
        self.lower = wp.array(lower[cols], dtype=wp.float64, device=dev)
        self.upper = wp.array(upper[cols], dtype=wp.float64, device=dev)
        # random="device" reads every column's bounds (+-inf where unbounded)
        self.lower_all = wp.array(lower, dtype=wp.float64, device=dev)
        self.upper_all = wp.array(upper, dtype=wp.float64, device=dev)
        self.bounded_all = wp.array((np.isfinite(lower) & np.isfinite(upper)).astype(np.int32), dtype=int, device=dev)
        self._parents = None

    def breed(self, plan) -> None:
        """Next generation into the spare buffer from plan (a ga.Breeding), then swap."""
        elite_rows, mothers, fathers, positions, normals = (plan.elite_rows, plan.mothers, plan.fathers, plan.positions,
                                                            plan.normals)
        mask_bytes, crossing = plan.mask_bytes, plan.crossing
        P, n, d = self.population.shape
        dev = self.device
        up = lambda a, dtype: wp.array(np.ascontiguousarray(a), dtype=dtype, device=dev)  # noqa: E731
        mothers_wp = up(mothers, int)
        wp.launch(_select_and_cross, dim=(P, n, d),
                  inputs=[self.elite, self.population, up(elite_rows, int), mothers_wp, up(fathers, int),
                          up(mask_bytes, wp.uint8), up(crossing, wp.uint8)],
                  outputs=[self.spare], device=dev)
        if len(positions):
            positions_wp = up(positions, wp.int64)
            steps = wp.empty(len(positions), dtype=wp.float64, device=dev)
            wp.launch(_scale_steps, dim=len(positions), inputs=[d, positions_wp, up(normals, wp.float64), self.sigma],
                      outputs=[steps], device=dev)
            wp.launch(_mutate, dim=len(positions), inputs=[self.elite, n - self.elite, positions_wp, steps],
                      outputs=[self.spare], device=dev)
        if self.columns.shape[0]:
            wp.launch(_bound, dim=(P, n, self.columns.shape[0]),
                      inputs=[self.elite, wp.float64(self.trust_region), self.columns, self.lower, self.upper,
                              self.population, mothers_wp],
                      outputs=[self.spare], device=dev)
        self.population, self.spare = self.spare, self.population

    def breed_counter(self, losses: np.ndarray, seeds: tuple[int, int], tournament: int, crossover_rate: float,
                      mutation_rate: float) -> None:
        """Next generation from device-drawn random numbers (seeds: one for the tournaments, one for
        the genes), then swap."""
        P, n, d = self.population.shape
        dev = self.device
        if self._parents is None:
            k = n - self.elite
            self._parents = [wp.zeros((P, max(self.elite, 1)), dtype=int, device=dev)] + \
                [wp.zeros((P, k), dtype=int, device=dev) for _ in range(3)]
        elite_rows, mothers, fathers, crossing = self._parents
        losses_wp = wp.array(np.ascontiguousarray(losses, np.float64), dtype=wp.float64, device=dev)
        wp.launch(_rank_and_tournaments, dim=(P, n),
                  inputs=[int(seeds[0]), self.elite, tournament, float(crossover_rate), losses_wp],
                  outputs=[elite_rows, mothers, fathers, crossing], device=dev)
        wp.launch(_breed_genes, dim=(P, n, d),
                  inputs=[int(seeds[1]), self.elite, float(mutation_rate), wp.float64(self.trust_region), self.sigma,
                          self.bounded_all, self.lower_all, self.upper_all, self.population, elite_rows, mothers,
                          fathers, crossing],
                  outputs=[self.spare], device=dev)
        self.population, self.spare = self.spare, self.population

    def rows(self, index: np.ndarray) -> np.ndarray:
        """population[p, index[p]] for every problem, (P, dim) on the host."""
        P, _, d = self.population.shape
        out = wp.empty((P, d), dtype=wp.float64, device=self.device)
        wp.launch(_gather_rows, dim=(P, d), inputs=[self.population, wp.array(index.astype(np.int32), dtype=int,
                                                                              device=self.device)],
                  outputs=[out], device=self.device)
        return out.numpy()
