"""Analytic test objectives (sphere, Rosenbrock) that follow the objective protocol."""

from __future__ import annotations

import numpy as np


class _Analytic:
    """bounded: how many leading coordinates have the bounds +-bound (default all); the rest are
    unbounded, like the controller weights of the arm (for solvers that treat the two apart)."""

    def __init__(self, dim: int = 5, bound: float = 5.0, x0=None, bounded: int | None = None):
        self.dim = int(dim)
        self.lower = np.full(self.dim, -bound)
        self.upper = np.full(self.dim, bound)
        if bounded is not None:
            self.lower[bounded:], self.upper[bounded:] = -np.inf, np.inf
        self.scale = np.full(self.dim, 0.5)
        self._x0 = np.full(self.dim, 2.0) if x0 is None else np.asarray(x0, float)

    def x0(self, seed: int = 0):
        return self._x0.copy()

    def metrics(self, X):
        return {"loss": self.evaluate(X)}


class Sphere(_Analytic):
    """f(x) = sum x^2, minimum 0 at the origin."""

    def evaluate(self, X):
        return np.sum(np.asarray(X) ** 2, axis=-1)

    def value_and_grad(self, X):
        X = np.asarray(X)
        return self.evaluate(X), 2 * X


class Rosenbrock(_Analytic):
    """f(x) = sum 100 (x_{i+1} - x_i^2)^2 + (1 - x_i)^2, minimum 0 at (1, ..., 1)."""

    def __init__(self, dim: int = 5, bound: float = 5.0, x0=None, bounded: int | None = None):
        super().__init__(dim, bound, np.zeros(dim) if x0 is None else x0, bounded)

    def evaluate(self, X):
        X = np.asarray(X)
        return np.sum(100 * (X[..., 1:] - X[..., :-1] ** 2) ** 2 + (1 - X[..., :-1]) ** 2, axis=-1)

    def value_and_grad(self, X):
        X = np.asarray(X)
        a = X[..., 1:] - X[..., :-1] ** 2
        g = np.zeros_like(X)
        g[..., :-1] += -400 * X[..., :-1] * a - 2 * (1 - X[..., :-1])
        g[..., 1:] += 200 * a
        return self.evaluate(X), g
