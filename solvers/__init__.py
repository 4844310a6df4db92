"""Solvers behind one ask/tell protocol; they see only the objective protocol, never the simulator."""

from .adam import Adam
from .base import Solver, sanitize
from .cmaes import CMAES
from .ga import GA
from .minimize import BUDGET_UNITS, Budget, Result, minimize

SOLVERS = {"ga": GA, "cmaes": CMAES, "adam": Adam}

__all__ = ["SOLVERS", "Solver", "GA", "CMAES", "Adam", "Budget", "Result", "minimize", "sanitize", "BUDGET_UNITS"]
