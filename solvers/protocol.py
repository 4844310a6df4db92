"""The objective contract every solver relies on, named in one place.

A solver never imports a simulator: it sees an object with the attributes below. The
required ones make the protocol (``typing.Protocol``, so any class with them fits, the arm's
``Objective``/``ProblemBatch`` and the analytic test problems alike); the optional ones are
looked up with ``optional(objective, name)``, which falls back to the documented default.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Objective(Protocol):
    """Required: a minimisation problem over a flat design vector."""

    dim: int  # length of a design vector
    lower: np.ndarray  # (dim,) lower bounds, -inf for an unbounded coordinate
    upper: np.ndarray  # (dim,) upper bounds, +inf for an unbounded coordinate

    def evaluate(self, X) -> np.ndarray:
        """Losses of the rows of X: (n, dim) -> (n,), or (P, n, dim) -> (P, n) when batched."""


@runtime_checkable
class GradientObjective(Objective, Protocol):
    """Required by gradient solvers (``uses_gradients``) in addition."""

    def value_and_grad(self, X) -> tuple[np.ndarray, np.ndarray]:
        """Losses as evaluate, and their gradients with the shape of X."""


# name -> (default, meaning, who reads it)
OPTIONAL_ATTRIBUTES: dict[str, tuple[Any, str, str]] = {
    "n_problems": (None, "P independent problems evaluated in lockstep; X is then (P, n, dim) (absent: one "
                         "problem, X is (n, dim))", "minimize, every solver"),
    "batch": (None, "for an objective of one problem (no n_problems): the same problem batched with P = 1, X "
                    "(1, n, dim), which minimize then drives (absent: minimize adds the axis itself)", "minimize"),
    "x0": (None, "x0(seed) -> (dim,) starting design (absent: the box centre, 0 where unbounded)",
           "Solver.from_objective"),
    "scale": (None, "(dim,) typical coordinate scale: mutation / sampling / step sizes are in these units (absent: "
                    "10 % of each bounded range, 1 elsewhere)", "Solver.from_objective"),
    "metrics": (None, "metrics(X) -> dict of per-row arrays, evaluated once at the end on the best designs",
                "minimize"),
    "counters": (None, "dict with 'rollouts' and 'steps' the objective has simulated (absent: n rows and "
                       "n x horizon_steps steps per call)", "minimize (budget accounting)"),
    "horizon_steps": (1, "simulated steps per row, for budgets in steps when counters is absent", "minimize"),
    "gradient_cost": (4.0, "rollout-equivalents charged for one value_and_grad row (absent: 4, reverse mode's "
                           "classic bound of about four evaluations)", "minimize (gradient solvers)"),
    "device": (None, "the Warp device the objective runs on", "GA, Adam, hybrid (device populations)"),
    "accepts_device_arrays": (False, "evaluate and value_and_grad take X as a float64 wp.array on `device` (read in "
                                     "place); value_and_grad then returns its gradient as a wp.array there too",
                              "GA, Adam, hybrid (device populations)"),
}


def optional(objective, name: str):
    """The objective's optional attribute `name`, or its documented default."""
    if name not in OPTIONAL_ATTRIBUTES:
        raise ValueError(f"{name!r} is not an optional attribute of the objective protocol; "
                         f"known: {sorted(OPTIONAL_ATTRIBUTES)}")
    return getattr(objective, name, OPTIONAL_ATTRIBUTES[name][0])


def check_objective(objective, needs_gradients: bool = False) -> None:
    """ValueError naming what is missing when `objective` does not satisfy the protocol."""
    protocol = GradientObjective if needs_gradients else Objective
    missing = [name for name in ("dim", "lower", "upper", "evaluate", "value_and_grad")
               if (name != "value_and_grad" or needs_gradients) and not hasattr(objective, name)]
    if missing or not isinstance(objective, protocol):
        raise ValueError(f"the objective ({type(objective).__name__}) lacks {missing} of the "
                         f"{protocol.__name__} protocol (solvers/protocol.py)")
