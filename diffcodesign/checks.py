"""Argument checks at the package's boundary: each raises ValueError naming the value and what is allowed."""

from __future__ import annotations

import math

import numpy as np

from .kernels.dynamics import INTEGRATOR_EULER, INTEGRATOR_RK4

INTEGRATORS = {"euler": INTEGRATOR_EULER, "rk4": INTEGRATOR_RK4}
MAX_DT = 0.05  # s


def plain(value):
    """A value as it should read in a message: numpy scalars and arrays as plain numbers and lists."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def finite(name: str, value) -> None:
    if not np.all(np.isfinite(np.asarray(value, dtype=float))):
        raise ValueError(f"{name}={plain(value)!r} must be finite (got NaN or inf)")


def finite_pair(name: str, value) -> tuple[float, float]:
    """Two finite numbers (a point, a pose, a pair of parameters)."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={plain(value)!r} must be 2 finite numbers") from None
    if arr.shape != (2,):
        raise ValueError(f"{name}={plain(value)!r} must be 2 finite numbers (got {arr.size})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}={plain(value)!r} must be 2 finite numbers (got NaN or inf)")
    return float(arr[0]), float(arr[1])


def world_pairs(name: str, value, n: int) -> np.ndarray:
    """(n, 2) float64 from one pair (shared by every world) or n pairs (one a world), all finite."""
    arr = np.asarray(value, dtype=float) if not isinstance(value, str) else np.array([np.nan])
    if arr.ndim == 2:
        if arr.shape != (n, 2) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} has shape {arr.shape}; expected 2 finite numbers or ({n}, 2) of them")
        return arr.copy()
    return np.tile(np.array(finite_pair(name, value)), (n, 1))


def in_range(name: str, value, low: float = 0.0, high: float = math.inf, inclusive_low: bool = False):
    """A finite number (or array of numbers) in (low, high], or [low, high] with inclusive_low;
    returned as a float (or a float64 array)."""
    interval = f"{'[' if inclusive_low else '('}{low:g}, {high:g}]"
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}={plain(value)!r} must be a number in {interval}") from None
    inside = np.isfinite(v) & (v <= high) & ((v >= low) if inclusive_low else (v > low))
    if not np.all(inside):
        raise ValueError(f"{name}={plain(value)!r} must be in {interval}")
    return float(v) if v.ndim == 0 else v


def check_seed(seed) -> int:
    """A random seed: an integer >= 0 (None, negative or fractional seeds are refused)."""
    try:
        ok = not isinstance(seed, bool) and float(seed).is_integer() and int(seed) >= 0
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ValueError(f"seed={plain(seed)!r} must be an integer >= 0")
    return int(seed)


def check_dt(dt) -> float:
    return in_range("dt", dt, 0.0, MAX_DT)


def integrator_id(name: str) -> int:
    if name not in INTEGRATORS:
        raise ValueError(f"integrator={name!r} is unknown; allowed: {sorted(INTEGRATORS)}")
    return INTEGRATORS[name]
