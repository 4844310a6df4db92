"""The solver registry: names -> classes, for ``minimize(..., solver=name)`` and ``--solver``.

Third-party packages add solvers with ``register(name, cls)`` at import, or without any import
through the entry-point group ``diffcodesign.solvers`` (``name = "package.module:Class"`` in their
pyproject's ``[project.entry-points."diffcodesign.solvers"]``), loaded when this module is.
"""

from __future__ import annotations

import warnings
from importlib.metadata import entry_points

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

ENTRY_POINT_GROUP = "diffcodesign.solvers"


def load_entry_points() -> list[str]:
    """Register the solvers other packages declare under ENTRY_POINT_GROUP; returns their names.
    A plug-in that fails to load is reported with a warning and skipped."""
    loaded = []
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            register(ep.name, ep.load())
            loaded.append(ep.name)
        except Exception as error:  # a broken plug-in must not break the toolkit
            warnings.warn(f"solver plug-in {ep.name!r} ({ep.value}) was not loaded: {error}", stacklevel=2)
    return loaded


load_entry_points()
