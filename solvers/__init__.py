"""Solvers behind one ask/tell protocol; they see only the objective protocol (protocol.py), never the simulator."""

from .adam import Adam
from .base import Solver, sanitize
from .cmaes import CMAES
from .ga import GA
from .hybrid import Hybrid
from .minimize import BUDGET_UNITS, Budget, Result, minimize
from .protocol import GradientObjective, Objective
from .registry import SOLVERS, get_solver, register

__all__ = ["SOLVERS", "Solver", "GA", "CMAES", "Adam", "Hybrid", "Budget", "Result", "minimize", "sanitize", "BUDGET_UNITS",
           "register", "get_solver", "Objective", "GradientObjective"]
