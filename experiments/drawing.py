"""Matplotlib helpers shared by every figure: obstacles, the arm, paths, target grids."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.patches as mpatches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from diffcodesign.morphology import arm_points  # noqa: E402
from diffcodesign.scene import Box, Circle  # noqa: E402

CODESIGN_COLOR = "tab:blue"
CONTROL_COLOR = "tab:orange"


def draw_scene(ax, scene, color="0.6", limit=0.32, workspace=None):
    for ob in scene.obstacles:
        if isinstance(ob, Circle):
            ax.add_patch(mpatches.Circle(ob.center, ob.radius, color=color, zorder=1))
        elif isinstance(ob, Box):
            hx, hy = ob.half_extents
            c, s = np.cos(ob.angle), np.sin(ob.angle)
            corner = np.array(ob.center) - np.array([c * hx - s * hy, s * hx + c * hy])
            ax.add_patch(mpatches.Rectangle(corner, 2 * hx, 2 * hy, angle=np.degrees(ob.angle), color=color, zorder=1))
    if workspace is not None:
        ax.add_patch(mpatches.Circle((0, 0), workspace, fill=False, ls=":", color="0.5"))
    ax.plot(0, 0, "ks", ms=4)
    ax.set_xlim(-limit, limit)
    ax.set_ylim(-limit, limit)
    ax.set_aspect("equal")


def draw_arm(ax, link_lengths, q, color, alpha=1.0, label=None):
    elbow, ee = arm_points(*link_lengths, q)
    pts = np.array([[0, 0], elbow, ee])
    ax.plot(pts[:, 0], pts[:, 1], "-o", color=color, lw=3, ms=3, alpha=alpha, label=label, zorder=3)


def draw_path(ax, ee, color, label=None):
    ax.plot(ee[:, 0], ee[:, 1], color=color, lw=1.5, label=label, zorder=2)


def draw_target(ax, target):
    ax.plot(target[0], target[1], "o", color="red", ms=7, zorder=4)


FIGURE_FORMATS = ("png", "pdf")
_formats = list(FIGURE_FORMATS)  # what save writes; only_formats narrows it for one figure


def save(fig, path_stem):
    """Write the figure as PNG and PDF side by side (or the formats only_formats names); returns the PNG path."""
    fig.tight_layout()
    for ext in _formats:
        fig.savefig(f"{path_stem}.{ext}", **({"dpi": 110} if ext == "png" else {}))
    plt.close(fig)
    return f"{path_stem}.png"


def only_formats(formats, fn, *args):
    """fn(*args) with every figure it saves written in `formats` alone (a subset of FIGURE_FORMATS):
    two interpreters can then draw one slow figure's PNG and PDF side by side (report.build_report)."""
    if not formats or not set(formats) <= set(FIGURE_FORMATS):
        raise ValueError(f"formats={formats!r}; expected a non-empty subset of {FIGURE_FORMATS}")
    before = _formats[:]
    _formats[:] = [ext for ext in FIGURE_FORMATS if ext in formats]
    try:
        return fn(*args)
    finally:
        _formats[:] = before


def convergence_and_path(panels, scene, target, path_stem, title=None):
    """Paper Fig. 2: per panel (label, best-loss history, ee path, link lengths, final q, color):
    best loss per generation on top, end-effector path to the target among the obstacles below."""
    fig, axes = plt.subplots(2, len(panels), figsize=(4.2 * len(panels), 7.5), squeeze=False)
    for col, (label, best, ee, lengths, q_final, color) in enumerate(panels):
        ax = axes[0, col]
        ax.plot(np.arange(1, len(best) + 1), best, color=color)
        ax.set_yscale("log")
        ax.set_xlabel("generation / step")
        ax.set_ylabel("best loss")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        ax = axes[1, col]
        draw_scene(ax, scene)
        draw_path(ax, ee, color, "end-effector path")
        draw_arm(ax, lengths, q_final, color, alpha=0.8)
        draw_target(ax, target)
        ax.set_title(f"links {lengths[0]:.3f} m, {lengths[1]:.3f} m")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    if title:
        fig.suptitle(title)
    return save(fig, path_stem)
