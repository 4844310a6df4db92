"""Adam's step, the trust region, the projection and the hybrid's selection as Warp kernels, for a
population that lives on a device (imported only when a solver runs there; ``import solvers``
stays free of Warp).

The math is that of ``updates.py`` and ``Adam.tell`` / ``Hybrid._select`` in float64, one
thread per coordinate; the one reduction (each row's gradient norm) is a sequential sum per
row, so a run is deterministic on its device. It differs from NumPy's pairwise sum in the last
bits only where the norm clips (tests/test_device_solvers.py holds the two paths together).
"""

from __future__ import annotations

import numpy as np
import warp as wp

f64 = wp.float64


@wp.kernel(enable_backward=False)
def _scaled_norms(grads: wp.array3d(dtype=f64), scale: wp.array(dtype=f64), learned: wp.array(dtype=wp.int32),
                  norms: wp.array2d(dtype=f64)):
    """norms[p, i] = |grads[p, i] * scale| over the learned coordinates (non-finite entries as 0)."""
    p, i = wp.tid()
    acc = f64(0.0)
    for d in range(grads.shape[2]):
        g = grads[p, i, d]
        if learned[d] != 0 and wp.isfinite(g):
            gs = g * scale[d]
            acc += gs * gs
    norms[p, i] = wp.sqrt(acc)


@wp.kernel(enable_backward=False)
def _adam_step(grads: wp.array3d(dtype=f64), norms: wp.array2d(dtype=f64), ok: wp.array2d(dtype=wp.int32),
               scale: wp.array(dtype=f64), lower: wp.array(dtype=f64), upper: wp.array(dtype=f64),
               bounded: wp.array(dtype=wp.int32), learned: wp.array(dtype=wp.int32), max_norm: f64, lr: f64,
               b1: f64, b2: f64, eps: f64, bias1: f64, bias2: f64, trust: f64,
               x: wp.array3d(dtype=f64), m: wp.array3d(dtype=f64), v: wp.array3d(dtype=f64)):
    """One projected-Adam step of coordinate d of row (p, i), in place (see Adam.tell)."""
    p, i, d = wp.tid()
    g = f64(0.0)
    if ok[p, i] != 0 and learned[d] != 0 and wp.isfinite(grads[p, i, d]):
        g = grads[p, i, d] * scale[d]
        if max_norm > f64(0.0):
            g = g * wp.min(f64(1.0), max_norm / wp.max(norms[p, i], f64(1.0e-30)))
    mi = b1 * m[p, i, d] + (f64(1.0) - b1) * g
    vi = b2 * v[p, i, d] + (f64(1.0) - b2) * (g * g)  # NumPy's order of operations, throughout
    m[p, i, d] = mi
    v[p, i, d] = vi
    if ok[p, i] != 0:
        old = x[p, i, d]
        update = (mi / bias1) / (wp.sqrt(vi / bias2) + eps)
        new = old - lr * scale[d] * update
        if trust > f64(0.0) and bounded[d] != 0:
            new = wp.min(wp.max(new, old - trust), old + trust)
        x[p, i, d] = wp.min(wp.max(new, lower[d]), upper[d])


@wp.kernel(enable_backward=False)
def _gather_rows(x: wp.array3d(dtype=f64), idx: wp.array(dtype=wp.int32), out: wp.array2d(dtype=f64)):
    p, d = wp.tid()
    out[p, d] = x[p, idx[p], d]


@wp.kernel(enable_backward=False)
def _replace_rows(losers: wp.array2d(dtype=wp.int32), parents: wp.array2d(dtype=wp.int32),
                  noise: wp.array3d(dtype=f64), sigma: wp.array(dtype=f64), scale: wp.array(dtype=f64),
                  lower: wp.array(dtype=f64), upper: wp.array(dtype=f64), bounded: wp.array(dtype=wp.int32),
                  trust: f64, x: wp.array3d(dtype=f64), m: wp.array3d(dtype=f64), v: wp.array3d(dtype=f64)):
    """Row losers[p, j] <- row parents[p, j] (x mutated by sigma * scale * noise, projected, within
    the trust region of the parent; Adam moments copied): Hybrid._select on the device."""
    p, j, d = wp.tid()
    dst = losers[p, j]
    src = parents[p, j]
    parent = x[p, src, d]
    child = wp.min(wp.max(parent + sigma[d] * (noise[p, j, d] * scale[d]), lower[d]), upper[d])
    if trust > f64(0.0) and bounded[d] != 0:
        child = wp.min(wp.max(child, parent - trust), parent + trust)
    # every (p, j, d) reads its parent before any row is written: losers and parents are disjoint
    x[p, dst, d] = child
    m[p, dst, d] = m[p, src, d]
    v[p, dst, d] = v[p, src, d]


