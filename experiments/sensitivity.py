"""`codesign sensitivity`: how far each design's MuJoCo final error moves under a perturbation the
size of the Warp arm's rounding.

    codesign sensitivity --runs runs/sweep/runs --data docs/data/sensitivity.csv.gz --out runs/sensitivity

Every unit's final designs are replayed in MuJoCo C, the study's judge, four more times: from the
start pose the run used, which must give the recorded numbers (a replay is deterministic); from it
moved by +epsilon and -epsilon rad on both joints; and with the policy weights and, after every
step, the state rounded to float32, as the Warp arm holds them. The Warp arm computes in float32
and MuJoCo in float64, so the two agree only as far as the closed loop damps rounding. Where such
a perturbation moves MuJoCo's own final error by millimetres, no simulator reproduces that
design's final error at float precision, and a Warp-against-MuJoCo gap there says so rather than
that the two models differ.

The per-target table (``--data``, gzip CSV) has the study's key columns, both simulators' final
errors and the perturbed ones; ``<out>/sensitivity.md`` counts, per solver and condition, the
targets whose Warp-against-MuJoCo gap exceeds ``--threshold`` and how many of them a perturbation
moves by more than the threshold too. Without ``--runs`` it summarises ``--data`` as it stands.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from diffcodesign.morphology import DEFAULT_Q0
from diffcodesign.mujoco_replay import replay_policies

from .arguments import option
from .records import atomic_write_text, environment, read_csv_gz, to_jsonable, write_csv_gz
from .reproduce import replay_job_of_unit
from .study import run_folders
from .workers import run_jobs

COLUMNS = ("solver", "protocol", "seed", "layout", "condition", "target_x", "target_y", "gradient_cost", "epsilon",
           "warp_final_error", "mujoco_final_error", "replayed_final_error", "plus_final_error", "minus_final_error",
           "float32_final_error", "l1", "l2", "at_length_bound")


@dataclasses.dataclass
class SensitivityArgs:
    data: str = option("runs/sensitivity.csv.gz", "the per-target table (gzip CSV): written from --runs, else read")
    runs: str | None = option(None, "folders of reproduce run folders (a sweep's <out>/runs) or run folders, "
                                    "comma-separated: replayed into --data")
    epsilon: float = option(1e-6, "rad added to and taken from both joints of the start pose (with --runs; a "
                                  "table records its own)")
    threshold: float = option(1e-3, "m: a gap or a move larger than this is counted")
    workers: int | None = option(None, "interpreters replaying units side by side (default: one a core)")
    out: str = option("runs/sensitivity", "folder for sensitivity.md and sensitivity.json")

    def checked(self) -> "SensitivityArgs":
        if not (math.isfinite(self.epsilon) and 0 < self.epsilon <= 0.1):
            raise ValueError(f"epsilon={self.epsilon!r} must be in (0, 0.1] rad")
        if not (math.isfinite(self.threshold) and self.threshold > 0):
            raise ValueError(f"threshold={self.threshold!r} must be a finite distance > 0 m")
        if self.workers is not None and self.workers < 1:
            raise ValueError(f"workers={self.workers!r} must be >= 1")
        return self


def replayed_final_errors(job, q0s, state_dtype=None) -> np.ndarray:
    """(len(q0s), n): the final error of each of the job's designs replayed in MuJoCo from each start
    pose (state_dtype: the state rounded to it after every step)."""
    return np.stack([replay_policies(job.morphs, job.scene, job.policy, job.params, job.targets, job.dt,
                                     job.horizon_steps, q0=tuple(q0), success_threshold=job.success_threshold,
                                     contact_model=job.contact_model, state_dtype=state_dtype)["final_error"]
                     for q0 in q0s])


def unit_replays(config: dict, unit_file: Path, epsilon: float) -> np.ndarray:
    """(5, n): the final errors replayed from the start pose, from it +epsilon and -epsilon, and in
    float32 (the policy weights and, after every step, the state rounded as the Warp arm holds
    them); and 1 where a design has a link length at its bound (within 1e-6 m), else 0."""
    q0 = np.asarray(DEFAULT_Q0, float)
    job = replay_job_of_unit(config, unit_file)
    exact = replayed_final_errors(job, [q0, q0 + epsilon, q0 - epsilon])
    rounded = replayed_final_errors(replay_job_of_unit(config, unit_file, np.float32),
                                    [q0.astype(np.float32)], state_dtype=np.float32)
    at_bound = [float(np.any(np.abs(np.asarray(m.link_lengths)[:, None] - np.asarray(m.length_bounds)) < 1e-6))
                for m in job.morphs]
    return np.concatenate([exact, rounded, [at_bound]])


def _units(roots):
    """(run config, unit file) for every grid unit with a MuJoCo replay under the run folders."""
    for folder in [f for root in roots for f in run_folders(Path(root))]:
        cfg = json.loads((folder / "config.json").read_text())["config"]
        for path in sorted((folder / "units").glob("*.npz")):
            if path.name.startswith(".") or path.stem.startswith("cases"):
                continue
            with np.load(path) as z:
                if "mujoco_final_error" in z.files:
                    yield cfg, path


def sensitivity_rows(roots, epsilon: float, workers: int | None = None) -> list[list]:
    """One row (COLUMNS) per target of every replayed unit under `roots`."""
    units = list(_units(roots))
    if not units:
        raise ValueError(f"no reproduce units with a MuJoCo replay under {','.join(map(str, roots))}")
    jobs = [(unit_replays, (cfg, path, epsilon)) for cfg, path in units]
    rows = []
    for (cfg, path), finals in zip(units, run_jobs(jobs, workers)):
        layout, condition = path.stem.split("__")
        with np.load(path) as z:
            for i, target in enumerate(z["targets"]):
                rows.append([cfg["solver"], cfg["protocol"], cfg["seed"], layout, condition, *target,
                             float(z["gradient_cost"]), epsilon, z["warp_final_error"][i], z["mujoco_final_error"][i],
                             *finals[:4, i], *z["link_lengths"][i], int(finals[4, i])])
    return rows


def read_table(data: Path) -> dict[str, np.ndarray]:
    cols = read_csv_gz([data], COLUMNS)
    return {k: v.astype(float) if k in COLUMNS[5:] else v for k, v in cols.items()}


def summary(cols: dict[str, np.ndarray], threshold: float) -> list[dict]:
    """Per solver and condition (and all together): targets, the Warp-against-MuJoCo gaps over the
    threshold, the targets either probe (+-epsilon, float32) moves by more than it, and both."""
    mujoco = cols["mujoco_final_error"]
    gap = np.abs(cols["warp_final_error"] - mujoco)
    by_epsilon = np.maximum(np.abs(cols["plus_final_error"] - mujoco), np.abs(cols["minus_final_error"] - mujoco))
    by_float32 = np.abs(cols["float32_final_error"] - mujoco)
    again = np.abs(cols["replayed_final_error"] - mujoco)
    groups = [(s, c) for s in dict.fromkeys(cols["solver"]) for c in dict.fromkeys(cols["condition"])]
    out = []
    for solver, condition in groups + [("all", "all")]:
        keep = (np.ones(len(gap), bool) if solver == "all"
                else (cols["solver"] == solver) & (cols["condition"] == condition))
        if not keep.any():
            continue
        big_gap = gap[keep] > threshold
        moved = (by_epsilon[keep] > threshold) | (by_float32[keep] > threshold)
        unmoved_gaps = gap[keep][big_gap & ~moved]
        out.append({"solver": solver, "condition": condition, "targets": int(keep.sum()),
                    "at_length_bound": int((cols["at_length_bound"][keep] > 0).sum()), "gap_over": int(big_gap.sum()),
                    "moved_by_epsilon": int((by_epsilon[keep] > threshold).sum()),
                    "moved_by_float32": int((by_float32[keep] > threshold).sum()),
                    "gap_and_moved": int((big_gap & moved).sum()),
                    "gap_at_length_bound": int((big_gap & (cols["at_length_bound"][keep] > 0)).sum()),
                    "largest_gap": float(gap[keep].max()),
                    "largest_unmoved_gap": float(unmoved_gaps.max()) if unmoved_gaps.size else 0.0,
                    "largest_move": float(max(by_epsilon[keep].max(), by_float32[keep].max())),
                    "largest_replay_difference": float(again[keep].max())})
    return out


def markdown(data, threshold: float) -> tuple[str, dict]:
    """The summary of a per-target table as markdown, and as a record."""
    cols = read_table(Path(data))
    epsilons = np.unique(cols["epsilon"])
    if len(epsilons) != 1:
        raise ValueError(f"{data} mixes the perturbations {epsilons.tolist()}: a table has one epsilon")
    epsilon, entries, mm = float(epsilons[0]), summary(cols, threshold), threshold * 1e3
    lines = [f"`codesign sensitivity --data {data} --threshold {threshold:g}`. Gap: |Warp − MuJoCo| in the final "
             f"error. Moved: MuJoCo's own final error shifted by more than {mm:g} mm when replayed from the start pose "
             f"± {epsilon:g} rad on both joints (ε), or with the policy weights and, after every step, the state "
             "rounded to float32 (float32). Replayed: the largest difference of a replay from the start pose to the "
             "recorded one.",
             "",
             f"| solver | condition | targets | a link at its bound | gap > {mm:g} mm | moved by ε | moved by float32 "
             "| gap, moved | gap, a link at its bound | largest gap (mm) | largest gap, not moved (mm) "
             "| largest move (mm) | replayed (m) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    lines += [f"| {e['solver']} | {e['condition']} | {e['targets']} | {e['at_length_bound']} | {e['gap_over']} "
              f"| {e['moved_by_epsilon']} | {e['moved_by_float32']} | {e['gap_and_moved']} "
              f"| {e['gap_at_length_bound']} | {e['largest_gap'] * 1e3:.2f} | {e['largest_unmoved_gap'] * 1e3:.2f} "
              f"| {e['largest_move'] * 1e3:.2f} | {e['largest_replay_difference']:.1e} |" for e in entries]
    return "\n".join(lines) + "\n", {"data": str(data), "epsilon": epsilon, "threshold": threshold, "summary": entries}


def run_sensitivity(args: SensitivityArgs, log=print) -> Path:
    """With --runs: replay and write --data first; then the summary of --data."""
    args.checked()
    data = Path(args.data)
    if args.runs:
        roots = [Path(p) for p in args.runs.split(",")]
        rows = sensitivity_rows(roots, args.epsilon, args.workers)
        write_csv_gz(data, COLUMNS, rows)
        # its provenance beside it, as a study table's: the run folders replayed and where they were replayed
        atomic_write_text(data.with_suffix("").with_suffix(".json"), json.dumps(to_jsonable({
            "runs": [f.as_posix() for root in roots for f in run_folders(root)], "epsilon": args.epsilon,
            "environment": environment()}), indent=1))
        log(f"{len(rows)} per-target rows -> {data}")
    elif not data.exists():
        raise ValueError(f"data={args.data!r} does not exist (give --runs to make it)")
    text, record = markdown(args.data, args.threshold)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sensitivity.md", text)
    atomic_write_text(out / "sensitivity.json", json.dumps(to_jsonable(record), indent=1))
    return out
