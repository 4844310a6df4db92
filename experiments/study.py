"""`codesign study`: the per-target results of a set of reproduce runs as one table, and the
study's tables from it.

    codesign study --runs runs/sweep/runs --data docs/data/study.csv.gz --out docs/figures/study

``--runs`` (a folder of reproduce run folders, as a sweep writes them, or one run folder)
exports every unit's per-target results to ``--data`` (gzip CSV, one row per solver x seed x
layout x condition x target; a sidecar JSON records the runs' configurations and devices);
without it ``--data`` is read as it stands. The tables go to ``<out>/study.md`` and
``study.json``: the MuJoCo replay's final error, success and penetration first, Warp's beside;
the co-design Delta under each solver; gradient against evolutionary solvers; co-design variants
(``--ablations``) against plain co-design; with ``--baseline`` (the same study under other
settings, e.g. default against tuned) each solver against itself there. Every comparison is a
clustered bootstrap over seeds and targets with its own p-value, Holm-corrected across its table
(experiments/study_statistics.py).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from .arguments import option
from .records import atomic_write_text, read_csv_gz, to_jsonable, write_csv_gz
from .study_statistics import RESAMPLES, break_even_cost, clustered_bootstrap, compared, smallest_p

COLUMNS = ("solver", "protocol", "seed", "layout", "condition", "target_x", "target_y", "gradient_cost",
           "mujoco_final_error", "mujoco_success", "mujoco_max_penetration", "mujoco_trajectory_error",
           "warp_final_error", "warp_success", "warp_penetration", "warp_trajectory_error", "l1", "l2", "best_loss",
           "mujoco_min_error", "mujoco_reach_time", "mujoco_reach_error")
GRADIENT_SOLVERS, EVOLUTIONARY_SOLVERS = ("adam", "hybrid"), ("ga", "cmaes")


@dataclasses.dataclass
class StudyArgs:
    data: str = option("runs/study.csv.gz", "the per-target table (gzip CSV): written from --runs, else read "
                                            "(several comma-separated: read as one table)")
    runs: str | None = option(None, "folders of reproduce run folders (a sweep's <out>/runs) or run folders, "
                                    "comma-separated")
    gradient_cost: float = option(4.0, "the gradient cost whose runs the main tables show, where the gradient "
                                       "solvers ran at several (the break-even table uses them all)")
    baseline: str | None = option(None, "the per-target table of the same study under other settings (e.g. the "
                                        "defaults against tuned ones): each solver's final error against it")
    out: str = option("runs/study", "folder for study.md and study.json")


def run_folders(root: Path) -> list[Path]:
    """`root` if it is a reproduce run folder, else the run folders in it."""
    return [root] if (root / "config.json").exists() else sorted(p for p in root.iterdir() if (p / "config.json").exists())


def export(runs, data: Path) -> int:
    """Every unit's per-target results under `runs` (a folder or a list of them) into `data` (gzip
    CSV) and its sidecar JSON."""
    rows, provenance = [], []
    roots = [runs] if isinstance(runs, (str, Path)) else list(runs)
    for folder in [f for root in roots for f in run_folders(Path(root))]:
        record = json.loads((folder / "config.json").read_text())
        cfg = record["config"]
        provenance.append({"run": folder.as_posix(), "config": cfg, "environment": record.get("environment")})
        for unit in sorted((folder / "units").glob("*.npz")):
            layout, condition = unit.stem.split("__")
            if layout.startswith("cases") or unit.name.startswith("."):
                continue
            with np.load(unit) as z:
                n = len(z["targets"])
                missing = np.full(n, np.nan)  # a run without the MuJoCo replay (--no-mujoco)
                value = lambda key: z[key] if key in z.files else missing  # noqa: E731
                reach = (_reach(z["mujoco_ee"], z["targets"], cfg["success_threshold"], cfg["dt"])
                         if "mujoco_ee" in z.files else (missing,) * 3)
                for i in range(n):
                    rows.append([cfg["solver"], cfg["protocol"], cfg["seed"], layout, condition,
                                 *z["targets"][i], float(z["gradient_cost"]),
                                 *(value(k)[i] for k in ("mujoco_final_error", "mujoco_success", "mujoco_max_penetration",
                                                     "mujoco_trajectory_error", "warp_final_error", "warp_success",
                                                     "warp_penetration", "warp_trajectory_error")),
                                 *z["link_lengths"][i], z["best_loss"][i], *(r[i] for r in reach)])
    if not rows:
        raise ValueError(f"no reproduce units under {runs}")
    write_csv_gz(data, COLUMNS, rows)
    atomic_write_text(data.with_suffix("").with_suffix(".json"), json.dumps(to_jsonable({"runs": provenance}), indent=1))
    return len(rows)


def _reach(ee, targets, threshold: float, dt: float) -> tuple[np.ndarray, ...]:
    """From end-effector paths (n, T + 1, 2): the least distance to the target over the path (m), the
    first time it comes within `threshold` (s) and its distance then (m), both NaN where it never
    does: the paper's rule, "until the target is reached or the time limit"."""
    distance = np.linalg.norm(ee - targets[:, None], axis=-1)
    within = distance < threshold
    reached = within.any(1)
    first = np.argmax(within, axis=1)
    at_first = distance[np.arange(len(distance)), first]
    return distance.min(1), np.where(reached, first * dt, np.nan), np.where(reached, at_first, np.nan)


