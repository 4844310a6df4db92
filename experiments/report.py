"""Summary tables (Markdown + CSV) with paired statistics, and the run's report.md linking every figure."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from . import paired_statistics as st

from . import figures
from .drawing import only_formats
from .records import atomic_write_text, to_jsonable
from .workers import run_jobs


def summary_rows(units, layouts, seed=0) -> list[dict]:
    rows = []
    for name in layouts:
        ctrl, co = units.get(f"{name}__control"), units.get(f"{name}__codesign")
        if ctrl is None or co is None:
            continue
        fe = st.paired_summary(ctrl["warp_final_error"], co["warp_final_error"], seed=seed)
        te = st.paired_summary(ctrl["warp_trajectory_error"], co["warp_trajectory_error"], seed=seed)
        su = st.paired_summary(ctrl["warp_success"], co["warp_success"], higher_is_better=True, seed=seed)
        row = {
            "layout": name, "targets": fe["n"],
            "final_error_control": fe["control_mean"], "final_error_codesign": fe["codesign_mean"],
            "delta_final_mean": fe["delta_mean"], "delta_final_mean_ci_low": fe["delta_mean_ci"][0],
            "delta_final_mean_ci_high": fe["delta_mean_ci"][1], "delta_final_median": fe["delta_median"],
            "delta_final_median_ci_low": fe["delta_median_ci"][0], "delta_final_median_ci_high": fe["delta_median_ci"][1],
            "wilcoxon_p": fe["wilcoxon"]["p"], "codesign_win_rate": fe["codesign_win_rate"],
            "control_win_rate": fe["control_win_rate"],
            "trajectory_error_control": te["control_mean"], "trajectory_error_codesign": te["codesign_mean"],
            "success_control": su["control_mean"], "success_codesign": su["codesign_mean"],
            "delta_success": su["delta_mean"],
            "weighted_collision_control": float(np.mean(ctrl["warp_weighted_collision"])),
            "weighted_collision_codesign": float(np.mean(co["warp_weighted_collision"])),
            "mean_link_sum_codesign": float(np.mean(co["link_lengths"].sum(1))),
        }
        if "mujoco_final_error" in co:
            for label, unit in (("control", ctrl), ("codesign", co)):
                row[f"mujoco_final_error_{label}"] = float(np.mean(unit["mujoco_final_error"]))
                row[f"mujoco_success_{label}"] = float(np.mean(unit["mujoco_success"]))
                row[f"mujoco_contact_steps_{label}"] = float(np.mean(unit["mujoco_contact_steps"]))
                row[f"warp_mujoco_gap_{label}"] = float(np.mean(np.abs(unit["mujoco_final_error"]
                                                                       - unit["warp_final_error"])))
        rows.append(row)
    return rows


def _markdown(rows) -> str:
    if not rows:
        return "(no finished layout pairs)\n"
    cols = [("layout", "{}"), ("targets", "{}"), ("final_error_control", "{:.4f}"), ("final_error_codesign", "{:.4f}"),
            ("delta_final_mean", "{:+.4f}"), ("delta_final_median", "{:+.4f}"), ("wilcoxon_p", "{:.3g}"),
            ("codesign_win_rate", "{:.2f}"), ("success_control", "{:.2f}"), ("success_codesign", "{:.2f}"),
            ("weighted_collision_control", "{:.4f}"), ("weighted_collision_codesign", "{:.4f}")]
    if "mujoco_final_error_codesign" in rows[0]:
        cols += [("mujoco_final_error_control", "{:.4f}"), ("mujoco_final_error_codesign", "{:.4f}"),
                 ("mujoco_success_control", "{:.2f}"), ("mujoco_success_codesign", "{:.2f}"),
                 ("warp_mujoco_gap_control", "{:.4f}"), ("warp_mujoco_gap_codesign", "{:.4f}")]
    head = "| " + " | ".join(c for c, _ in cols) + " |"
    lines = [head, "|" + "---|" * len(cols)]
    for r in rows:
        lines.append("| " + " | ".join(fmt.format(r[c]) for c, fmt in cols) + " |")
    ci = [f"- layout {r['layout']}: mean Delta 95% CI [{r['delta_final_mean_ci_low']:+.4f}, "
          f"{r['delta_final_mean_ci_high']:+.4f}] m, median Delta CI [{r['delta_final_median_ci_low']:+.4f}, "
          f"{r['delta_final_median_ci_high']:+.4f}] m" for r in rows]
    return "\n".join(lines) + "\n\nBootstrap intervals (2000 resamples):\n" + "\n".join(ci) + "\n"


def _csv(rows) -> str:
    buf = io.StringIO()
    if rows:
        w = csv.DictWriter(buf, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return buf.getvalue()


# the report's slowest figures (about 3-6 s each on a 2-core machine, most of it in savefig): a warm
# pool draws each one's PNG and its PDF in two interpreters, and starts them first
SLOW_FIGURES = ("Delta maps (Fig. 3)", "case studies", "convergence per generation", "single target (Fig. 2)")


def _pooled_figures(pool, jobs) -> list:
    """The figure jobs' PNG paths, drawn by a warm pool: the slow figures first, and each split
    into its PNG and its PDF (the same files as one job writes) where the pool has an
    interpreter for every part of them."""
    slow = [i for i, (key, _, _) in enumerate(jobs) if key in SLOW_FIGURES]
    split = pool.size >= 2 * len(slow)
    tasks, png_task = [], {}
    for i in slow + [i for i in range(len(jobs)) if i not in slow]:
        _, fn, a = jobs[i]
        png_task[i] = len(tasks)
        if split and i in slow:
            tasks += [(only_formats, (("png",), fn, *a)), (only_formats, (("pdf",), fn, *a))]
        else:
            tasks.append((fn, a))
    results = pool.run_jobs(tasks)
    return [results[png_task[i]] for i in range(len(jobs))]


def build_report(out: Path, args, units, pool=None) -> dict:
    """The figures, tables and report.md of a run's saved units; figures drawn by `pool`'s
    interpreters (workers.WorkerPool) when given, else by fresh ones."""
    out = Path(out)
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    layouts = list(args.layouts)
    pairs = figures.unit_pairs(units, layouts)
    jobs = [("layouts and target grids", figures.layouts, (fig_dir / "fig_layouts", args.spacing, args.margin))]
    if args.case_layout:
        jobs.append(("single target (Fig. 2)", figures.single_target, (units, args.case_layout, fig_dir)))
    if pairs:
        jobs += [(key, fn, (pairs, fig_dir)) for key, fn in (
            ("Delta maps (Fig. 3)", figures.delta_maps), ("histograms (Fig. 4)", figures.histograms),
            ("sector bars (Fig. 5)", figures.sectors), ("ring bars", figures.rings), ("ECDFs", figures.ecdfs),
            ("win rates per sector and ring", figures.win_rates), ("convergence per generation", figures.convergence))]
    if args.case_layout:
        jobs.append(("case studies", figures.case_studies, (units, args.case_layout, fig_dir)))
    if pairs:
        jobs += [("MuJoCo verification", figures.mujoco_gap, (pairs, fig_dir)),
                 ("remedies (ablations)", figures.ablations, (units, layouts, args.ablations, fig_dir))]
    # matplotlib draws in single-threaded Python: one figure a core, in worker interpreters
    if pool is None:
        paths = run_jobs([(fn, a) for _, fn, a in jobs])
    else:
        paths = _pooled_figures(pool, jobs)
    made = {key: Path(path).relative_to(out).as_posix() for (key, _, _), path in zip(jobs, paths) if path}
    rows = summary_rows(units, layouts, seed=args.seed)
    atomic_write_text(out / "summary.csv", _csv(rows))
    table = _markdown(rows)
    atomic_write_text(out / "summary.md", table)
    total_seconds = sum(float(u["seconds"]) for u in units.values())
    lines = [f"# Reproduction report ({'quick' if args.quick else 'full'})", "",
             f"Solver `{args.solver}`, protocol `{args.protocol}`, {args.generations} generations x population "
             f"{args.popsize}, horizon {args.sim.horizon} s at dt {args.sim.dt} s, grid spacing {args.spacing} m, seed {args.seed}. "
             f"Units finished: {len(units)}; optimisation + verification time {total_seconds:.0f} s.", "",
             "Delta conventions: error Delta = control - co-design (positive = co-design better); success Delta = "
             "co-design - control; sector/ring bars = co-design - control (negative = co-design better).", "",
             "## Summary (Warp; MuJoCo C replay with contacts beside it)", "", table, "## Figures", ""]
    lines += [f"- {k}: [{v}]({v})" for k, v in made.items()]
    lines += ["", "Data: `units/*.npz` (one per layout x condition), `summary.csv`, `config.json`."]
    atomic_write_text(out / "report.md", "\n".join(lines) + "\n")
    atomic_write_text(out / "summary.json", json.dumps(to_jsonable({"rows": rows, "figures": made}), indent=1))
    return {"rows": rows, "figures": made}
