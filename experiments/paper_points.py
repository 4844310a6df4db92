"""`codesign paper-points`: the study's per-target table read the paper's way, judged by MuJoCo.

    codesign paper-points --data docs/data/study_quick_10seeds_cpu.csv.gz --out docs/figures/study_quick_10seeds

Three tables to set beside the paper's figures:

- **Error scale**: the final error's distribution per solver, layout and condition, in the
  paper's bands (<= 3 cm, < 10 cm "low", 10-20 cm "mid", >= 25 cm "heavy tail").
- **Sectors and rings**: co-design - control-only final error per 45-degree sector around the
  base and per ring of distance from it (the paper's Fig. 5 sign: < 0, co-design better);
  sector 7 with its interval and the end effector's starting distance from its targets.
- **Horizon**: the paper runs "until the target is reached or a time limit"; we run the full
  2 s. Success and final error under both rules, and the co-design Delta under the paper's.

Comparisons are the study's clustered bootstrap over seeds and targets with Holm's correction
across each table (experiments/study_statistics.py).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from diffcodesign.morphology import arm_points
from diffcodesign.settings import SimConfig

from . import paired_statistics as st
from .arguments import option
from .records import atomic_write_text, to_jsonable
from .study import at_gradient_cost, data_files, interval_text, load, p_cells, seed_by_target, solver_order
from .study_statistics import compared

BAND_EDGES = {"le_3cm": (0.0, 0.03), "lt_10cm": (0.0, 0.10), "10_20cm": (0.10, 0.20), "ge_25cm": (0.25, np.inf)}
PLAIN = ("control", "codesign")


@dataclasses.dataclass
class PaperPointsArgs:
    data: str = option("runs/study.csv.gz", "the per-target table (codesign study --data; several "
                                            "comma-separated: one table)")
    gradient_cost: float = option(4.0, "the gradient cost whose runs are shown, where the gradient solvers ran at several")
    out: str = option("runs/study", "folder for paper_points.md and paper_points.json")


def _columns(cols) -> dict:
    """The table with the sector of each target and the final error under the paper's rule."""
    if not np.all(np.isfinite(cols["mujoco_final_error"])):
        raise ValueError("paper-points needs the MuJoCo replay of every target (runs made without --no-mujoco)")
    reached = np.isfinite(cols["mujoco_reach_time"])
    targets = np.stack([cols["target_x"], cols["target_y"]], 1)
    # reproduce starts every rollout from SimConfig's pose: the arm's lengths place its end effector
    _, start = arm_points(cols["l1"], cols["l2"], SimConfig().q0)
    return {**cols, "sector": st.sector_index(targets), "ring": st.ring_index(targets),
            "start_distance": np.linalg.norm(start - targets, axis=1), "reached": reached.astype(np.float64),
            "paper_rule_error": np.where(reached, cols["mujoco_reach_error"], cols["mujoco_final_error"])}


def error_scale(cols, solvers, layouts) -> list[dict]:
    rows = []
    for solver in solvers:
        for layout in layouts:
            for condition in PLAIN:
                m = seed_by_target(cols, "mujoco_final_error", solver=solver, layout=layout, condition=condition)
                if m is None:
                    continue
                e = m[0].ravel()
                rows.append({"solver": solver, "layout": layout, "condition": condition, "n": e.size,
                             "mean": float(e.mean()), "median": float(np.median(e)),
                             "p95": float(np.quantile(e, 0.95)), "max": float(e.max()),
                             **{name: float(np.mean((e >= lo) & (e < hi))) for name, (lo, hi) in BAND_EDGES.items()}})
    return rows


def grouped_deltas(cols, solvers, layouts, group: str, n_groups: int, seed: int) -> list[dict]:
    """co-design - control final error per (solver, layout, value of the column `group`), Holm
    across all of them; cells without a target are left out."""
    pairs = []
    for solver in solvers:
        for layout in layouts:
            for value in range(n_groups):
                where = {"solver": solver, "layout": layout, group: value}
                a = seed_by_target(cols, "mujoco_final_error", condition="codesign", **where)
                b = seed_by_target(cols, "mujoco_final_error", condition="control", **where)
                if a is not None and b is not None:
                    pairs.append((where, a[0] - b[0]))
    return compared(pairs, seed=seed, effect=False)  # the grid tables show no effect size