def data_files(data) -> list[Path]:
    """The files of a --data value: one path, or several comma-separated (runs made apart, e.g. the
    gradient solvers at other costs)."""
    return [Path(p) for p in str(data).split(",")] if isinstance(data, str) else [Path(data)]


def load(data) -> dict[str, np.ndarray]:
    """The per-target table as columns (strings for the names, float64 for the numbers); several
    files (a list or a comma-separated string) are read as one table."""
    paths = data_files(data) if isinstance(data, str) else (list(data) if isinstance(data, (list, tuple)) else [data])
    cols = read_csv_gz(paths, COLUMNS)
    for name in COLUMNS[5:]:
        cols[name] = cols[name].astype(np.float64)
    cols["seed"] = cols["seed"].astype(int)
    return cols


def seed_by_target(cols, metric: str, **where) -> tuple[np.ndarray, np.ndarray] | None:
    """metric as (n_seeds, n_targets) for the rows matching `where` (targets in a fixed order), and the seeds."""
    keep = np.ones(len(cols["solver"]), bool)
    for key, value in where.items():
        keep &= cols[key] == value
    if not keep.any():
        return None
    seeds = np.unique(cols["seed"][keep])
    order = np.lexsort((cols["target_y"][keep], cols["target_x"][keep], cols["seed"][keep]))
    values = cols[metric][keep][order]
    if values.size % len(seeds):
        raise ValueError(f"{where}: the seeds do not share their targets")
    return values.reshape(len(seeds), -1), seeds


def _difference(a, b) -> np.ndarray | None:
    """a - b, two seed_by_target matrices over the seeds both ran (None where they share none, or
    their targets differ)."""
    if a is None or b is None:
        return None
    common = np.intersect1d(a[1], b[1])
    if not common.size:
        return None
    a, b = (m[0][np.isin(m[1], common)] for m in (a, b))
    return a - b if a.shape == b.shape else None


def _paired(cols, metric, first: dict, second: dict) -> np.ndarray | None:
    """Two cells of this study, paired over the seeds both ran."""
    return _difference(seed_by_target(cols, metric, **first), seed_by_target(cols, metric, **second))


def _paired_between(cols, base, metric, where: dict) -> np.ndarray | None:
    """This study's cell against the same cell of the baseline, over the seeds both ran."""
    return _difference(seed_by_target(cols, metric, **where), seed_by_target(base, metric, **where))


def judge(cols) -> str:
    """"mujoco" where every row was replayed in MuJoCo, else "warp" (a study run with --no-mujoco)."""
    return "mujoco" if np.all(np.isfinite(cols["mujoco_final_error"])) else "warp"


def at_gradient_cost(cols, gradient_cost: float):
    """The rows of the gradient solvers at `gradient_cost` (where they ran at several) and every
    other row; and the costs they ran at."""
    gradient_rows = np.isin(cols["solver"], GRADIENT_SOLVERS)
    costs = np.unique(cols["gradient_cost"][gradient_rows])
    if len(costs) > 1:
        if gradient_cost not in costs:
            raise ValueError(f"gradient_cost={gradient_cost:g}: the gradient solvers ran at {costs.tolist()}")
        keep = ~gradient_rows | (cols["gradient_cost"] == gradient_cost)
        cols = {k: v[keep] for k, v in cols.items()}
    return cols, costs


