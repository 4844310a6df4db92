"""Finite-difference helpers shared by the gradient tests (float32 kernels: steps chosen deliberately)."""

import numpy as np


def richardson_directional(f, X, D, h):
    """Central differences of f along D at steps h and h/2, Richardson-extrapolated (error O(h^4))."""
    fd_h = (f(X + h * D) - f(X - h * D)) / (2 * h)
    fd_h2 = (f(X + 0.5 * h * D) - f(X - 0.5 * h * D)) / h
    return (4.0 * fd_h2 - fd_h) / 3.0


def relative_error(analytic, numeric, floor):
    return np.abs(analytic - numeric) / np.maximum(np.maximum(np.abs(analytic), np.abs(numeric)), floor)
