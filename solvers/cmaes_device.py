"""The batched separable CMA-ES (separable_cma.SeparableCMA) as Warp kernels, for a device objective.

Imported only when a solver runs on a device (``import solvers`` stays free of Warp). The
NumPy engine keeps its state on the host and samples there. A GPU objective then received
~60 MB of candidates per generation at 81 x 64 x 1446, and the host spent ~0.35 s per
generation sampling and updating: 9 % of an H100 run was in the objective. Here the state
and the candidates stay on the device. The host sorts the losses (P x n numbers) and draws
one seed per generation, and nothing else crosses the bus.

The update is ``SeparableCMA.update`` line for line in float64: one thread per coordinate,
and one thread per problem for the two reductions (|ps|^2), each summed in coordinate order.
NumPy sums pairwise, so the two engines differ in the last bits only; fed the same normal
draws, they agree to 1e-12 (tests/test_cmaes_device.py). The draws themselves are
counter-based (Warp's PCG hash of a per-generation seed and the draw's index, Box-Muller in
float32): same seed ⇒ same run on the same device. They are not NumPy's stream.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .separable_cma import SeparableCMA
from .device_updates import gather_rows

f64 = wp.float64


@wp.kernel(enable_backward=False)
def _standard_normal(seed: int, z: wp.array3d(dtype=f64)):
    p, i, j = wp.tid()
    state = wp.rand_init(seed, (p * z.shape[1] + i) * z.shape[2] + j)
    z[p, i, j] = f64(wp.randn(state))


@wp.kernel(enable_backward=False)
def _sample(mean: wp.array2d(dtype=f64), sigma: wp.array(dtype=f64), scaling: wp.array2d(dtype=f64),
            z: wp.array3d(dtype=f64), trust: f64, bounded: wp.array(dtype=wp.int32), lower: wp.array(dtype=f64),
            upper: wp.array(dtype=f64), x: wp.array3d(dtype=f64)):
    """x = mean + sigma scaling z, the bounded coordinates within trust of the mean (when > 0),
    clipped onto the box (CMAES.ask's order)."""
    p, i, j = wp.tid()
    m = mean[p, j]
    v = m + (sigma[p] * scaling[p, j]) * z[p, i, j]
    if trust > f64(0.0) and bounded[j] != 0:
        v = wp.min(wp.max(v, m - trust), m + trust)
    x[p, i, j] = wp.min(wp.max(v, lower[j]), upper[j])


@wp.kernel(enable_backward=False)
def _recombine(x: wp.array3d(dtype=f64), order: wp.array2d(dtype=wp.int32), weights: wp.array(dtype=f64), mu: int,
               cs: f64, ps_gain: f64, mean_old: wp.array2d(dtype=f64), sigma: wp.array(dtype=f64),
               scaling: wp.array2d(dtype=f64), mean_new: wp.array2d(dtype=f64), shift: wp.array2d(dtype=f64),
               ps: wp.array2d(dtype=f64)):
    """The new mean (weighted best mu), the normalised shift and the step-size path, per (p, j)."""
    p, j = wp.tid()
    m = f64(0.0)
    for k in range(mu):
        m += weights[k] * x[p, order[p, k], j]
    mean_new[p, j] = m
    s = (m - mean_old[p, j]) / scaling[p, j] / sigma[p]
    shift[p, j] = s
    ps[p, j] = (f64(1.0) - cs) * ps[p, j] + ps_gain * s


@wp.kernel(enable_backward=False)
def _path_statistics(ps: wp.array2d(dtype=f64), cs: f64, iteration: int, c1: f64, cc: f64, chi_n: f64, damps: f64,
                     sigma: wp.array(dtype=f64), hsig_out: wp.array(dtype=f64), c1a_out: wp.array(dtype=f64),
                     sigma_out: wp.array(dtype=f64)):
    """Per problem: the stall flag hsig, the corrected rank-one rate c1a and the next step size."""
    p = wp.tid()
    n = ps.shape[1]
    total = f64(0.0)
    for j in range(n):
        total += ps[p, j] * ps[p, j]
    squared = total / (f64(1.0) - wp.pow(f64(1.0) - cs, f64(2.0 * float(iteration))))
    hsig = f64(0.0)
    if squared / f64(float(n)) - f64(1.0) < f64(1.0) + f64(4.0) / f64(float(n + 1)):
        hsig = f64(1.0)
    hsig_out[p] = hsig
    c1a_out[p] = c1 * (f64(1.0) - (f64(1.0) - hsig * hsig) * cc * (f64(2.0) - cc))
    s = (wp.sqrt(total) / chi_n - f64(1.0)) * cs / damps
    sigma_out[p] = sigma[p] * wp.exp(wp.min(wp.max(s, f64(-1.0)), f64(1.0)))


@wp.kernel(enable_backward=False)
def _adapt_scaling(x: wp.array3d(dtype=f64), order: wp.array2d(dtype=wp.int32), mean_old: wp.array2d(dtype=f64),
                   sigma: wp.array(dtype=f64), shift: wp.array2d(dtype=f64), hsig: wp.array(dtype=f64),
                   c1a: wp.array(dtype=f64), cc: f64, mueff: f64, w_steps: wp.array(dtype=f64), w_steps_sum: f64,
                   log2: f64, pc: wp.array2d(dtype=f64), scaling: wp.array2d(dtype=f64)):
    """The covariance path pc and the exponential update of the diagonal scaling, per (p, j)."""
    p, j = wp.tid()
    pcj = (f64(1.0) - cc) * pc[p, j] + (hsig[p] * wp.sqrt(cc * (f64(2.0) - cc) * mueff)) * shift[p, j]
    pc[p, j] = pcj
    denom = sigma[p] * scaling[p, j]
    acc = f64(0.0)
    for k in range(order.shape[1]):
        step = (x[p, order[p, k], j] - mean_old[p, j]) / denom
        acc += w_steps[k] * (step * step)
    w_path = log2 * c1a[p]
    z2_average = w_path * (pcj * pcj) + acc
    scaling[p, j] = scaling[p, j] * wp.exp((z2_average - (w_path + w_steps_sum)) / f64(2.0))


class DeviceSeparableCMA:
    """SeparableCMA's state and update on a Warp device; the strategy parameters come from a host
    SeparableCMA of the same size (which reads them from pycma)."""

    def __init__(self, host: SeparableCMA, lower: np.ndarray, upper: np.ndarray, bounded: np.ndarray,
                 trust_region: float | None, popsize: int, device):
        self.device = dev = wp.get_device(device)
        up = lambda a, dtype=f64: wp.array(np.ascontiguousarray(a), dtype=dtype, device=dev)  # noqa: E731
        self.host = host  # the constants only; its state is not advanced
        self.mean, self.mean_spare = up(host.mean), wp.empty_like(up(host.mean))
        self.sigma, self.sigma_spare = up(host.sigma), up(host.sigma)
        self.scaling, self.pc, self.ps = up(host.scaling), up(host.pc), up(host.ps)
        P, N = host.mean.shape
        self.shift = wp.zeros((P, N), dtype=f64, device=dev)
        self.hsig, self.c1a = wp.zeros(P, dtype=f64, device=dev), wp.zeros(P, dtype=f64, device=dev)
        self.weights = up(host.weights)
        w_steps = np.log(2) * host.cmu * host.weights  # SeparableCMA.update's expressions
        self.w_steps, self.w_steps_sum = up(w_steps), float(w_steps.sum())
        self.lower, self.upper = up(lower), up(upper)
        self.bounded = up(bounded.astype(np.int32), wp.int32)
        self.trust = 0.0 if trust_region is None else float(trust_region)
        self.z = wp.zeros((P, popsize, N), dtype=f64, device=dev)
        self.X = wp.zeros((P, popsize, N), dtype=f64, device=dev)
        self.iteration = 0

    def draw(self, seed: int) -> wp.array:
        """Standard normal draws (P, n, N) for the next sample, from the counter-based generator."""
        wp.launch(_standard_normal, dim=self.z.shape, inputs=[int(seed)], outputs=[self.z], device=self.device)
        return self.z

    def sample(self, z: wp.array) -> wp.array:
        """Candidates (P, n, N) on the device from normal draws z (a device array of that shape)."""
        wp.launch(_sample, dim=self.X.shape, inputs=[self.mean, self.sigma, self.scaling, z, f64(self.trust),
                                                     self.bounded, self.lower, self.upper],
                  outputs=[self.X], device=self.device)
        return self.X

    def update(self, X: wp.array, losses: np.ndarray) -> None:
        """One generation from the evaluated candidates X (the device array sample returned) and
        their losses (P, n) on the host (+inf ranks last)."""
        h, dev = self.host, self.device
        self.iteration += 1
        order = wp.array(np.argsort(losses, axis=1, kind="stable").astype(np.int32), dtype=wp.int32, device=dev)
        P, N = self.mean.shape
        gain = np.sqrt(h.cs * (2 - h.cs)) * np.sqrt(h.mueff)
        wp.launch(_recombine, dim=(P, N), inputs=[X, order, self.weights, h.mu, f64(h.cs), f64(gain), self.mean,
                                                  self.sigma, self.scaling],
                  outputs=[self.mean_spare, self.shift, self.ps], device=dev)
        wp.launch(_path_statistics, dim=P, inputs=[self.ps, f64(h.cs), self.iteration, f64(h.c1), f64(h.cc),
                                                   f64(h.chi_n), f64(h.damps), self.sigma],
                  outputs=[self.hsig, self.c1a, self.sigma_spare], device=dev)
        wp.launch(_adapt_scaling, dim=(P, N), inputs=[X, order, self.mean, self.sigma, self.shift, self.hsig,
                                                      self.c1a, f64(h.cc), f64(h.mueff), self.w_steps,
                                                      f64(self.w_steps_sum), f64(np.log(2))],
                  outputs=[self.pc, self.scaling], device=dev)
        self.mean, self.mean_spare = self.mean_spare, self.mean
        self.sigma, self.sigma_spare = self.sigma_spare, self.sigma

    def means(self) -> np.ndarray:
        return self.mean.numpy()

    def rows(self, index: np.ndarray) -> np.ndarray:
        """X[p, index[p]] of the last sample, (P, dim) on the host."""
        return gather_rows(self.X, index)