def solver_order(cols) -> list[str]:
    """The solvers of the table: the evolutionary ones first, then the gradient ones, then others."""
    known = EVOLUTIONARY_SOLVERS + GRADIENT_SOLVERS
    present = set(cols["solver"])
    return [s for s in known if s in present] + sorted(present - set(known))


def tables(cols, gradient_cost: float = 4.0, baseline=None) -> dict:
    """The study's tables; the comparisons use the judge's final error (MuJoCo's where replayed).
    Where the gradient solvers ran at several gradient costs, the main tables show them at
    `gradient_cost` and a break-even table uses every cost. Co-design variants (conditions
    "codesign+<ablation>") are compared with plain co-design; `baseline` (the columns of the same
    study under other settings) with each solver's cells."""
    by = judge(cols)
    all_costs = cols
    cols, costs = at_gradient_cost(cols, gradient_cost)
    # the loss's tracking term is a mean squared distance (m^2): its root is a distance like the final error
    cols = {**cols, "mujoco_rms_error": np.sqrt(cols["mujoco_trajectory_error"])}
    metric = f"{by}_final_error"
    layouts, conditions = sorted(set(cols["layout"])), sorted(set(cols["condition"]))
    solvers = solver_order(cols)
    cells = []
    for layout in layouts:
        for condition in conditions:
            for solver in solvers:
                where = dict(layout=layout, condition=condition, solver=solver)
                m = seed_by_target(cols, metric, **where)
                if m is None:
                    continue
                shown = ("mujoco_final_error", "mujoco_success", "mujoco_max_penetration", "mujoco_rms_error",
                         "warp_final_error") if by == "mujoco" else ("warp_final_error", "warp_success")
                stats = {name: clustered_bootstrap(seed_by_target(cols, name, **where)[0], seed=1, effect=False)
                         for name in shown}
                cells.append({**where, "seeds": len(m[1]), "targets": m[0].shape[1],
                              **{k: {"mean": v["mean"], "ci95": v["ci95"]} for k, v in stats.items()}})
    delta = compared([({"solver": s, "layout": lay}, d) for s in solvers for lay in layouts
                      if (d := _paired(cols, metric, dict(solver=s, layout=lay, condition="control"),
                                       dict(solver=s, layout=lay, condition="codesign"))) is not None], seed=2)
    plain = [c for c in conditions if c in ("control", "codesign")]
    versus = compared([({"layout": lay, "condition": c, "gradient": g, "evolutionary": e}, d)
                       for lay in layouts for c in plain for g in GRADIENT_SOLVERS for e in EVOLUTIONARY_SOLVERS
                       if (d := _paired(cols, metric, dict(solver=g, layout=lay, condition=c),
                                        dict(solver=e, layout=lay, condition=c))) is not None], seed=3)
    record = {"judge": by, "cells": cells, "codesign_delta": delta, "gradient_versus_evolutionary": versus}
    if by == "mujoco":
        record["warp_against_mujoco"] = _warp_against_mujoco(cols)
    variants = [c for c in conditions if c.startswith("codesign+")]
    if variants:
        record["ablations"] = compared([
            ({"solver": s, "layout": lay, "variant": v}, d) for s in solvers for lay in layouts for v in variants
            if (d := _paired(cols, metric, dict(solver=s, layout=lay, condition=v),
                             dict(solver=s, layout=lay, condition="codesign"))) is not None], seed=5)
    if baseline is not None:
        if judge(baseline) != by:
            raise ValueError("the baseline was judged by another simulator (one of the two has no MuJoCo replay)")
        base, _ = at_gradient_cost(baseline, gradient_cost)
        pairs = [({"solver": s, "layout": lay, "condition": c}, d) for s in solvers for lay in layouts for c in plain
                 if (d := _paired_between(cols, base, metric, dict(solver=s, layout=lay, condition=c))) is not None]
        record["against_baseline"] = compared(pairs, seed=6)
        if pairs:
            each = np.abs(np.concatenate([d.ravel() for _, d in pairs]))
            record["against_baseline_targets"] = {
                "targets": int(each.size), "identical": int(np.count_nonzero(each == 0)), "median": float(np.median(each)),
                "over_1mm": int(np.count_nonzero(each > 1e-3)), "largest": float(each.max())}
    if len(costs) > 1:
        record["break_even"] = _break_even(all_costs, metric, layouts, conditions)
    return record


