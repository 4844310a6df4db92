"""The paper's figures, each drawn from saved unit data (never from a live run)."""

from __future__ import annotations

import textwrap

import numpy as np

import diffcodesign as dcd
from . import paired_statistics as st

from .drawing import CODESIGN_COLOR, CONTROL_COLOR, convergence_and_path, draw_arm, draw_path, draw_scene, draw_target
from .drawing import plt, save

VARIANT_COLORS = {"control": CONTROL_COLOR, "codesign": CODESIGN_COLOR}


def _layout_grid(pairs, rows: int = 1, width: float = 3.4, height: float = 3.2, **kwargs):
    """One column of panels per layout (width x height inches each column), `rows` rows."""
    return plt.subplots(rows, len(pairs), figsize=(width * len(pairs), height), squeeze=False, **kwargs)


def unit_pairs(units, layouts):
    """layout -> (targets, control unit, codesign unit) for grid units present for both methods."""
    out = {}
    for name in layouts:
        ctrl, co = units.get(f"{name}__control"), units.get(f"{name}__codesign")
        if ctrl is not None and co is not None:
            out[name] = (co["targets"], ctrl, co)
    return out


def single_target(units, case_layout, out_dir):
    ctrl, co = units.get(f"cases-{case_layout}__control"), units.get(f"cases-{case_layout}__codesign")
    if ctrl is None or co is None:
        return None
    targets = co["targets"]
    wanted = np.array([-0.15, 0.10])
    p = int(np.argmin(np.linalg.norm(targets - wanted, axis=1)))
    panels = [(f"(a) co-design, final error {co['warp_final_error'][p]:.3f} m", co["history_best"][:, p], co["ee"][p],
               co["link_lengths"][p], co["q_final"][p], CODESIGN_COLOR),
              (f"(b) control-only, final error {ctrl['warp_final_error'][p]:.3f} m", ctrl["history_best"][:, p],
               ctrl["ee"][p], ctrl["link_lengths"][p], ctrl["q_final"][p], CONTROL_COLOR)]
    return convergence_and_path(panels, dcd.layout(case_layout), targets[p], str(out_dir / "fig2_single_target"),
                                title=f"layout {case_layout}, target ({targets[p][0]:.2f}, {targets[p][1]:.2f}) m")


def delta_maps(pairs, out_dir):
    fig, axes = _layout_grid(pairs, rows=2, height=6.6)
    for col, (name, (targets, ctrl, co)) in enumerate(pairs.items()):
        rows = [("final error: control - co (m)", ctrl["warp_final_error"] - co["warp_final_error"]),
                ("success: co - control", co["warp_success"] - ctrl["warp_success"])]
        for row, (label, delta) in enumerate(rows):
            ax = axes[row, col]
            draw_scene(ax, dcd.layout(name))
            lim = max(float(np.nanmax(np.abs(delta))), 1e-6)
            sc = ax.scatter(targets[:, 0], targets[:, 1], c=delta, cmap="coolwarm", vmin=-lim, vmax=lim, s=40,
                            edgecolors="k", linewidths=0.3, zorder=5)
            fig.colorbar(sc, ax=ax, fraction=0.046)
            ax.set_title(f"layout {name}\n{label}", fontsize=8)
    fig.suptitle("Delta maps: red = co-design better, blue = control-only better")
    return save(fig, str(out_dir / "fig3_delta_maps"))


def histograms(pairs, out_dir):
    fig, axes = _layout_grid(pairs, width=3.6, height=3.4)
    for col, (name, (targets, ctrl, co)) in enumerate(pairs.items()):
        ax = axes[0, col]
        top = max(float(np.max(co["warp_final_error"])), float(np.max(ctrl["warp_final_error"])), 1e-3)
        bins = np.linspace(0, top, 12)
        ax.hist(co["warp_final_error"], bins=bins, alpha=0.6, color=CODESIGN_COLOR, label="co-design")
        ax.hist(ctrl["warp_final_error"], bins=bins, alpha=0.6, color=CONTROL_COLOR, label="control-only")
        ax.set_xlabel("final error (m)")
        ax.set_ylabel("targets")
        ax.set_title(f"({name})")
        inset = ax.inset_axes([0.58, 0.5, 0.4, 0.45])
        draw_scene(inset, dcd.layout(name))
        inset.plot(targets[:, 0], targets[:, 1], ".", ms=2, color="k")
        inset.set_xticks([])
        inset.set_yticks([])
        if col == 0:
            ax.legend(fontsize=7, loc="upper left")
    return save(fig, str(out_dir / "fig4_histograms"))