def sectors(cols, solvers, layouts) -> list[dict]:
    """The sector cells, each with the mean distance from the end effector's start to its targets."""
    cells = grouped_deltas(cols, solvers, layouts, "sector", st.N_SECTORS, seed=7)
    for cell in cells:
        where = {k: cell[k] for k in ("solver", "layout", "sector")}
        for c in PLAIN:
            cell[f"start_distance_{c}"] = float(seed_by_target(cols, "start_distance", condition=c, **where)[0].mean())
    return cells


def horizon(cols, solvers, layouts) -> tuple[list[dict], list[dict]]:
    """Success and final error at the end of the 2 s against the paper's stop-when-reached rule;
    and control - co-design under that rule, Holm across the table."""
    rows, delta = [], []
    for solver in solvers:
        for layout in layouts:
            for condition in PLAIN:
                where = dict(solver=solver, layout=layout, condition=condition)
                if seed_by_target(cols, "mujoco_final_error", **where) is None:
                    continue
                times = seed_by_target(cols, "mujoco_reach_time", **where)[0]
                rows.append({**where,
                             **{k: float(seed_by_target(cols, k, **where)[0].mean())
                                for k in ("mujoco_success", "reached", "mujoco_final_error", "paper_rule_error")},
                             "median_reach_time": float(np.median(times[np.isfinite(times)])) if np.isfinite(times).any()
                             else float("nan")})
            a = seed_by_target(cols, "paper_rule_error", solver=solver, layout=layout, condition="control")
            b = seed_by_target(cols, "paper_rule_error", solver=solver, layout=layout, condition="codesign")
            if a is not None and b is not None:
                delta.append(({"solver": solver, "layout": layout}, a[0] - b[0]))
    return rows, compared(delta, seed=8, effect=False)


def paper_points(cols, gradient_cost: float = 4.0) -> dict:
    cols, _ = at_gradient_cost(cols, gradient_cost)
    cols = _columns(cols)
    solvers, layouts = solver_order(cols), sorted(set(cols["layout"]))
    rows, delta = horizon(cols, solvers, layouts)
    return {"error_scale": error_scale(cols, solvers, layouts), "sectors": sectors(cols, solvers, layouts),
            "rings": grouped_deltas(cols, solvers, layouts, "ring", len(st.RING_EDGES) - 1, seed=9),
            "horizon": rows, "paper_rule_delta": delta}


def _cm(value: float) -> str:
    return f"{100 * value:.2f}"


def _share(value: float) -> str:
    return f"{100 * value:.0f} %"


def _grid_rows(cells, group: str, n_groups: int) -> list[str]:
    """One row a (solver, layout): each group's mean in cm, '*' where Holm's p < 0.05, '-' if empty."""
    rows = []
    for solver in dict.fromkeys(c["solver"] for c in cells):
        for layout in dict.fromkeys(c["layout"] for c in cells if c["solver"] == solver):
            by = {c[group]: c for c in cells if c["solver"] == solver and c["layout"] == layout}
            rows.append(f"| {solver} | {layout} | " + " | ".join(
                "-" if k not in by else f"{100 * by[k]['mean']:.2f}{'*' if by[k]['p_holm'] < 0.05 else ''}"
                for k in range(n_groups)) + " |")
    return rows