def _warp_against_mujoco(cols) -> dict:
    """How far the optimiser's own final error is from the MuJoCo replay's: per cell (the mean
    over its seeds and targets) and per target (m)."""
    gap = np.abs(cols["warp_final_error"] - cols["mujoco_final_error"])
    cell = np.char.add(np.char.add(np.char.add(cols["solver"], "/"), np.char.add(cols["layout"], "/")),
                       cols["condition"])
    cell_gaps = [abs(cols["warp_final_error"][cell == c].mean() - cols["mujoco_final_error"][cell == c].mean())
                 for c in np.unique(cell)]
    return {"cells": len(cell_gaps), "largest_cell_gap": float(max(cell_gaps)), "targets": int(gap.size),
            "largest_target_gap": float(gap.max()), "targets_over_1mm": int(np.count_nonzero(gap > 1e-3))}


def _break_even(cols, metric, layouts, conditions) -> list[dict]:
    """Per layout and condition, over the costs the gradient solvers ran at in that cell (runs at
    other costs may cover fewer layouts) and the seeds that every one of them ran (or fewer seeds
    than the main tables): the gradient solvers that ran all of those seeds at every cost, against
    the evolutionary solvers on the same seeds."""
    out = []
    gradient_rows = np.isin(cols["solver"], GRADIENT_SOLVERS)
    for layout in layouts:
        for condition in conditions:
            where = dict(layout=layout, condition=condition)
            in_cell = gradient_rows & (cols["layout"] == layout) & (cols["condition"] == condition)
            costs = np.unique(cols["gradient_cost"][in_cell])
            if len(costs) < 2:
                continue
            gradient = {g: runs for g in GRADIENT_SOLVERS
                        if all(runs := [seed_by_target(cols, metric, solver=g, gradient_cost=c, **where)
                                        for c in costs])}
            evolutionary = {e: m for e in EVOLUTIONARY_SOLVERS
                            if (m := seed_by_target(cols, metric, solver=e, **where))}
            if not gradient or not evolutionary:
                continue
            evolutionary_seeds = set.intersection(*(set(m[1]) for m in evolutionary.values()))
            covered = {g: evolutionary_seeds.intersection(*(set(m[1]) for m in runs)) for g, runs in gradient.items()}
            seeds = max(covered.values(), key=len)  # the most seeds one gradient solver ran at every cost
            if not seeds:
                continue
            pick = lambda m: m[0][np.isin(m[1], sorted(seeds))]  # noqa: E731
            entered = [g for g in gradient if seeds <= covered[g]]
            out.append({**where, "seeds": len(seeds), "gradient_solvers": entered,
                        **break_even_cost(costs, {g: np.stack([pick(m) for m in gradient[g]]) for g in entered},
                                          {e: pick(m) for e, m in evolutionary.items()}, seed=4)})
    return out


def interval_text(entry, scale=1.0, digits=2) -> str:
    lo, hi = entry["ci95"]
    return f"{scale * entry['mean']:.{digits}f} [{scale * lo:.{digits}f}, {scale * hi:.{digits}f}]"


def p_text(value: float, resamples: int) -> str:
    floor = smallest_p(resamples)
    if value <= floor * (1 + 1e-9):  # the smallest p the bootstrap resolves
        return f"≤ {floor:.0e}"
    return f"{value:.1e}" if value < 0.001 else f"{value:.3f}"


def p_cells(c: dict) -> str:
    """The p and Holm's p of a comparison, as two table cells."""
    return f"{p_text(c['p'], c['resamples'])} | {p_text(c['p_holm'], c['resamples'])}"


def study_command(data_name: str, baseline_name: str | None = None, gradient_cost: float = 4.0) -> str:
    """The command line that makes these tables from the committed data."""
    cost = f" --gradient-cost {gradient_cost:g}" if gradient_cost != 4.0 else ""
    return f"codesign study --data {data_name}{cost}" + (f" --baseline {baseline_name}" if baseline_name else "")


