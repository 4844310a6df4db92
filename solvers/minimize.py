"""The driver: run any registered solver on any objective until a budget is spent.

The objective protocol (required and optional attributes) is named in protocol.py; nothing
here imports a simulator. A batched objective has ``n_problems`` and takes X of shape
(P, n, dim); a plain one takes (n, dim).

Budgets are per problem, in rollouts, simulated steps, seconds or generations. A gradient
row is charged ``gradient_cost`` rollout-equivalents: the value given to minimize, else the
objective's declared ``gradient_cost``, else 4. It is declared, never measured during a run,
so the same seed and budget give the same result however busy the machine.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from .base import check_float, sanitize
from .protocol import OPTIONAL_ATTRIBUTES, check_objective, optional
from .registry import get_solver

BUDGET_UNITS = ("rollouts", "steps", "seconds", "generations")
DEFAULT_GRADIENT_COST = OPTIONAL_ATTRIBUTES["gradient_cost"][0]


@dataclasses.dataclass(frozen=True)
class Budget:
    rollouts: float | None = None  # rollout-equivalents per problem
    steps: float | None = None  # simulated world-steps (equivalents) per problem
    seconds: float | None = None  # wall-clock of the whole run
    generations: int | None = None

    def __post_init__(self):
        for unit in BUDGET_UNITS:
            v = getattr(self, unit)
            if v is not None:
                check_float(f"budget {unit}", v)
        if all(getattr(self, u) is None for u in BUDGET_UNITS):
            raise ValueError(f"budget needs at least one of {list(BUDGET_UNITS)}")

    @staticmethod
    def parse(spec) -> "Budget":
        """Budget from a Budget, a dict, an int (generations) or a string like 'rollouts=5000,seconds=60'."""
        if isinstance(spec, Budget):
            return spec
        if isinstance(spec, dict):
            unknown = set(spec) - set(BUDGET_UNITS)
            if unknown:
                raise ValueError(f"budget units {sorted(unknown)} are unknown; allowed: {list(BUDGET_UNITS)}")
            return Budget(**spec)
        if isinstance(spec, (int, np.integer)) and not isinstance(spec, bool):
            return Budget(generations=int(spec))
        if isinstance(spec, str):
            parts = {}
            for item in spec.split(","):
                key, sep, value = item.partition("=")
                if not sep:
                    raise ValueError(f"budget={spec!r}: write unit=value, units {list(BUDGET_UNITS)}")
                try:
                    parts[key.strip()] = float(value)
                except ValueError:
                    raise ValueError(f"budget={spec!r}: {value!r} is not a number") from None
            return Budget.parse(parts)
        raise ValueError(f"budget={spec!r} must be a Budget, dict, int (generations) or 'unit=value' string")


@dataclasses.dataclass
class Result:
    """One record for every solver. Arrays have a leading problem axis P unless single=True squeezed it."""

    solver: str
    seed: int
    best_x: np.ndarray
    best_loss: np.ndarray
    metrics: dict
    history: list  # one dict per generation/step
    options: dict
    budget: Budget
    gradient_cost: float

    def history_columns(self) -> dict:
        """History as columns: each key -> array (generations, ...)."""
        return {k: np.array([h[k] for h in self.history]) for k in self.history[0]} if self.history else {}


class _SingleProblem:
    """View a plain (n, dim) objective as a batched one with P = 1 (optional attributes passed on),
    for an objective that does not declare its batched form (``batch``)."""

    _PASSED_ON = ("scale", "x0", "device", "accepts_device_arrays")

    def __init__(self, objective):
        self.inner = objective
        self.n_problems = 1
        for name in ("dim", "lower", "upper"):
            setattr(self, name, getattr(objective, name))
        for name in self._PASSED_ON:
            if hasattr(objective, name):
                setattr(self, name, getattr(objective, name))

    def evaluate(self, X):
        return np.asarray(self.inner.evaluate(X[0]))[None]

    def value_and_grad(self, X):
        loss, grad = self.inner.value_and_grad(X[0])
        return np.asarray(loss)[None], np.asarray(grad)[None]

    def metrics(self, X):
        return {k: np.asarray(v)[None] for k, v in self.inner.metrics(X[0]).items()}


def _counters(objective):
    c = optional(objective, "counters")
    return dict(c) if c is not None else None


def minimize(objective, solver: str = "ga", budget=None, seed: int = 0, progress: bool = False, callback=None,
             gradient_cost: float | None = None, **options) -> Result:
    """Minimise `objective` with the named solver; returns the common Result record.

    gradient_cost: rollout-equivalents charged per gradient row (default: the objective's).

    callback(generation, history_row) is called after every generation.
    """
    cls = get_solver(solver)
    check_objective(objective, needs_gradients=cls.uses_gradients)
    budget = Budget.parse(budget if budget is not None else {"generations": 50})
    single = optional(objective, "n_problems") is None
    batched = objective if not single else optional(objective, "batch") or _SingleProblem(objective)
    cls.check_options(options)
    if (cls.uses_gradients and budget.generations is not None and "total_steps" not in options
            and "total_steps" in cls.option_names()):
        options["total_steps"] = int(budget.generations)
    opt = cls.from_objective(batched, seed=seed, **options)
    P = batched.n_problems
    if not cls.uses_gradients:
        gradient_cost = 1.0
    elif gradient_cost is None:  # read only here: an objective may declare it for gradient rows alone
        gradient_cost = check_float("gradient_cost", optional(objective, "gradient_cost"))
    else:
        gradient_cost = check_float("gradient_cost", gradient_cost)
    inner = objective if single else batched
    horizon = optional(inner, "horizon_steps")
    start = time.perf_counter()
    # rollouts/steps: charged forward-equivalents (the budget); forward/backward_steps: world-steps simulated
    spent = {"rollouts": 0.0, "steps": 0.0, "gradient_evaluations": 0.0, "forward_steps": 0.0, "backward_steps": 0.0}
    objective_seconds = 0.0  # wall-clock inside the objective; the rest is the solver's own work
    history = []
    bar = _ProgressBar(budget) if progress else None
    while True:
        X = opt.ask()
        before = _counters(inner)
        called = time.perf_counter()
        if opt.uses_gradients:
            losses, grads = batched.value_and_grad(X)
        else:
            losses, grads = batched.evaluate(X), None
        objective_seconds += time.perf_counter() - called
        opt.advance(X, losses, grads)
        after = _counters(inner)
        if before is not None and after is not None:
            rows = (after["rollouts"] - before["rollouts"]) / P
            steps = (after["steps"] - before["steps"]) / P
        else:
            rows, steps = X.shape[1], X.shape[1] * horizon
        charge = gradient_cost if opt.uses_gradients else 1.0
        spent["rollouts"] += rows * charge
        spent["steps"] += steps * charge
        spent["gradient_evaluations"] += rows if opt.uses_gradients else 0
        spent["forward_steps"] += steps
        spent["backward_steps"] += steps if opt.uses_gradients else 0.0
        clean = sanitize(losses)
        finite = np.isfinite(clean)
        mean = np.where(finite.any(1), np.where(finite, clean, 0).sum(1) / np.maximum(finite.sum(1), 1), np.inf)
        best_x, best_loss = opt.result()
        row = {
            "generation": opt.generation, "best_loss": best_loss.copy(), "generation_best": clean.min(1),
            "mean_loss": mean, "rollouts": spent["rollouts"], "steps": spent["steps"],
            "gradient_evaluations": spent["gradient_evaluations"], "forward_steps": spent["forward_steps"],
            "backward_steps": spent["backward_steps"], "seconds": time.perf_counter() - start,
            "objective_seconds": objective_seconds,
            "best_morphology": best_x[:, opt.bounded].copy(),
        }
        history.append(row)
        if callback is not None:
            callback(opt.generation, row)
        if bar is not None:
            bar.update(opt.generation, row)
        if _spent(budget, opt.generation, spent, row["seconds"]) or opt.stop():
            break
    if bar is not None:
        bar.close()
    best_x, best_loss = opt.result()
    metrics = batched.metrics(best_x[:, None]) if optional(objective, "metrics") is not None else {}
    metrics = {k: np.asarray(v)[:, 0] for k, v in metrics.items()}
    if single:
        best_x, best_loss = best_x[0], best_loss[0]
        metrics = {k: v[0] for k, v in metrics.items()}
        history = [{k: (v[0] if isinstance(v, np.ndarray) else v) for k, v in h.items()} for h in history]
    return Result(solver=solver, seed=seed, best_x=best_x, best_loss=best_loss, metrics=metrics, history=history,
                  options=dict(options), budget=budget, gradient_cost=gradient_cost)


def _spent(budget: Budget, generation: int, spent: dict, seconds: float) -> bool:
    return ((budget.generations is not None and generation >= budget.generations)
            or (budget.rollouts is not None and spent["rollouts"] >= budget.rollouts)
            or (budget.steps is not None and spent["steps"] >= budget.steps)
            or (budget.seconds is not None and seconds >= budget.seconds))


def _budget_fraction(generation: int, row: dict, budget: Budget) -> float:
    """How much of the budget is spent (the unit closest to its end decides)."""
    fracs = []
    if budget.generations:
        fracs.append(generation / budget.generations)
    if budget.rollouts:
        fracs.append(float(np.min(row["rollouts"])) / budget.rollouts)
    if budget.steps:
        fracs.append(float(np.min(row["steps"])) / budget.steps)
    if budget.seconds:
        fracs.append(row["seconds"] / budget.seconds)
    return min(1.0, max(fracs))


class _ProgressBar:
    """A tqdm bar over the budget (in per mille, with ETA) that shows the best loss."""

    def __init__(self, budget: Budget):
        from tqdm import tqdm

        self.budget = budget
        self.bar = tqdm(total=1000, file=sys.stderr, leave=True, dynamic_ncols=True,
                        bar_format="{l_bar}{bar}| {elapsed}<{remaining} {postfix}")

    def update(self, generation: int, row: dict) -> None:
        self.bar.n = int(round(1000 * _budget_fraction(generation, row, self.budget)))
        self.bar.set_postfix_str(f"gen {generation} best {float(np.min(row['best_loss'])):.5g}", refresh=False)
        self.bar.refresh()

    def close(self) -> None:
        self.bar.close()
