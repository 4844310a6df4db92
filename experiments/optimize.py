"""`codesign optimize`: one solver, one condition, one target; writes result.json, history.csv and Fig. 2."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
from pathlib import Path

import numpy as np

import diffcodesign as dcd
import solvers

from diffcodesign.policy import PROTOCOLS
from diffcodesign.settings import LossConfig, SimConfig

from .arguments import embed, flat_fields, number_pair, option
from .drawing import CODESIGN_COLOR, CONTROL_COLOR, convergence_and_path
from .records import atomic_write_text, claim_run_folder, environment, run_configuration, to_jsonable
from .scene_files import load_scene, load_targets

HISTORY_FIELDS = ("generation", "best_loss", "generation_best", "mean_loss", "rollouts", "steps",
                  "gradient_evaluations", "forward_steps", "backward_steps", "seconds")


@dataclasses.dataclass
class OptimizeArgs:
    solver: str = option("ga", "solver", choices=lambda: sorted(solvers.SOLVERS))
    condition: str = option("codesign", "optimise the controller alone or with the link lengths",
                            choices=dcd.CONDITIONS)
    layout: str = option("b", "obstacle layout", choices=lambda: dcd.layout_names())
    target: tuple[float, float] = option((-0.15, 0.10), "X,Y in metres", parse=number_pair)
    budget: str = option("generations=30", "rollouts=N | steps=N | seconds=S | generations=G (comma-separated)")
    seed: int = option(0, "random seed")
    popsize: int | None = option(None, "population (GA, CMA-ES) or number of starts (Adam)")
    protocol: str = option("equal-width", "fairness protocol of the co-design policy", choices=PROTOCOLS)
    sim: SimConfig = embed(SimConfig, "horizon", "dt", "contact")
    loss: LossConfig = embed(LossConfig, "lambda_coll", "terminal_weight")
    trust_region: float | None = option(None, "max morphology change per generation (m)")
    lr: float | None = option(None, "Adam learning rate (scaled units)")
    gradient_cost: float | None = option(None, "rollout-equivalents charged per gradient row (default: the declared "
                                               "cost of the device, diffcodesign/gradient_costs.py)")
    scene: str | None = option(None, "scene JSON file (format: docs/scenes.md; replaces --layout)")
    targets: str | None = option(None, "targets file (CSV x,y or JSON pairs): one design trained for all of them "
                                       "(replaces --target)")
    out: str | None = option(None, "output folder")
    overwrite: bool = option(False, "replace an earlier run of another configuration in the output folder")
    progress: bool = option(True, "hide the progress bar")


def solver_options(solver: str, popsize: int | None, trust_region: float | None, lr: float | None) -> dict:
    options = {}
    if popsize is not None:
        keyword = solvers.get_solver(solver).population_keyword()
        if keyword is None:
            raise ValueError(f"popsize={popsize}: solver {solver!r} takes no population size (it sizes itself)")
        options[keyword] = popsize
    if trust_region is not None:
        options["trust_region"] = trust_region
    if lr is not None:
        options["lr"] = lr  # refused by check_options for a solver without a learning rate
    return options


def history_rows(result: solvers.Result) -> list[dict]:
    rows = []
    for h in result.history:
        row = {k: float(h[k]) for k in HISTORY_FIELDS}
        for j, v in enumerate(np.atleast_1d(h["best_morphology"])):
            row[f"link_length_{j + 1}" if j < 2 else f"morph_{j + 1}"] = float(v)
        rows.append(row)
    return rows


def write_history_csv(path: Path, rows: list[dict]) -> None:
    fields = list(rows[0]) if rows else list(HISTORY_FIELDS)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def run_optimize(args: OptimizeArgs, log=print) -> Path:
    """Everything is validated before the run folder is made (a bad value writes nothing)."""
    layout = load_scene(args.scene) if args.scene else args.layout
    targets = load_targets(args.targets)
    out = Path(args.out or f"runs/optimize__{args.solver}__{args.condition}__{layout}__{args.seed}")
    scene = dcd.layout(layout)
    where = {"targets": targets} if targets is not None else {"target": tuple(args.target)}
    obj = dcd.Objective(scene, condition=args.condition, protocol=args.protocol, sim=args.sim, loss=args.loss,
                        **where)
    options = solver_options(args.solver, args.popsize, args.trust_region, args.lr)
    budget = solvers.Budget.parse(args.budget)
    cls = solvers.get_solver(args.solver)
    cls.check_options(options)
    cls.from_objective(obj, seed=args.seed, **options)  # validates the seed and the option values
    claim_run_folder(out, run_configuration(args), args.overwrite, results=("result.json", "history.csv"))
    result = solvers.minimize(obj, args.solver, budget=budget, seed=args.seed, progress=args.progress,
                              gradient_cost=args.gradient_cost, **options)
    morph = obj.morphology_of(result.best_x)
    traj = obj.trajectories(result.best_x[None])
    record = {
        "arguments": flat_fields(args), "solver_options": options, "environment": environment(),
        "scene": scene.to_dict(), "targets": obj.batch.targets[0],
        "best_loss": result.best_loss, "metrics": result.metrics, "link_lengths": morph.link_lengths,
        "gradient_cost": result.gradient_cost, "generations": len(result.history),
        "final": result.history[-1] if result.history else {}, "best_x": result.best_x,
    }
    atomic_write_text(out / "result.json", json.dumps(to_jsonable(record), indent=1))
    write_history_csv(out / "history.csv", history_rows(result))
    color = CODESIGN_COLOR if args.condition == "codesign" else CONTROL_COLOR
    best = [h["best_loss"] for h in result.history]
    first = tuple(obj.batch.targets[0, 0].tolist())  # the figure shows the path to the first target
    convergence_and_path([(f"{args.condition} ({args.solver})", best, traj["ee"][0, 0], morph.link_lengths,
                           traj["q"][0, 0, -1], color)], scene, first, str(out / "convergence"),
                         title=f"layout {layout}, target {first}" + (f" (1 of {obj.batch.targets.shape[1]})"
                                                                     if obj.batch.targets.shape[1] > 1 else ""))
    m = result.metrics
    log(f"best loss {float(result.best_loss):.6g}, final error {float(m['final_error']):.4f} m, "
        f"success {bool(m['success'])}, link lengths ({morph.link_lengths[0]:.4f}, {morph.link_lengths[1]:.4f}) m, "
        f"{len(result.history)} generations; results in {out}")
    return out