def markdown(record: dict, data_name: str, baseline_name: str | None = None, gradient_cost: float = 4.0) -> str:
    cells, by = record["cells"], record["judge"]
    judge = "MuJoCo" if by == "mujoco" else "Warp (no MuJoCo replay in these runs)"
    seeds = sorted({c["seeds"] for c in cells})
    lines = [f"# The study, judged in {judge}", "",
             f"From `{data_name}` (`{study_command(data_name, baseline_name, gradient_cost)}`). Every number is a "
             "mean over seeds and "
             f"targets ({', '.join(map(str, seeds))} seeds) with its 95 % clustered-bootstrap interval "
             "(experiments/study_statistics.py); distances in cm. MuJoCo: the designs replayed in MuJoCo C "
             "with contacts; Warp: the optimiser's own rollout. p: the two-sided p-value of the same bootstrap "
             f"(a table of m comparisons resamples max({RESAMPLES}, 200 m) times, so that Holm's correction can reach "
             "0.01; '≤': the smallest p its resampling resolves); p, Holm: corrected across the "
             "comparisons of its table.", "",
             "## Final error, success and penetration per solver", ""]
    if "warp_against_mujoco" in record:
        w = record["warp_against_mujoco"]
        lines += [f"Warp against MuJoCo: the cell means of the final error differ by at most "
                  f"{w['largest_cell_gap']:.1e} m over the {w['cells']} cells; per target by at most "
                  f"{w['largest_target_gap']:.1e} m, and by more than 1 mm at {w['targets_over_1mm']} of the "
                  f"{w['targets']} targets.", ""]
    if by == "mujoco":
        lines += ["| layout | condition | solver | final error, MuJoCo (cm) | success, MuJoCo | max penetration, "
                  "MuJoCo (mm) | RMS error over the trajectory, MuJoCo (cm) | final error, Warp (cm) |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {c['layout']} | {c['condition']} | {c['solver']} | {interval_text(c['mujoco_final_error'], 100)} "
                  f"| {interval_text(c['mujoco_success'])} | {interval_text(c['mujoco_max_penetration'], 1000)} "
                  f"| {interval_text(c['mujoco_rms_error'], 100)} | {interval_text(c['warp_final_error'], 100)} |" for c in cells]
    else:
        lines += ["| layout | condition | solver | final error, Warp (cm) | success, Warp |", "|---|---|---|---|---|"]
        lines += [f"| {c['layout']} | {c['condition']} | {c['solver']} | {interval_text(c['warp_final_error'], 100)} "
                  f"| {interval_text(c['warp_success'])} |" for c in cells]
    lines += ["", f"## Co-design Delta under each solver (control - co-design final error in {judge}; > 0: co-design "
              "better)", "", f"Holm's correction across the {len(record['codesign_delta'])} comparisons of this table.",
              "", "| solver | layout | Delta (cm) | d_z | p | p, Holm |", "|---|---|---|---|---|---|"]
    lines += [f"| {d['solver']} | {d['layout']} | {interval_text(d, 100)} | {_effect(d)} | {p_cells(d)} |"
              for d in record["codesign_delta"]]
    if record["gradient_versus_evolutionary"]:
        lines += ["", f"## Gradient against evolutionary solvers (gradient - evolutionary final error in {judge}; < 0: "
                  "the gradient solver better)", "",
                  f"Holm's correction across the {len(record['gradient_versus_evolutionary'])} comparisons of this table."
                  + _fewer_seeds(record["gradient_versus_evolutionary"], cells),
                  "", "| layout | condition | gradient | evolutionary | difference (cm) | d_z | p | p, Holm |",
                  "|---|---|---|---|---|---|---|---|"]
        lines += [f"| {v['layout']} | {v['condition']} | {v['gradient']} | {v['evolutionary']} | {interval_text(v, 100)} "
                  f"| {_effect(v)} | {p_cells(v)} |" for v in record["gradient_versus_evolutionary"]]
    if record.get("ablations"):
        lines += ["", f"## Co-design variants against plain co-design (variant - co-design final error in {judge}; "
                  "< 0: the variant better)", "",
                  f"Holm's correction across the {len(record['ablations'])} comparisons of this table.", "",
                  "| solver | layout | variant | difference (cm) | d_z | p | p, Holm |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {a['solver']} | {a['layout']} | {a['variant']} | {interval_text(a, 100)} | {_effect(a)} "
                  f"| {p_cells(a)} |" for a in record["ablations"]]
    if record.get("against_baseline"):
        lines += ["", f"## Against the baseline (this study - the baseline's final error in {judge}; < 0: this "
                  "study's settings better)", "",
                  f"The baseline: `{baseline_name}`, each cell over the seeds both ran. Holm's correction across the "
                  f"{len(record['against_baseline'])} comparisons of this table.", "",
                  "| solver | layout | condition | difference (cm) | d_z | p | p, Holm |", "|---|---|---|---|---|---|---|"]
        lines += [f"| {a['solver']} | {a['layout']} | {a['condition']} | {interval_text(a, 100)} | {_effect(a)} "
                  f"| {p_cells(a)} |" for a in record["against_baseline"]]
        t = record["against_baseline_targets"]
        lines += ["", f"Target by target, over the {t['targets']} pairs: {t['identical']} identical, the median "
                  f"difference {t['median']:.1e} m, {t['over_1mm']} over 1 mm, the largest {t['largest']:.1e} m."]
    if record.get("break_even"):
        cost_sets = {tuple(b["costs"]) for b in record["break_even"]}
        shared = next(iter(cost_sets)) if len(cost_sets) == 1 else None  # else each row names its own
        ran = ("at gradient costs " + ", ".join(f"{c:g}" for c in shared) + " forward rollouts a gradient row"
               if shared else "at the gradient costs each row names, in forward rollouts a gradient row")
        beyond = f"'> {shared[-1]:g}' or '< {shared[0]:g}'" if shared else "'> c' or '< c'"
        lines += ["", "## Break-even gradient cost", "",
                  f"The gradient solvers ran {ran} (the evolutionary ones do not depend on it). Break-even: the "
                  "cost at which the best gradient solver's mean final error equals the best evolutionary solver's "
                  "(interpolated in log cost); below it the gradient solver wins. It uses the seeds every cost ran, "
                  "and the gradient solvers that ran all of them. 95 % interval from the clustered bootstrap; "
                  f"{beyond}: beyond the measured costs.", "",
                  "| layout | condition | break-even cost | best gradient error at each cost (cm) | best evolutionary "
                  "error (cm) | seeds | gradient solvers |", "|---|---|---|---|---|---|---|"]
        errors = lambda b: ", ".join(("" if shared else f"{c:g}: ") + f"{100 * v:.2f}"  # noqa: E731
                                     for c, v in zip(b["costs"], b["best_gradient"]))
        lines += [f"| {b['layout']} | {b['condition']} | {_cost(b['break_even'], b['costs'])} "
                  f"[{_cost(b['ci95'][0], b['costs'])}, {_cost(b['ci95'][1], b['costs'])}] | {errors(b)} "
                  f"| {100 * b['best_evolutionary']:.2f} | {b['seeds']} | {', '.join(b['gradient_solvers'])} |"
                  for b in record["break_even"]]
    return "\n".join(lines) + "\n"