def _group_bars(pairs, out_dir, stem, index_fn, n_groups, xlabel, ylabel, value_fn):
    fig, axes = _layout_grid(pairs, sharey=True)
    for col, (name, (targets, ctrl, co)) in enumerate(pairs.items()):
        ax = axes[0, col]
        groups = index_fn(targets)
        values = value_fn(ctrl, co, groups, n_groups)
        colors = ["tab:red" if v < 0 else "tab:blue" for v in np.nan_to_num(values)]
        ax.bar(np.arange(n_groups), np.nan_to_num(values), color=colors)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(np.arange(n_groups))
        ax.set_xlabel(xlabel)
        ax.set_title(f"({name})")
        if col == 0:
            ax.set_ylabel(ylabel)
    return save(fig, str(out_dir / stem))


def _mean_delta(ctrl, co, groups, n):
    return st.grouped_mean(co["warp_final_error"], groups, n) - st.grouped_mean(ctrl["warp_final_error"], groups, n)


def sectors(pairs, out_dir):
    return _group_bars(pairs, out_dir, "fig5_sectors", st.sector_index, st.N_SECTORS, "sector (45 deg)",
                       "mean final error: co - control (m)\n(negative = co-design better)", _mean_delta)


def rings(pairs, out_dir):
    n = len(st.RING_EDGES) - 1
    return _group_bars(pairs, out_dir, "fig5b_rings", st.ring_index, n, "ring (0-0.10-0.15-0.20-max m)",
                       "mean final error: co - control (m)", _mean_delta)


def win_rates(pairs, out_dir):
    fig, axes = _layout_grid(pairs, rows=2, height=5.6, sharey=True)
    for col, (name, (targets, ctrl, co)) in enumerate(pairs.items()):
        win = (co["warp_final_error"] < ctrl["warp_final_error"]).astype(float)
        for row, (fn, n, label) in enumerate([(st.sector_index, st.N_SECTORS, "sector"),
                                              (st.ring_index, len(st.RING_EDGES) - 1, "ring")]):
            ax = axes[row, col]
            rate = st.grouped_mean(win, fn(targets), n)
            ax.bar(np.arange(n), np.nan_to_num(rate), color=CODESIGN_COLOR)
            ax.axhline(0.5, color="k", lw=0.6, ls="--")
            ax.set_ylim(0, 1)
            ax.set_xlabel(label)
            ax.set_title(f"({name}) co-design win rate", fontsize=8)
    return save(fig, str(out_dir / "fig_win_rates"))


def ecdfs(pairs, out_dir):
    fig, axes = _layout_grid(pairs, sharey=True)
    for col, (name, (targets, ctrl, co)) in enumerate(pairs.items()):
        ax = axes[0, col]
        for unit, color, label in ((co, CODESIGN_COLOR, "co-design"), (ctrl, CONTROL_COLOR, "control-only")):
            x, y = st.ecdf(unit["warp_final_error"])
            ax.step(x, y, where="post", color=color, label=label)
        ax.set_xlabel("final error (m)")
        ax.set_title(f"({name})")
        if col == 0:
            ax.set_ylabel("fraction of targets")
            ax.legend(fontsize=7)
    return save(fig, str(out_dir / "fig_ecdf"))


def convergence(pairs, out_dir):
    fig, axes = _layout_grid(pairs)
    for col, (name, (targets, ctrl, co)) in enumerate(pairs.items()):
        ax = axes[0, col]
        for unit, color, label in ((co, CODESIGN_COLOR, "co-design"), (ctrl, CONTROL_COLOR, "control-only")):
            h = unit["history_best"]
            ax.plot(np.arange(1, len(h) + 1), np.median(h, axis=1), color=color, label=label)
            ax.fill_between(np.arange(1, len(h) + 1), np.quantile(h, 0.25, axis=1), np.quantile(h, 0.75, axis=1),
                            color=color, alpha=0.2)
        ax.set_yscale("log")
        ax.set_xlabel("generation")
        ax.set_title(f"({name}) median best loss, IQR")
        if col == 0:
            ax.legend(fontsize=7)
    return save(fig, str(out_dir / "fig_convergence"))


