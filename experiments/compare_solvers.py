"""`codesign compare-solvers`: GA, CMA-ES and projected Adam on the same problems at equal budgets.

Every solver gets the same budget in rollout-equivalents per target (a gradient row is
charged its measured forward+backward cost). Loss is plotted against rollout-equivalents and
against wall-clock; per-target wins are tabulated at equal rollouts and at equal wall-clock
(the time every solver reached).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

import diffcodesign as dcd
import solvers

from .arguments import comma_list, option
from .drawing import plt, save
from .records import atomic_write_text, environment, to_jsonable
from .reproduce import CASE_TARGETS

SOLVER_COLORS = {"ga": "tab:green", "cmaes": "tab:purple", "adam": "tab:red"}


@dataclasses.dataclass
class CompareArgs:
    quick: bool = option(False, "a small budget")
    layout: str = option("b", "obstacle layout", choices=lambda: dcd.layout_names())
    condition: str = option("codesign", "condition", choices=dcd.CONDITIONS)
    solvers: tuple = option(("ga", "cmaes", "adam"), "comma-separated registered solvers", parse=comma_list)
    rollouts: float | None = option(None, "rollout-equivalents per target; default 20000 (full) / 2500 (quick)")
    popsize: int = option(32, "population of the evolutionary solvers")
    starts: int = option(8, "starts of the gradient solvers")
    horizon: float = option(2.0, "seconds simulated")
    gradient_cost: float | None = option(None, "rollout-equivalents charged per gradient row (default: the "
                                               "objective's declared cost)")
    seed: int = option(0, "random seed")
    out: str | None = option(None, "output folder")


def _loss_at(history_x, history_loss, x):
    """Best loss reached by budget x (step function over the history)."""
    idx = np.searchsorted(history_x, x, side="right") - 1
    return history_loss[max(idx, 0)] if idx >= 0 else np.inf


def run_compare(args: CompareArgs, log=print) -> Path:
    rollouts = args.rollouts or (2500 if args.quick else 20000)
    out = Path(args.out or f"runs/compare_solvers{'_quick' if args.quick else ''}__{args.layout}__{args.seed}")
    out.mkdir(parents=True, exist_ok=True)
    scene = dcd.layout(args.layout)
    targets = np.array([t for t in CASE_TARGETS if scene.signed_distance(np.array(t)) >= 0.01])
    runs = {}
    for name in args.solvers:
        batch = dcd.ProblemBatch(scene, targets, args.condition, horizon=args.horizon)
        cls = solvers.get_solver(name)
        options = {cls.population_option: args.starts if cls.uses_gradients else args.popsize}
        result = solvers.minimize(batch, name, budget=solvers.Budget(rollouts=rollouts), seed=args.seed,
                                  gradient_cost=args.gradient_cost, **options)
        cols = result.history_columns()
        runs[name] = {"rollouts": cols["rollouts"], "seconds": cols["seconds"], "best_loss": cols["best_loss"],
                      "final_error": result.metrics["final_error"], "gradient_cost": result.gradient_cost}
        log(f"{name}: {len(cols['rollouts'])} iterations, {cols['seconds'][-1]:.1f} s, "
            f"mean best loss {np.mean(result.best_loss):.4f}")
    budget_x = min(float(r["rollouts"][-1]) for r in runs.values())
    time_x = min(float(r["seconds"][-1]) for r in runs.values())
    table = []
    for p, t in enumerate(targets):
        at_rollouts = {n: float(_loss_at(r["rollouts"], r["best_loss"][:, p], budget_x)) for n, r in runs.items()}
        at_time = {n: float(_loss_at(r["seconds"], r["best_loss"][:, p], time_x)) for n, r in runs.items()}
        table.append({"target": tuple(t), **{f"{n}_loss_equal_rollouts": v for n, v in at_rollouts.items()},
                      **{f"{n}_loss_equal_time": v for n, v in at_time.items()},
                      "winner_equal_rollouts": min(at_rollouts, key=at_rollouts.get),
                      "winner_equal_time": min(at_time, key=at_time.get)})
    wins = {basis: {n: sum(row[f"winner_{basis}"] == n for row in table) for n in runs}
            for basis in ("equal_rollouts", "equal_time")}
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for n, r in runs.items():
        mean = r["best_loss"].mean(axis=1)
        axes[0].plot(r["rollouts"], mean, color=SOLVER_COLORS.get(n), label=n)
        axes[1].plot(r["seconds"], mean, color=SOLVER_COLORS.get(n), label=n)
    axes[0].set_xlabel("rollout-equivalents per target")
    axes[1].set_xlabel("wall-clock (s)")
    for ax in axes:
        ax.set_yscale("log")
        ax.set_ylabel(f"mean best loss over {len(targets)} targets")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(f"layout {args.layout}, {args.condition}: equal budget {rollouts:g} rollout-equivalents per target")
    figure = save(fig, str(out / "loss_vs_budget"))
    lines = [f"# Solver comparison, layout {args.layout}, {args.condition}", "",
             f"Budget {rollouts:g} rollout-equivalents per target; gradient rows charged "
             + ", ".join(f"{n}: {r['gradient_cost']:.1f}" for n, r in runs.items()) + " rollouts each.", "",
             f"Wins at equal rollouts ({budget_x:g}): {wins['equal_rollouts']}; "
             f"at equal wall-clock ({time_x:.1f} s): {wins['equal_time']}", "",
             "| target | " + " | ".join(f"{n} (equal rollouts)" for n in runs) + " | "
             + " | ".join(f"{n} (equal time)" for n in runs) + " |",
             "|---|" + "---|" * (2 * len(runs))]
    for row in table:
        lines.append(f"| ({row['target'][0]:.2f}, {row['target'][1]:.2f}) | "
                     + " | ".join(f"{row[f'{n}_loss_equal_rollouts']:.4f}" for n in runs) + " | "
                     + " | ".join(f"{row[f'{n}_loss_equal_time']:.4f}" for n in runs) + " |")
    lines += ["", f"![loss against budget]({Path(figure).name})"]
    atomic_write_text(out / "compare.md", "\n".join(lines) + "\n")
    atomic_write_text(out / "compare.json", json.dumps(to_jsonable({
        "arguments": dataclasses.asdict(args), "budget_rollouts": rollouts, "targets": targets, "wins": wins,
        "table": table, "runs": runs, "environment": environment()}), indent=1))
    return out