def _fewer_seeds(comparisons: list[dict], cells: list[dict]) -> str:
    """A sentence where some comparison pairs fewer seeds than the table's cells ran (e.g. a gradient
    solver run at this cost over fewer seeds than the evolutionary ones)."""
    most = max(c["seeds"] for c in cells)
    fewer = sorted({c["seeds"] for c in comparisons if c["seeds"] < most})
    if not fewer:
        return ""
    return (f" Each pairs the seeds both solvers ran: {' or '.join(map(str, fewer))} seeds where one of them ran "
            f"fewer than {most}.")


def _cost(value: float, costs) -> str:
    if value == np.inf:
        return f"> {costs[-1]:g}"
    if value == 0:
        return f"< {costs[0]:g}"
    return f"{value:.1f}"


def _effect(comparison: dict) -> str:
    return interval_text({"mean": comparison["effect_dz"], "ci95": comparison["effect_ci95"]})


def run_study(args: StudyArgs, log=print) -> Path:
    files, out = data_files(args.data), Path(args.out)
    if args.runs is not None:
        if len(files) > 1:
            raise ValueError(f"--data {args.data}: --runs writes one file; name one")
        log(f"{export(args.runs.split(','), files[0])} per-target rows -> {files[0]}")
    named = [("--data", p) for p in files] + [("--baseline", p)
                                              for p in (data_files(args.baseline) if args.baseline else [])]
    for option_name, path in named:
        if not path.exists():
            hint = "; give --runs to write it" if option_name == "--data" else ""
            raise ValueError(f"{option_name} {path} does not exist{hint}")
    record = tables(load(files), args.gradient_cost, None if args.baseline is None else load(args.baseline))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "study.json", json.dumps(to_jsonable(record), indent=1))
    atomic_write_text(out / "study.md", markdown(record, ",".join(p.as_posix() for p in files), args.baseline,
                                                 args.gradient_cost))
    return out
