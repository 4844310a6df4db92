"""Gradient versus evolution across whole studies: `codesign reproduce` runs of several solvers
(same grids, budgets, seeds) compared layout by layout.

    python -m experiments.solver_study runs/reproduce__ga__0 runs/reproduce__adam__0 ... --out docs/figures

Writes ``solver_study.md`` (tables: final error in Warp and in the MuJoCo replay, success,
collision and penetration per solver; paired comparisons per layout and condition, bootstrap CI
and signed-rank; the co-design Delta under each solver) and ``solver_study_convergence.png``
(mean best loss against charged world-steps and against wall-clock).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from .drawing import plt, save
from .records import atomic_write_text
from .reproduce import load_units
from .paired_statistics import mean_and_ci, wilcoxon_signed_rank

SOLVER_COLORS = {"ga": "tab:green", "cmaes": "tab:purple", "adam": "tab:red", "hybrid": "tab:orange"}


def _load(run_dirs) -> dict:
    runs = {}
    for d in run_dirs:
        cfg = json.loads((Path(d) / "config.json").read_text())["config"]
        runs[cfg["solver"]] = {"config": cfg, "units": load_units(Path(d))}
    return runs


def summarize(run_dirs, out: Path) -> str:
    runs = _load(run_dirs)
    names = list(runs)
    keys = sorted(k for k in runs[names[0]]["units"] if not k.startswith("cases"))
    lines = ["| layout | condition | " + " | ".join(f"{n} final error (m) / MuJoCo / success / penetration (mm)"
                                                     for n in names) + " |", "|---|---|" + "---|" * len(names)]
    for key in keys:
        layout, condition = key.split("__")
        cells = []
        for n in names:
            u = runs[n]["units"][key]
            cells.append(f"{np.mean(u['warp_final_error']):.4f} / {np.mean(u['mujoco_final_error']):.4f} / "
                         f"{np.mean(u['warp_success']):.2f} / {1000 * np.mean(u['warp_penetration']):.2f}")
        lines.append(f"| {layout} | {condition} | " + " | ".join(cells) + " |")
    paired = ["", "| layout | condition | first | second | mean difference of final error (m) | 95 % CI | "
              "signed-rank p |", "|---|---|---|---|---|---|---|"]
    for key, (a, b) in itertools.product(keys, itertools.combinations(names, 2)):
        d = runs[a]["units"][key]["warp_final_error"] - runs[b]["units"][key]["warp_final_error"]
        mean, low, high = mean_and_ci(d)
        layout, condition = key.split("__")
        paired.append(f"| {layout} | {condition} | {a} | {b} | {mean:+.4f} | [{low:+.4f}, {high:+.4f}] | "
                      f"{wilcoxon_signed_rank(d)['p']:.2g} |")
    delta = ["", "| layout | " + " | ".join(f"{n} Delta (m) [95 % CI], p" for n in names) + " |",
             "|---|" + "---|" * len(names)]
    for layout in sorted({k.split("__")[0] for k in keys}):
        cells = []
        for n in names:
            u = runs[n]["units"]
            d = u[f"{layout}__control"]["warp_final_error"] - u[f"{layout}__codesign"]["warp_final_error"]
            mean, low, high = mean_and_ci(d)
            cells.append(f"{mean:+.4f} [{low:+.4f}, {high:+.4f}], {wilcoxon_signed_rank(d)['p']:.2g}")
        delta.append(f"| {layout} | " + " | ".join(cells) + " |")
    timing = ["", "| solver | study wall-clock (s) | of it in the objective | gradient cost charged |", "|---|---|---|---|"]
    for n in names:
        units = runs[n]["units"].values()
        total = sum(float(u["optimisation_seconds"]) for u in units)
        inside = sum(float(u["objective_seconds"]) for u in units)
        cost = float(next(iter(units)).get("gradient_cost", np.array(1.0)))
        timing.append(f"| {n} | {total:.0f} | {100 * inside / total:.0f} % | {cost:g} |")
    figure = _convergence(runs, keys, out)
    text = "\n".join(["## Per layout and condition (means over the grid's targets)", "", *lines, "",
                      "## Paired comparisons (per target)", *paired, "",
                      "## Co-design Delta under each solver (control - co-design final error, per target)", *delta,
                      "", "## Time", *timing, "", f"![convergence]({figure})"]) + "\n"
    atomic_write_text(out / "solver_study.md", text)
    return text


def _convergence(runs, keys, out: Path) -> str:
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    for row, condition in enumerate(("control", "codesign")):
        for n, run in runs.items():
            units = [run["units"][k] for k in keys if k.endswith(f"__{condition}")]
            if "history_steps" not in units[0]:  # a run from before the histories counted steps
                continue
            length = min(len(u["history_best"]) for u in units)
            best = np.mean([u["history_best"][:length].mean(axis=1) for u in units], axis=0)
            steps = np.mean([u["history_steps"][:length] for u in units], axis=0)
            seconds = np.sum([u["history_seconds"][:length] for u in units], axis=0)
            axes[row, 0].plot(steps, best, color=SOLVER_COLORS.get(n), label=n)
            axes[row, 1].plot(seconds, best, color=SOLVER_COLORS.get(n), label=n)
        axes[row, 0].set_xlabel("charged world-steps per target (forward-equivalent)")
        axes[row, 1].set_xlabel("wall-clock over the five layouts (s)")
        for ax in axes[row]:
            ax.set_yscale("log")
            ax.set_ylabel(f"mean best loss, {condition}")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    return Path(save(fig, str(out / "solver_study_convergence"))).name


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="reproduce run folders, one per solver")
    parser.add_argument("--out", default=".", help="folder for solver_study.md and the figure")
    ns = parser.parse_args(argv)
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    print(summarize(ns.runs, out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