def case_studies(units, case_layout, out_dir):
    ctrl, co = units.get(f"cases-{case_layout}__control"), units.get(f"cases-{case_layout}__codesign")
    if ctrl is None or co is None:
        return None
    targets = co["targets"]
    n = len(targets)
    cols = 3
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    scene = dcd.layout(case_layout)
    for i in range(rows * cols):
        ax = axes[i // cols, i % cols]
        if i >= n:
            ax.axis("off")
            continue
        draw_scene(ax, scene)
        for unit, color, label in ((co, CODESIGN_COLOR, "co-design"), (ctrl, CONTROL_COLOR, "control-only")):
            draw_path(ax, unit["ee"][i], color, f"{label}: {unit['warp_final_error'][i]:.3f} m")
            draw_arm(ax, unit["link_lengths"][i], unit["q_final"][i], color, alpha=0.7)
        draw_target(ax, targets[i])
        l1, l2 = co["link_lengths"][i]
        ax.set_title(f"({targets[i][0]:.2f}, {targets[i][1]:.2f}) m; co links {l1:.3f}/{l2:.3f}", fontsize=8)
        ax.legend(fontsize=6, loc="lower left")
    fig.suptitle(f"Case studies in layout {case_layout}: paths, final arm poses, final errors")
    return save(fig, str(out_dir / "fig_case_studies"))


def mujoco_gap(pairs, out_dir):
    if not pairs or "mujoco_final_error" not in next(iter(pairs.values()))[1]:
        return None
    fig, ax = plt.subplots(figsize=(4.2, 4))
    for name, (targets, ctrl, co) in pairs.items():
        for unit, marker in ((co, "o"), (ctrl, "^")):
            ax.scatter(unit["warp_final_error"], unit["mujoco_final_error"], s=12, marker=marker, alpha=0.6,
                       label=f"{name} {'co' if unit is co else 'ctrl'}")
    lim = ax.get_xlim()[1]
    ax.plot([0, lim], [0, lim], "k--", lw=0.6)
    ax.set_xlabel("Warp final error (m)")
    ax.set_ylabel("MuJoCo (contacts on) final error (m)")
    ax.legend(fontsize=5, ncol=2)
    return save(fig, str(out_dir / "fig_mujoco_verification"))


def ablations(units, layouts, ablation_names, out_dir):
    if not ablation_names:
        return None
    names = ["codesign"] + [f"codesign+{a}" for a in ablation_names] + ["control"]
    fig, ax = plt.subplots(figsize=(1.2 + 1.6 * len(layouts), 3.6))
    width = 0.8 / len(names)
    for j, v in enumerate(names):
        means = [float(np.mean(units[f"{n}__{v}"]["warp_final_error"])) if f"{n}__{v}" in units else np.nan
                 for n in layouts]
        ax.bar(np.arange(len(layouts)) + j * width, means, width, label=v)
    ax.set_xticks(np.arange(len(layouts)) + 0.4 - width / 2)
    ax.set_xticklabels([f"({n})" for n in layouts])
    ax.set_ylabel("mean final error (m)")
    ax.legend(fontsize=7)
    ax.set_title("Remedies against plain co-design, same grids")
    return save(fig, str(out_dir / "fig_ablations"))


def layouts(out_stem, spacing=0.05, margin=0.02):
    """The five obstacle layouts with their target grids and the baseline arm at its start pose."""
    m = dcd.Morphology()
    fig, axes = plt.subplots(1, len(dcd.LAYOUT_NAMES), figsize=(3.4 * len(dcd.LAYOUT_NAMES), 3.6), squeeze=False)
    for ax, name in zip(axes[0], dcd.LAYOUT_NAMES):
        scene = dcd.layout(name)
        grid = dcd.target_grid(scene, m, spacing=spacing, margin=margin)
        draw_scene(ax, scene, workspace=m.reach)
        ax.plot(grid[:, 0], grid[:, 1], ".", color="tab:red", ms=3)
        draw_arm(ax, m.link_lengths, dcd.DEFAULT_Q0, "k", alpha=0.8)
        ax.set_title(f"({name}) {len(grid)} targets\n" + textwrap.fill(scene.description, 42), fontsize=7)
    return save(fig, str(out_stem))
