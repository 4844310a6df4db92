"""The sweep's report: every metric over seeds (mean and 95 % CI across seeds), the seed-paired
co-design Delta, solver-against-solver differences, and a figure with error bars."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import numpy as np

from .drawing import plt, save
from .records import atomic_write_text, to_jsonable

METRICS = ("final_error", "success", "collision")
# two-sided 95 % Student-t quantiles by degrees of freedom (1..30); 1.96 beyond
_T95 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
        2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def mean_ci(values) -> dict:
    """Mean and 95 % confidence interval (Student t) of per-seed values; the CI is NaN for one seed."""
    v = np.asarray(values, np.float64)
    mean = float(v.mean())
    if v.size < 2:
        return {"mean": mean, "ci95": [math.nan, math.nan], "seeds": int(v.size)}
    t = _T95[v.size - 2] if v.size - 1 <= len(_T95) else 1.96
    half = t * float(v.std(ddof=1)) / math.sqrt(v.size)
    return {"mean": mean, "ci95": [mean - half, mean + half], "seeds": int(v.size)}


def _per_seed(units) -> dict:
    """(solver, protocol, layout, condition) -> {seed: {metric: mean over the unit's targets}}."""
    table = {}
    for u in units:
        layout, condition = u.key.split("__")
        with np.load(u.path) as z:
            values = {m: float(np.mean(z[f"warp_{m}"])) for m in METRICS}
            if "mujoco_final_error" in z.files:  # the replay in MuJoCo C, and how far Warp's numbers are from it
                values["mujoco_final_error"] = float(np.mean(z["mujoco_final_error"]))
                values["warp_mujoco_gap"] = float(np.mean(np.abs(z["warp_final_error"] - z["mujoco_final_error"])))
        table.setdefault((u.run.solver, u.run.protocol, layout, condition), {})[u.run.seed] = values
    return table


def build_sweep_report(out: Path, units) -> dict:
    table = _per_seed(units)
    rows = []
    for (solver, protocol, layout, condition), by_seed in sorted(table.items()):
        metrics = sorted(next(iter(by_seed.values())))
        rows.append({"solver": solver, "protocol": protocol, "layout": layout, "condition": condition,
                     **{m: mean_ci([by_seed[s][m] for s in sorted(by_seed)]) for m in metrics}})
    delta = []
    for (solver, protocol, layout) in sorted({(s, p, lay) for s, p, lay, _ in table}):
        control, codesign = table.get((solver, protocol, layout, "control")), table.get((solver, protocol, layout, "codesign"))
        if control and codesign:
            seeds = sorted(set(control) & set(codesign))
            delta.append({"solver": solver, "protocol": protocol, "layout": layout,
                          "delta_final_error": mean_ci([control[s]["final_error"] - codesign[s]["final_error"]
                                                        for s in seeds]),
                          "delta_success": mean_ci([codesign[s]["success"] - control[s]["success"] for s in seeds])})
    versus = []
    groups = sorted({(p, lay, c) for _, p, lay, c in table})
    solver_names = sorted({s for s, *_ in table})
    for (protocol, layout, condition), (a, b) in itertools.product(groups, itertools.combinations(solver_names, 2)):
        ta, tb = table.get((a, protocol, layout, condition)), table.get((b, protocol, layout, condition))
        if ta and tb:
            seeds = sorted(set(ta) & set(tb))
            versus.append({"protocol": protocol, "layout": layout, "condition": condition, "first": a, "second": b,
                           "final_error_difference": mean_ci([ta[s]["final_error"] - tb[s]["final_error"]
                                                              for s in seeds])})
    record = {"rows": rows, "codesign_delta": delta, "solver_versus_solver": versus}
    atomic_write_text(out / "sweep.json", json.dumps(to_jsonable(record), indent=1))
    figure = _figure(rows, out)
    atomic_write_text(out / "sweep.md", _markdown(record, figure))
    return record


def _figure(rows, out: Path) -> str:
    conditions = sorted({r["condition"] for r in rows})
    fig, axes = plt.subplots(1, len(conditions), figsize=(6 * len(conditions), 3.5), squeeze=False)
    keys = sorted({(r["solver"], r["protocol"]) for r in rows})
    layouts = sorted({r["layout"] for r in rows})
    width = 0.8 / max(1, len(keys))
    for ax, condition in zip(axes[0], conditions):
        for i, key in enumerate(keys):
            sel = {r["layout"]: r["final_error"] for r in rows if (r["solver"], r["protocol"]) == key
                   and r["condition"] == condition}
            x = np.arange(len(layouts)) + i * width
            means = [sel[lay]["mean"] if lay in sel else np.nan for lay in layouts]
            err = [[(m - sel[lay]["ci95"][0]) if lay in sel and np.isfinite(sel[lay]["ci95"][0]) else 0 for lay, m in
                    zip(layouts, means)], [(sel[lay]["ci95"][1] - m) if lay in sel and np.isfinite(sel[lay]["ci95"][1])
                                           else 0 for lay, m in zip(layouts, means)]]
            ax.bar(x, means, width, yerr=err, capsize=2, label=f"{key[0]} ({key[1]})")
        ax.set_xticks(np.arange(len(layouts)) + 0.4 - width / 2, layouts)
        ax.set_title(condition)
        ax.set_ylabel("mean final error (m), 95 % CI over seeds")
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=6)
    return Path(save(fig, str(out / "sweep_final_error"))).name


def _fmt(entry) -> str:
    lo, hi = entry["ci95"]
    ci = f" [{lo:.4f}, {hi:.4f}]" if np.isfinite(lo) else ""
    return f"{entry['mean']:.4f}{ci}"


def _markdown(record, figure) -> str:
    replayed = all("mujoco_final_error" in r for r in record["rows"])
    lines = ["# Sweep: results over seeds", "", "Mean over each unit's targets, then mean and 95 % CI (Student t) "
             "across seeds." + (" MuJoCo: the final error of the same designs replayed in MuJoCo C; gap: the mean "
                                "over targets of |Warp - MuJoCo| final error." if replayed else ""), "",
             "| solver | protocol | layout | condition | final error (m) | success | collision |"
             + (" final error, MuJoCo (m) | gap (m) |" if replayed else "") + " seeds |",
             "|---|---|---|---|---|---|---|---|" + ("---|---|" if replayed else "")]
    for r in record["rows"]:
        mujoco = (f" {_fmt(r['mujoco_final_error'])} | {r['warp_mujoco_gap']['mean']:.2e} |" if replayed else "")
        lines.append(f"| {r['solver']} | {r['protocol']} | {r['layout']} | {r['condition']} | {_fmt(r['final_error'])} "
                     f"| {_fmt(r['success'])} | {r['collision']['mean']:.2e} |{mujoco} {r['final_error']['seeds']} |")
    if record["codesign_delta"]:
        lines += ["", "## Seed-paired co-design Delta (control - co-design final error; positive: co-design better)",
                  "", "| solver | protocol | layout | Delta final error (m) | Delta success |", "|---|---|---|---|---|"]
        lines += [f"| {d['solver']} | {d['protocol']} | {d['layout']} | {_fmt(d['delta_final_error'])} | "
                  f"{_fmt(d['delta_success'])} |" for d in record["codesign_delta"]]
    if record["solver_versus_solver"]:
        lines += ["", "## Solver against solver (first - second final error, paired by seed)", "",
                  "| protocol | layout | condition | first | second | difference (m) |", "|---|---|---|---|---|---|"]
        lines += [f"| {v['protocol']} | {v['layout']} | {v['condition']} | {v['first']} | {v['second']} | "
                  f"{_fmt(v['final_error_difference'])} |" for v in record["solver_versus_solver"]]
    lines += ["", f"![final error over seeds]({figure})"]
    return "\n".join(lines) + "\n"