def markdown(record: dict, data_name: str, gradient_cost: float = 4.0) -> str:
    command = f"codesign paper-points --data {data_name}" + (f" --gradient-cost {gradient_cost:g}"
                                                               if gradient_cost != 4.0 else "")
    lines = ["# The study against the paper's figures, judged in MuJoCo", "",
             f"From `{data_name}` (`{command}`); distances in cm.", "",
             "## Error scale (the paper's bands of the final error)", "",
             "| solver | layout | condition | targets | mean | median | 95th percentile | max | <= 3 cm | < 10 cm | "
             "10-20 cm | >= 25 cm |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['solver']} | {r['layout']} | {r['condition']} | {r['n']} | {_cm(r['mean'])} | {_cm(r['median'])} "
              f"| {_cm(r['p95'])} | {_cm(r['max'])} | {_share(r['le_3cm'])} | {_share(r['lt_10cm'])} "
              f"| {_share(r['10_20cm'])} | {_share(r['ge_25cm'])} |" for r in record["error_scale"]]
    sectors = record["sectors"]
    lines += ["", "## Sectors (co-design - control-only final error, cm; < 0: co-design better, the paper's Fig. 5 "
              "sign)", "", f"Eight 45-degree sectors counter-clockwise from +x; '*': Holm-corrected p < 0.05 across the "
              f"{len(sectors)} cells of this table; '-': no target in the sector.", "",
              "| solver | layout | " + " | ".join(f"sector {k}" for k in range(st.N_SECTORS)) + " |",
              "|---|---|" + "---|" * st.N_SECTORS]
    lines += _grid_rows(sectors, "sector", st.N_SECTORS)
    last = st.N_SECTORS - 1
    lines += ["", f"Sector {last} (315-360 degrees), with its interval and p (Holm across the whole sector table), and "
              "the distance from the end effector's start (the fixed initial pose, with each design's link lengths) "
              "to the target:", "",
              "| solver | layout | targets | co-design - control (cm) | p | p, Holm | start distance, control (cm) "
              "| start distance, co-design (cm) |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {c['solver']} | {c['layout']} | {c['targets']} | {interval_text(c, 100)} | {p_cells(c)} "
              f"| {_cm(c['start_distance_control'])} | {_cm(c['start_distance_codesign'])} |"
              for c in sectors if c["sector"] == last]
    ring_cells = record["rings"]
    edges = st.RING_EDGES
    names = [f"{100 * lo:.0f}-{100 * hi:.0f} cm" if np.isfinite(hi) else f"> {100 * lo:.0f} cm"
             for lo, hi in zip(edges[:-1], edges[1:])]
    lines += ["", "## Rings (co-design - control-only final error by the target's distance from the base, cm; < 0: "
              "co-design better)", "", f"'*': Holm-corrected p < 0.05 across the {len(ring_cells)} cells of this "
              "table; '-': no target in the ring.", "",
              "| solver | layout | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    lines += _grid_rows(ring_cells, "ring", len(names))
    lines += ["", "## Horizon: the full 2 s against the paper's \"until reached or the time limit\"", "",
              "Reached: the end effector came within the success threshold at some time of the 2 s (the paper's "
              "success); its final error is then the distance at that moment.", "",
              "| solver | layout | condition | success at 2 s | reached within 2 s | median time to reach (s) "
              "| final error at 2 s | final error, paper's rule |", "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['solver']} | {r['layout']} | {r['condition']} | {_share(r['mujoco_success'])} "
              f"| {_share(r['reached'])} | {r['median_reach_time']:.2f} | {_cm(r['mujoco_final_error'])} "
              f"| {_cm(r['paper_rule_error'])} |" for r in record["horizon"]]
    delta = record["paper_rule_delta"]
    lines += ["", f"Co-design Delta under the paper's rule (control - co-design, cm; > 0: co-design better; Holm "
              f"across the {len(delta)} rows):", "", "| solver | layout | Delta (cm) | p | p, Holm |",
              "|---|---|---|---|---|"]
    lines += [f"| {d['solver']} | {d['layout']} | {interval_text(d, 100)} | {p_cells(d)} |"
              for d in delta]
    return "\n".join(lines) + "\n"


def run_paper_points(args: PaperPointsArgs, log=print) -> Path:
    files, out = data_files(args.data), Path(args.out)
    for path in files:
        if not path.exists():
            raise ValueError(f"--data {path} does not exist; write it with codesign study --runs")
    record = paper_points(load(files), args.gradient_cost)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "paper_points.json", json.dumps(to_jsonable(record), indent=1))
    atomic_write_text(out / "paper_points.md", markdown(record, ",".join(p.as_posix() for p in files),
                                                        args.gradient_cost))
    return out