def gather_rows(x: wp.array, idx: np.ndarray) -> np.ndarray:
    """(P, dim) host copy of x[p, idx[p]] for a (P, n, dim) float64 device array (only those rows cross)."""
    out = wp.empty((x.shape[0], x.shape[2]), dtype=f64, device=x.device)
    wp.launch(_gather_rows, dim=out.shape, inputs=[x, wp.array(idx.astype(np.int32), dtype=wp.int32, device=x.device)],
              outputs=[out], device=x.device)
    return out.numpy()


class DevicePopulation:
    """X (P, n, dim), Adam moments m, v and the per-coordinate constants on one Warp device."""

    def __init__(self, X: np.ndarray, scale, lower, upper, bounded, learned, trust_region, device):
        self.device = wp.get_device(device)
        dev = self.device
        self.x = wp.array(np.ascontiguousarray(X, np.float64), dtype=f64, device=dev)
        self.m = wp.zeros(X.shape, dtype=f64, device=dev)
        self.v = wp.zeros(X.shape, dtype=f64, device=dev)
        self.norms = wp.zeros(X.shape[:2], dtype=f64, device=dev)
        as64 = lambda a: wp.array(np.asarray(a, np.float64), dtype=f64, device=dev)  # noqa: E731
        as32 = lambda a: wp.array(np.asarray(a).astype(np.int32), dtype=wp.int32, device=dev)  # noqa: E731
        self.scale, self.lower, self.upper = as64(scale), as64(lower), as64(upper)
        self.bounded, self.learned = as32(bounded), as32(learned)
        self.trust = f64(-1.0 if trust_region is None else trust_region)

    def adam_step(self, grads: wp.array, ok: np.ndarray, lr: float, max_grad_norm: float | None, count: int,
                  b1: float = 0.9, b2: float = 0.999, eps: float = 1e-8) -> None:
        dev = self.device
        ok_wp = wp.array(ok.astype(np.int32), dtype=wp.int32, device=dev)
        if max_grad_norm is not None:
            wp.launch(_scaled_norms, dim=self.norms.shape, inputs=[grads, self.scale, self.learned],
                      outputs=[self.norms], device=dev)
        wp.launch(_adam_step, dim=self.x.shape, device=dev, inputs=[
            grads, self.norms, ok_wp, self.scale, self.lower, self.upper, self.bounded, self.learned,
            f64(-1.0 if max_grad_norm is None else max_grad_norm), f64(lr), f64(b1), f64(b2), f64(eps),
            f64(1 - b1 ** count), f64(1 - b2 ** count), self.trust], outputs=[self.x, self.m, self.v])

    def rows(self, idx: np.ndarray) -> np.ndarray:
        return gather_rows(self.x, idx)

    def replace_rows(self, losers: np.ndarray, parents: np.ndarray, noise: np.ndarray, sigma: np.ndarray) -> None:
        dev = self.device
        to32 = lambda a: wp.array(np.ascontiguousarray(a, np.int32), dtype=wp.int32, device=dev)  # noqa: E731
        wp.launch(_replace_rows, dim=noise.shape, device=dev, inputs=[
            to32(losers), to32(parents), wp.array(np.ascontiguousarray(noise), dtype=f64, device=dev),
            wp.array(np.asarray(sigma, np.float64), dtype=f64, device=dev), self.scale, self.lower, self.upper,
            self.bounded, self.trust], outputs=[self.x, self.m, self.v])
