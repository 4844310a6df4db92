"""The solver registry: names -> classes, for ``minimize(..., solver=name)`` and ``--solver``."""

from __future__ import annotations

from .adam import Adam
from .base import Solver
from .cmaes import CMAES
from .ga import GA
from .hybrid import Hybrid

SOLVERS: dict[str, type[Solver]] = {}


def register(name: str, cls: type[Solver]) -> type[Solver]:
    """Make `cls` (a Solver subclass) available as `name` to minimize and the CLI; returns cls."""
    if not isinstance(name, str) or not name.isidentifier():
        raise ValueError(f"solver name {name!r} must be an identifier (letters, digits, _)")
    if not (isinstance(cls, type) and issubclass(cls, Solver)):
        raise ValueError(f"solver {name!r}: {cls!r} must be a subclass of solvers.Solver")
    SOLVERS[name] = cls
    return cls


def get_solver(name: str) -> type[Solver]:
    if name not in SOLVERS:
        raise ValueError(f"solver={name!r} is unknown; allowed: {sorted(SOLVERS)}")
    return SOLVERS[name]


for _name, _cls in (("ga", GA), ("cmaes", CMAES), ("adam", Adam), ("hybrid", Hybrid)):
    register(_name, _cls)
