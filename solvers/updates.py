"""Small composable update steps (after optax): each is a pure function on numpy arrays."""

from __future__ import annotations

import dataclasses
import math

import numpy as np


@dataclasses.dataclass
class AdamState:
    m: np.ndarray
    v: np.ndarray
    count: int = 0


def adam_init(shape) -> AdamState:
    return AdamState(np.zeros(shape), np.zeros(shape), 0)


def scale_by_adam(grads: np.ndarray, state: AdamState, b1=0.9, b2=0.999, eps=1e-8) -> tuple[np.ndarray, AdamState]:
    """Bias-corrected Adam direction (to be multiplied by -learning rate)."""
    m = b1 * state.m + (1 - b1) * grads
    v = b2 * state.v + (1 - b2) * grads**2
    count = state.count + 1
    m_hat = m / (1 - b1**count)
    v_hat = v / (1 - b2**count)
    return m_hat / (np.sqrt(v_hat) + eps), AdamState(m, v, count)


def clip_by_global_norm(grads: np.ndarray, max_norm: float | None, axis=-1) -> np.ndarray:
    """Rescale each row (last axis) whose norm exceeds max_norm."""
    if max_norm is None:
        return grads
    norm = np.linalg.norm(grads, axis=axis, keepdims=True)
    return grads * np.minimum(1.0, max_norm / np.maximum(norm, 1e-30))


def project_box(X: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    return np.clip(X, lower, upper)


def projected_adam_step(X, grads, state: AdamState, ok, lr: float, scale, max_grad_norm, lower, upper, limit=None):
    """One step of rows X (..., dim), the chain: gradient in scaled units (grads * scale) ->
    clip by global norm -> Adam -> x - lr * scale * update -> limit(proposal, X) (a trust
    region, optional) -> projection onto [lower, upper]. Rows where ok (..., 1) is False keep
    their X (their moments still decay). Returns (X, state)."""
    scaled = clip_by_global_norm(grads * scale, max_grad_norm)
    update, state = scale_by_adam(np.where(ok, scaled, 0.0), state)
    proposal = X - lr * scale * update
    if limit is not None:
        proposal = limit(proposal, X)
    return np.where(ok, project_box(proposal, lower, upper), X), state


def learning_rate(base: float, step: int, total: int | None, schedule: str = "constant", warmup: int = 0) -> float:
    """Constant, or cosine decay to 10% of base over `total` steps, after a linear warm-up."""
    if warmup and step < warmup:
        return base * (step + 1) / warmup
    if schedule == "constant" or not total:
        return base
    frac = min(1.0, (step - warmup) / max(1, total - warmup))
    return base * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * frac)))
