"""Gradient health: the toolkit's gradients against float64 central differences, per parameter
class and as a function of horizon, and the gradient norms against horizon.

``gradcheck(problem, X)`` evaluates, for every horizon asked, the gradient of the problem's
loss (``value_and_grad``: the float32 kernels) and compares its directional derivatives along
random directions within each parameter class (the link lengths; each layer's weights and
biases) with central differences of the float64 reference rollout (``reference.py``, step
1e-6 in scaled units: exact to ~1e-8; under contact="mujoco" its steps are MuJoCo C's). A class whose relative error grows with the horizon, or
whose gradient norm explodes or vanishes, is reported as such.
"""

from __future__ import annotations

import numpy as np

from .checks import INTEGRATORS, check_seed, in_range
from .reference import reference_loss

DEFAULT_HORIZONS = (0.25, 0.5, 1.0, 2.0)  # s


def parameter_classes(batch) -> dict[str, np.ndarray]:
    """name -> boolean mask over the design vector: 'link_lengths' (co-design), then 'W1', 'b1', ..."""
    classes = {}
    if batch.n_morph:
        mask = np.zeros(batch.dim, bool)
        mask[:2] = True
        classes["link_lengths"] = mask
    i = batch.n_morph
    for layer, (fan_out, fan_in) in enumerate(batch.policy.layer_shapes(), start=1):
        for name, size in ((f"W{layer}", fan_out * fan_in), (f"b{layer}", fan_out)):
            mask = np.zeros(batch.dim, bool)
            mask[i:i + size] = True
            classes[name] = mask
            i += size
    return classes


def _with_horizon(batch, horizon: float):
    from .objective import ProblemBatch

    c = batch.rollout.config
    integrator = next(name for name, code in INTEGRATORS.items() if code == c.integrator)
    return ProblemBatch(batch.scene, batch.targets, batch.condition, policy=batch.policy, morphology=batch.morphology,
                        dt=batch.dt, horizon=horizon, integrator=integrator, lambda_coll=batch.lambda_coll,
                        penalty_margin=c.margin, penalty_smoothness=c.smooth, q0=c.q0, qd0=c.qd0,
                        device=batch.device, contact=batch.contact, contact_model=batch.contact_model)


def gradcheck(problem, X=None, horizons=DEFAULT_HORIZONS, directions: int = 3, step: float = 1e-6,
              seed: int = 0, tolerance: float = 1e-3) -> dict:
    """A report (dict, JSON-ready): per horizon and parameter class, the largest and median
    relative error of the directional derivatives against float64 central differences, the
    fraction of them within `tolerance`, and the mean gradient norm of the class. X: design rows (P, n, dim) for a ProblemBatch or (n, dim)
    for an Objective (default: each problem's documented initial design, weights x3 for brisk
    motions)."""
    batch = getattr(problem, "batch", problem)
    rng = np.random.default_rng(check_seed(seed))
    if X is None:
        X = np.stack([batch.x0(s) for s in range(2)])[None].repeat(batch.n_problems, 0)
        X[..., batch.n_morph:] *= 3.0
    X = np.asarray(X, np.float64)
    X = X[None] if X.ndim == 2 else X
    horizons = [float(in_range("horizon", h, high=60.0)) for h in horizons]
    directions = int(in_range("directions", directions, high=100))
    step = float(in_range("step", step, high=1e-2))
    tolerance = float(in_range("tolerance", tolerance, high=1.0))
    classes = parameter_classes(batch)
    P, n, dim = X.shape
    report = {"horizons": horizons, "step": step, "directions": directions, "rows": int(P * n),
              "tolerance": tolerance, "contact": batch.contact,
              "classes": {name: {"max_relative_error": [], "median_relative_error": [], "fraction_within": [],
                                 "gradient_norm": []} for name in classes}}
    for horizon in horizons:
        problem_h = _with_horizon(batch, horizon)
        _, grad = problem_h.value_and_grad(X)
        steps = problem_h.horizon_steps
        for name, mask in classes.items():
            d = np.zeros((directions, P, n, dim))
            d[..., mask] = rng.standard_normal((directions, P, n, int(mask.sum()))) * batch.scale[mask]
            d /= np.linalg.norm(d / np.where(batch.scale > 0, batch.scale, 1), axis=-1, keepdims=True)
            auto = (grad[None] * d).sum(-1)  # (directions, P, n)
            shifted = np.concatenate([(X[None] + step * d), (X[None] - step * d)])  # (2 directions, P, n, dim)
            batched = shifted.transpose(1, 0, 2, 3).reshape(P, 2 * directions * n, dim)
            losses = reference_loss(problem_h, batched, steps).reshape(P, 2 * directions, n).transpose(1, 0, 2)
            fd = (losses[:directions] - losses[directions:]) / (2 * step)
            error = np.abs(auto - fd) / np.maximum(np.abs(fd), 1e-12)
            entry = report["classes"][name]
            entry["max_relative_error"].append(float(error.max()))
            entry["median_relative_error"].append(float(np.median(error)))
            entry["fraction_within"].append(float(np.mean(error <= tolerance)))
            entry["gradient_norm"].append(float(np.linalg.norm(grad[..., mask], axis=-1).mean()))
    for entry in report["classes"].values():
        norms = np.asarray(entry["gradient_norm"])
        ratio = norms[-1] / max(norms[0], 1e-30)
        entry["norm_growth"] = float(ratio)  # last horizon's norm over the first's
        entry["verdict"] = ("exploding" if ratio > 1e3 else "vanishing" if ratio < 1e-3 else "bounded")
    return report


def plot(report: dict, path: str) -> str:
    """Two panels against horizon: relative error and gradient norm per class; returns the PNG path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (err_ax, norm_ax) = plt.subplots(1, 2, figsize=(10, 4))
    for name, entry in report["classes"].items():
        err_ax.plot(report["horizons"], entry["max_relative_error"], marker="o", label=name)
        norm_ax.plot(report["horizons"], entry["gradient_norm"], marker="o", label=name)
    for ax, label in ((err_ax, "largest relative error vs float64 central differences"),
                      (norm_ax, "mean gradient norm of the class")):
        ax.set_xlabel("horizon (s)")
        ax.set_ylabel(label, fontsize=8)
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    err_ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
