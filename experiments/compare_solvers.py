"""`codesign compare-solvers`: registered solvers on the same targets at equal budgets.

Every solver gets the same budget per target in forward-equivalent rollouts (a gradient row is
charged the declared ``gradient_cost``), over whole layouts and conditions: each (layout,
condition, solver) is one batched run over the layout's targets (the case-study targets, or
the whole grid). Reported: mean best loss against charged world-steps and against wall-clock;
per-target rows; per (layout, condition) final error, success and collision per solver with
paired statistics between solvers (bootstrap CI of the mean difference, Wilcoxon signed-rank);
and the co-design Delta (control - co-design final error) under each solver.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np

import diffcodesign as dcd
import solvers
from diffcodesign.settings import SimConfig

from .arguments import comma_list, embed, flat_fields, layout_list, option
from .drawing import plt, save
from .records import atomic_write_text, claim_run_folder, environment, run_configuration, to_jsonable
from .scene_files import load_scene, load_targets
from .reproduce import CASE_TARGETS
from .paired_statistics import mean_and_ci, wilcoxon_signed_rank

SOLVER_COLORS = {"ga": "tab:green", "cmaes": "tab:purple", "adam": "tab:red", "hybrid": "tab:orange"}
TARGET_SETS = ("cases", "grid")


@dataclasses.dataclass
class CompareArgs:
    quick: bool = option(False, "a small budget")
    layouts: tuple = option(("b",), "layouts: letters (abcde) or comma-separated names", parse=layout_list)
    conditions: tuple = option(("codesign",), "comma-separated from codesign,control", parse=comma_list)
    target_set: str = option("cases", "cases (the paper's case-study targets) | grid (the layout's target grid)",
                             choices=TARGET_SETS)
    spacing: float | None = option(None, "grid spacing (m) for --target-set grid; default 0.05 (full) / 0.10 (quick)")
    solvers: tuple = option(("ga", "cmaes", "adam", "hybrid"), "comma-separated registered solvers",
                            parse=comma_list)
    rollouts: float | None = option(None, "rollout-equivalents per target; default 20000 (full) / 2500 (quick)")
    popsize: int = option(32, "population of the evolutionary solvers")
    starts: int = option(8, "population (starts) of the gradient solvers")
    sim: SimConfig = embed(SimConfig, "horizon", "contact")
    gradient_cost: float | None = option(None, "rollout-equivalents charged per gradient row (default: the declared "
                                               "cost of the device, diffcodesign/gradient_costs.py)")
    seed: int = option(0, "random seed")
    json: str | None = option(None, "also write the rows and statistics as JSON to this path")
    out: str | None = option(None, "output folder")
    overwrite: bool = option(False, "replace an earlier run of another configuration in the output folder")
    scene: str | None = option(None, "scene JSON file (format: docs/scenes.md; replaces --layouts)")
    targets: str | None = option(None, "targets file (CSV x,y or JSON pairs) in place of --target-set")
    layout: str | None = option(None, "one layout (the same as --layouts NAME)")
    condition: str | None = option(None, "one condition (the same as --conditions NAME)")

    def resolved(self) -> "CompareArgs":
        """A copy with the defaults filled in; ValueError naming a bad value."""
        r = dataclasses.replace(self)
        if r.layout is not None:
            r.layouts = (r.layout,)
        if r.scene:
            r.layouts = (load_scene(r.scene),)
        load_targets(r.targets)  # a malformed file fails here, before anything runs
        if r.condition is not None:
            r.conditions = (r.condition,)
        r.layout = r.condition = None
        r.layouts, r.conditions, r.solvers = tuple(r.layouts), tuple(r.conditions), tuple(r.solvers)
        for name, values, allowed in (("layouts", r.layouts, dcd.layout_names()),
                                      ("conditions", r.conditions, dcd.CONDITIONS),
                                      ("solvers", r.solvers, sorted(solvers.SOLVERS))):
            bad = [v for v in values if v not in allowed]
            if bad or not values:
                raise ValueError(f"{name}={','.join(values)!r}: {bad or 'empty'} not allowed; allowed: {list(allowed)}")
        for name in r.solvers:  # every solver's options are checked before any work starts
            cls = solvers.get_solver(name)
            cls.check_options(cls.study_options(r.popsize, r.starts))
        if r.target_set not in TARGET_SETS:
            raise ValueError(f"target_set={r.target_set!r} is unknown; allowed: {list(TARGET_SETS)}")
        r.rollouts = float(r.rollouts or (2500 if r.quick else 20000))
        r.spacing = r.spacing or (0.10 if r.quick else 0.05)
        if not (np.isfinite(r.rollouts) and r.rollouts > 0):
            raise ValueError(f"rollouts={r.rollouts!r} must be > 0")
        r.out = r.out or f"runs/compare_solvers{'_quick' if r.quick else ''}__{''.join(r.layouts)}__{r.seed}"
        return r


def _targets(args: CompareArgs, scene: dcd.Scene) -> np.ndarray:
    if args.targets:
        return load_targets(args.targets)
    if args.target_set == "grid":
        return dcd.target_grid(scene, spacing=args.spacing)
    return np.array([t for t in CASE_TARGETS if scene.signed_distance(np.array(t)) >= 0.01])


def _run(args: CompareArgs, scene, targets, condition: str, name: str) -> dict:
    batch = dcd.ProblemBatch(scene, targets, condition, sim=args.sim)
    cls = solvers.get_solver(name)
    options = cls.study_options(args.popsize, args.starts)
    result = solvers.minimize(batch, name, budget=solvers.Budget(rollouts=args.rollouts), seed=args.seed,
                              gradient_cost=args.gradient_cost, **options)
    cols = result.history_columns()
    return {"steps": cols["steps"], "seconds": cols["seconds"], "best_loss": cols["best_loss"],
            "final_best_loss": result.best_loss, "gradient_cost": result.gradient_cost,
            "horizon_steps": batch.horizon_steps,
            **{k: np.asarray(result.metrics[k], np.float64) for k in ("final_error", "success", "collision")}}


def _paired(runs: dict, metric: str, seed: int) -> list[dict]:
    """Every pair of solvers on the same targets: mean difference (first - second), CI, signed-rank."""
    out = []
    for a, b in itertools.combinations(sorted(runs), 2):
        d = runs[a][metric] - runs[b][metric]
        mean, low, high = mean_and_ci(d, seed=seed)
        test = wilcoxon_signed_rank(d)
        out.append({"first": a, "second": b, "metric": metric, "mean_difference": mean, "ci95": [low, high],
                    "signed_rank_p": test["p"], "n": int(d.size), "test": test["method"]})
    return out


def run_compare(args: CompareArgs, log=print) -> Path:
    args = args.resolved()
    out = Path(args.out)
    claim_run_folder(out, run_configuration(args), args.overwrite, results=("compare.*",))
    runs, rows = {}, []
    for layout in args.layouts:
        scene = dcd.layout(layout)
        targets = _targets(args, scene)
        for condition, name in itertools.product(args.conditions, args.solvers):
            r = runs[(layout, condition, name)] = _run(args, scene, targets, condition, name)
            r["targets"] = targets
            log(f"{layout} {condition} {name}: {len(r['steps'])} iterations, {r['seconds'][-1]:.1f} s, "
                f"mean final error {np.mean(r['final_error']):.4f} m")
            for p, t in enumerate(targets):
                rows.append({"solver": name, "layout": layout, "condition": condition, "target": [float(t[0]), float(t[1])],
                             "best_loss": float(r["final_best_loss"][p]), "final_error": float(r["final_error"][p]),
                             "success": bool(r["success"][p]), "collision": float(r["collision"][p]),
                             "world_steps": int(round(r["steps"][-1])), "seconds": float(r["seconds"][-1])})
    summary, paired, delta = [], [], []
    for layout, condition in itertools.product(args.layouts, args.conditions):
        group = {n: runs[(layout, condition, n)] for n in args.solvers}
        for n, r in group.items():
            summary.append({"layout": layout, "condition": condition, "solver": n,
                            "final_error": float(np.mean(r["final_error"])), "success": float(np.mean(r["success"])),
                            "collision": float(np.mean(r["collision"])), "targets": int(len(r["final_error"]))})
        paired += [{"layout": layout, "condition": condition, **p} for p in _paired(group, "final_error", args.seed)]
    if set(args.conditions) == set(dcd.CONDITIONS):
        for layout, n in itertools.product(args.layouts, args.solvers):
            d = runs[(layout, "control", n)]["final_error"] - runs[(layout, "codesign", n)]["final_error"]
            mean, low, high = mean_and_ci(d, seed=args.seed)
            delta.append({"layout": layout, "solver": n, "delta_final_error": mean, "ci95": [low, high],
                          "signed_rank_p": wilcoxon_signed_rank(d)["p"], "n": int(d.size)})
    costs = {n: runs[(args.layouts[0], args.conditions[0], n)]["gradient_cost"] for n in args.solvers}
    horizon_steps = runs[(args.layouts[0], args.conditions[0], args.solvers[0])]["horizon_steps"]
    record = {"solvers": list(args.solvers),
              "budget": {"rollouts": args.rollouts, "world_steps": int(round(args.rollouts * horizon_steps)),
                         "horizon_steps": horizon_steps, "gradient_cost": costs,
                         "unit": "forward-equivalent world-steps per target (a gradient row charged gradient_cost)"},
              "rows": rows, "summary": summary, "paired": paired, "codesign_delta": delta,
              "history": [{"layout": l, "condition": c, "solver": n, "world_steps": r["steps"],
                           "seconds": r["seconds"], "mean_best_loss": r["best_loss"].mean(axis=1)}
                          for (l, c, n), r in runs.items()],
              "arguments": flat_fields(args), "environment": environment()}
    out.mkdir(parents=True, exist_ok=True)
    figures = [_convergence_figure(args, runs, axis, out) for axis in ("steps", "seconds")]
    text = json.dumps(to_jsonable(record), indent=1)
    atomic_write_text(out / "compare.json", text)
    if args.json:
        atomic_write_text(args.json, text)
    atomic_write_text(out / "compare.md", _report(args, record, figures))
    return out


def _convergence_figure(args: CompareArgs, runs: dict, axis: str, out: Path) -> str:
    nl, nc = len(args.layouts), len(args.conditions)
    fig, axes = plt.subplots(nc, nl, figsize=(4 * nl, 3.2 * nc), squeeze=False)
    for (i, condition), (j, layout) in itertools.product(enumerate(args.conditions), enumerate(args.layouts)):
        ax = axes[i, j]
        for n in args.solvers:
            r = runs[(layout, condition, n)]
            ax.plot(r[axis], r["best_loss"].mean(axis=1), color=SOLVER_COLORS.get(n), label=n)
        ax.set_yscale("log")
        ax.set_title(f"layout {layout}, {condition}", fontsize=9)
        ax.set_xlabel("charged world-steps per target" if axis == "steps" else "wall-clock (s)")
        ax.set_ylabel("mean best loss")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"equal budget: {args.rollouts:g} rollout-equivalents per target")
    return Path(save(fig, str(out / ("loss_vs_world_steps" if axis == "steps" else "loss_vs_wall_clock")))).name


def _report(args: CompareArgs, record: dict, figures: list[str]) -> str:
    b = record["budget"]
    lines = [f"# Solver comparison: layouts {', '.join(args.layouts)}; {', '.join(args.conditions)}", "",
             f"Budget per target: {b['rollouts']:g} rollout-equivalents = {b['world_steps']} forward-equivalent "
             "world-steps; a gradient row is charged "
             + ", ".join(f"{n}: {c:g}" for n, c in b["gradient_cost"].items()) + f" rollouts. Seed {args.seed}.", "",
             "## Per layout and condition (means over targets)", "",
             "| layout | condition | solver | final error (m) | success | collision | targets |", "|---|---|---|---|---|---|---|"]
    lines += [f"| {s['layout']} | {s['condition']} | {s['solver']} | {s['final_error']:.4f} | {s['success']:.2f} | "
              f"{s['collision']:.2e} | {s['targets']} |" for s in record["summary"]]
    lines += ["", "## Paired comparisons of final error (first - second; negative: first better)", "",
              "| layout | condition | first | second | mean difference (m) | 95 % CI | signed-rank p |",
              "|---|---|---|---|---|---|---|"]
    lines += [f"| {p['layout']} | {p['condition']} | {p['first']} | {p['second']} | {p['mean_difference']:+.4f} | "
              f"[{p['ci95'][0]:+.4f}, {p['ci95'][1]:+.4f}] | {p['signed_rank_p']:.3g} |" for p in record["paired"]]
    if record["codesign_delta"]:
        lines += ["", "## Co-design Delta under each solver (control - co-design final error; positive: co-design "
                  "better)", "", "| layout | solver | Delta (m) | 95 % CI | signed-rank p |", "|---|---|---|---|---|"]
        lines += [f"| {d['layout']} | {d['solver']} | {d['delta_final_error']:+.4f} | "
                  f"[{d['ci95'][0]:+.4f}, {d['ci95'][1]:+.4f}] | {d['signed_rank_p']:.3g} |"
                  for d in record["codesign_delta"]]
    lines += ["", f"![loss against charged world-steps]({figures[0]})", f"![loss against wall-clock]({figures[1]})"]
    return "\n".join(lines) + "\n"
