"""`codesign reproduce`: the paper's whole study on every layout's target grid.

Work is split into units (layout x variant). Each unit optimises all targets of its grid
in lockstep (one batched launch per generation), then replays every final solution in
MuJoCo C with contacts, and writes its results atomically to ``units/<key>.npz``. A rerun
with the same configuration skips finished units, so an interrupted run loses no finished
target; figures, tables and the report are rebuilt from the saved units.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import warp as wp

import diffcodesign as dcd
import solvers
from diffcodesign.mujoco_replay import replay_policies

from diffcodesign.policy import PROTOCOLS
from diffcodesign.settings import LossConfig, SimConfig

from . import workers
from .arguments import comma_list, embed, flat_fields, from_flat, layout_list, option
from .records import atomic_save_npz, atomic_write_text, environment, to_jsonable
from .scene_files import load_scene, load_targets
from .tuned_settings import load_tuned

CASE_TARGETS = ((0.10, 0.05), (-0.15, 0.10), (0.05, 0.05), (0.00, 0.20), (0.10, -0.05), (-0.10, -0.15),
                (-0.25, -0.05), (-0.05, 0.25), (0.00, 0.25))
ABLATIONS = ("trust-region", "multi-target", "reg-length", "reg-inertia")
# interpreters kept beside a GPU run, for the replays and then the report's figures (one a
# figure: a report has up to 12), a core left to the process that drives the GPU
BACKGROUND_WORKERS = max(1, min(12, (os.cpu_count() or 1) - 1))
WORKER_MODULES = ("experiments.figures", "diffcodesign.mjcf", __name__)
METRIC_KEYS = ("trajectory_error", "final_error", "success", "collision", "weighted_collision", "penetration",
               "contact_steps", "loss")


@dataclasses.dataclass
class ReproduceArgs:
    quick: bool = option(False, "coarse grids, few generations: minutes on a CPU")
    solver: str = option("ga", "solver", choices=lambda: sorted(solvers.SOLVERS))
    protocol: str = option("equal-width", "equal-width (the paper's primary protocol) | equal-params",
                           choices=PROTOCOLS)
    layouts: tuple = option(tuple("abcde"), "layouts: letters (abcde) or comma-separated names", parse=layout_list)
    spacing: float | None = option(None, "grid spacing (m); default 0.05 (full) / 0.10 (quick)")
    margin: float = option(0.02, "m, obstacles inflated by this (plus the link radius) when building grids")
    generations: int | None = option(None, "default 100 (full) / 30 (quick)")
    popsize: int | None = option(None, "population of the evolutionary solvers; default 64 (full) / 32 (quick). "
                                 "Every solver's budget per target is generations x popsize rollout-equivalents")
    starts: int | None = option(None, "population (starts) of the gradient solvers (adam, hybrid); default popsize / 8")
    tuned: str | None = option(None, "tuned-settings file of the solver (codesign tune): its options, population "
                                     "included, in place of the defaults")
    solver_settings: dict = option({}, cli=False)  # the options read from --tuned
    gradient_cost: float | None = option(None, "rollout-equivalents charged per gradient row (default: the declared "
                                               "cost of the device, diffcodesign/gradient_costs.py)")
    sim: SimConfig = embed(SimConfig, "horizon", "dt", "contact")
    loss: LossConfig = embed(LossConfig, "lambda_coll", "success_threshold", "terminal_weight")
    seed: int = option(0, "random seed")
    case_layout: str = option("b", "layout of the case studies at the paper's coordinates ('' to skip)")
    ablations: tuple = option((), f"comma-separated from {','.join(ABLATIONS)}", parse=comma_list)
    trust_region: float = option(0.005, "m per generation, for the trust-region ablation")
    reg_length: float = option(0.05, "per metre of total link length, for reg-length")
    reg_inertia: float = option(0.02, "per unit relative growth of shoulder inertia, for reg-inertia")
    neighbours: int = option(4, "extra nearby grid targets per design, for multi-target")
    verify_mujoco: bool = option(True, "skip the MuJoCo replay of every solution", flag="--no-mujoco")
    scene: str | None = option(None, "scene JSON file (format: docs/scenes.md): the study on this scene "
                                     "(replaces --layouts; the case studies use it too)")
    targets: str | None = option(None, "targets file (CSV x,y or JSON pairs) in place of every layout's grid")
    out: str | None = option(None, "output folder")
    progress: bool = option(True, "hide the progress bar")

    def resolved(self) -> "ReproduceArgs":
        r = dataclasses.replace(self)
        r.layouts = tuple(r.layouts)
        if r.scene:
            name = load_scene(r.scene)
            r.layouts, r.case_layout = (name,), (name if r.case_layout else "")
        r.spacing = r.spacing or (0.10 if r.quick else 0.05)
        r.generations = r.generations or (30 if r.quick else 100)
        r.popsize = r.popsize or (32 if r.quick else 64)
        r.starts = r.starts or max(2, r.popsize // 8)
        r.ablations = tuple(r.ablations)
        unknown = set(r.ablations) - set(ABLATIONS)
        if unknown:
            raise ValueError(f"ablations {sorted(unknown)} are unknown; allowed: {list(ABLATIONS)}")
        bad = set(r.layouts) - set(dcd.layout_names())
        if bad or not r.layouts:
            raise ValueError(f"layouts={','.join(r.layouts)!r}: {sorted(bad) or 'none given'} unknown; allowed: "
                             f"{list(dcd.layout_names())}")
        if r.case_layout and r.case_layout not in dcd.layout_names():
            raise ValueError(f"case_layout={r.case_layout!r} is unknown; allowed: {list(dcd.layout_names())}")
        load_targets(r.targets)  # a malformed file fails here, before anything is written
        cls = solvers.get_solver(r.solver)  # ValueError naming an unknown one
        if r.tuned:
            r.solver_settings = load_tuned(r.tuned, r.solver)
        for variant in variants(r):  # a solver's options are checked before any work starts
            cls.check_options(solver_options(r, variant))
        r.out = r.out or f"runs/reproduce{'_quick' if r.quick else ''}__{r.solver}__{r.seed}"
        return r


def solver_options(args: ReproduceArgs, variant: str) -> dict:
    """The options the solver gets in a unit of this variant: its size (solvers.Solver.study_options),
    the tuned settings in their place where given, and the trust region of that ablation."""
    options = {**solvers.get_solver(args.solver).study_options(args.popsize, args.starts), **args.solver_settings}
    if variant.endswith("trust-region"):
        options["trust_region"] = args.trust_region
    return options


def variants(args: ReproduceArgs) -> list[str]:
    return ["control", "codesign"] + [f"codesign+{a}" for a in args.ablations]


@dataclasses.dataclass(frozen=True)
class Unit:
    key: str
    layout: str
    variant: str
    targets: np.ndarray  # (P, 2)
    kind: str  # "grid" | "cases"


def plan_units(args: ReproduceArgs) -> list[Unit]:
    units = []
    given = load_targets(args.targets)
    for name in args.layouts:
        scene = dcd.layout(name)
        grid = given if given is not None else dcd.target_grid(scene, spacing=args.spacing, margin=args.margin)
        for v in variants(args):
            units.append(Unit(f"{name}__{v}", name, v, grid, "grid"))
    if args.case_layout:
        scene = dcd.layout(args.case_layout)
        cases = np.array([t for t in CASE_TARGETS if scene.signed_distance(np.array(t)) >= dcd.Morphology().link_radius])
        for v in ("control", "codesign"):
            units.append(Unit(f"cases-{args.case_layout}__{v}", args.case_layout, v, cases, "cases"))
    return units


def _unit_seed(seed: int, key: str) -> int:
    return seed * 100003 + zlib.crc32(key.encode()) % 100003


def _neighbour_targets(targets: np.ndarray, k: int) -> np.ndarray:
    """(P, 1 + k, 2): each target followed by its k nearest other targets of the grid."""
    d = np.linalg.norm(targets[:, None] - targets[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    k = min(k, len(targets) - 1)
    nearest = np.argsort(d, axis=1, kind="stable")[:, :k]
    return np.concatenate([targets[:, None], targets[nearest]], axis=1)


def _problem(args: ReproduceArgs, unit: Unit, targets) -> dcd.ProblemBatch:
    condition = "control" if unit.variant == "control" else "codesign"
    return dcd.ProblemBatch(
        dcd.layout(unit.layout), targets, condition, protocol=args.protocol, sim=args.sim,
        loss=dataclasses.replace(args.loss, reg_length=args.reg_length if unit.variant.endswith("reg-length") else 0.0,
                                 reg_inertia=args.reg_inertia if unit.variant.endswith("reg-inertia") else 0.0))


def run_unit(args: ReproduceArgs, unit: Unit) -> dict:
    """Optimise every target of the unit in lockstep; verify each final design in MuJoCo."""
    data, replay = optimise_unit(args, unit)
    return data if replay is None else with_replay(data, replay_unit(replay))


@dataclasses.dataclass(frozen=True)
class ReplayJob:
    """A unit's final designs, for their MuJoCo replay (a fresh interpreter may run it)."""

    morphs: list  # one Morphology a design
    scene: object  # the Scene
    policy: object  # the PolicySpec
    params: np.ndarray  # (n, n_params) policy weights
    targets: np.ndarray  # (n, 2) m
    dt: float
    horizon_steps: int
    success_threshold: float
    contact_model: object = None  # the Warp arm's ContactModel when it ran with contacts, else MuJoCo's defaults


def optimise_unit(args: ReproduceArgs, unit: Unit) -> tuple[dict, ReplayJob | None]:
    """The unit's results without the MuJoCo replay, and the replay to run (None without
    --verify-mujoco)."""
    start = time.perf_counter()
    multi = unit.variant.endswith("multi-target")
    train = _problem(args, unit, _neighbour_targets(unit.targets, args.neighbours) if multi else unit.targets)
    options = solver_options(args, unit.variant)
    # equal compute: every solver gets the GA's generations x popsize rollouts (of every training
    # target of a problem), gradient rows charged gradient_cost
    budget = solvers.Budget(rollouts=args.generations * args.popsize * train.targets_per_problem)
    result = solvers.minimize(train, args.solver, budget=budget,
                              seed=_unit_seed(args.seed, unit.key), gradient_cost=args.gradient_cost, **options)
    optimisation_seconds = result.history[-1]["seconds"]
    objective_seconds = result.history[-1]["objective_seconds"]
    evaluation = _problem(args, unit, unit.targets) if multi else train
    best_x = result.best_x
    traj = evaluation.trajectories(best_x[:, None])  # with the metrics: one rollout for both
    metrics = {k: traj[k][:, 0] for k in METRIC_KEYS}
    cols = result.history_columns()
    n_morph = evaluation.n_morph
    lengths = best_x[:, :2] if n_morph else np.tile(evaluation.morphology.link_lengths, (len(best_x), 1))
    out = {
        "targets": unit.targets, "best_x": best_x, "best_loss": result.best_loss, "link_lengths": lengths,
        "history_best": cols["best_loss"], "history_mean": cols["mean_loss"], "history_rollouts": cols["rollouts"],
        "history_steps": cols["steps"], "history_seconds": cols["seconds"],
        "gradient_cost": np.array(result.gradient_cost),
        "history_morphology": cols["best_morphology"], "ee": traj["ee"][:, 0, 0], "q_final": traj["q"][:, 0, 0, -1],
        **{f"warp_{k}": metrics[k] for k in METRIC_KEYS},
    }
    replay = replay_job(args, evaluation, best_x, unit.targets) if args.verify_mujoco else None
    out["seconds"] = np.array(time.perf_counter() - start)  # with the replay's, once it is added
    out["optimisation_seconds"] = np.array(optimisation_seconds)  # of which in the objective:
    out["objective_seconds"] = np.array(objective_seconds)
    return out, replay


def replay_job(args: ReproduceArgs, evaluation: dcd.ProblemBatch, best_x: np.ndarray, targets: np.ndarray) -> ReplayJob:
    """The MuJoCo replay of a unit's final designs (best_x, one row a target (P, 2) of `evaluation`)."""
    n_morph = evaluation.n_morph
    morphs = [evaluation.morphology.from_vector(x[:n_morph]) if n_morph else evaluation.morphology for x in best_x]
    return ReplayJob(morphs, evaluation.scene, evaluation.policy, best_x[:, n_morph:], targets,
                     evaluation.dt, evaluation.horizon_steps, args.loss.success_threshold,
                     evaluation.contact_model if args.sim.contact == "mujoco" else None)


def replay_job_of_unit(config: dict, unit_file: Path, weights_dtype=np.float64) -> ReplayJob:
    """The replay a finished unit ran, rebuilt from its run's recorded configuration and its file;
    weights_dtype=np.float32: with the policy weights rounded as the Warp arm holds them."""
    layout, variant = Path(unit_file).stem.split("__")
    args = args_of_config(config)
    with np.load(unit_file) as z:
        targets, best_x = z["targets"], z["best_x"]
    unit = Unit(Path(unit_file).stem, layout, variant, targets, "grid")
    job = replay_job(args, _problem(args, unit, targets), best_x, targets)
    return dataclasses.replace(job, params=job.params.astype(weights_dtype).astype(np.float64))


def replay_unit(job: ReplayJob) -> dict:
    """The unit's designs replayed in MuJoCo C with contacts: its mujoco_* entries, and the seconds it took."""
    start = time.perf_counter()
    reps = replay_policies(job.morphs, job.scene, job.policy, job.params, job.targets, job.dt, job.horizon_steps,
                           success_threshold=job.success_threshold, contact_model=job.contact_model)
    out = {f"mujoco_{key}": np.asarray(reps[key], dtype=float)
           for key in ("final_error", "trajectory_error", "success", "contact_steps", "max_penetration")}
    out["mujoco_ee"] = reps["ee"]
    return {"replay": out, "seconds": time.perf_counter() - start}


def with_replay(data: dict, replay: dict) -> dict:
    """The unit's results with its replay's; its seconds count both."""
    return {**data, **replay["replay"], "seconds": np.array(float(data["seconds"]) + replay["seconds"])}


def _config_record(args: ReproduceArgs) -> dict:
    cfg = flat_fields(args)
    cfg.pop("out")
    cfg.pop("progress")  # display only: a rerun with or without the bar is the same run
    cfg["ablations"] = list(args.ablations)
    cfg["layouts"] = "".join(args.layouts) if all(len(n) == 1 for n in args.layouts) else list(args.layouts)
    if args.scene:  # the scene's content, not its path, identifies the run
        cfg["scene"] = dcd.layout(args.layouts[0]).to_dict()
    if args.targets:
        cfg["targets"] = load_targets(args.targets).tolist()
    if cfg["contact"] == "none":  # recorded only when set, so that runs made before the option resume
        cfg.pop("contact")
    if cfg["terminal_weight"] == 0.0:  # likewise
        cfg.pop("terminal_weight")
    cfg.pop("tuned")  # the settings read from it, not its path, identify the run
    if not cfg["solver_settings"]:
        cfg.pop("solver_settings")
    return cfg


def args_of_config(config: dict) -> ReproduceArgs:
    """The arguments of a run from its recorded configuration (_config_record's inverse). A run on a
    scene file registers its scene again; a run on a targets file keeps them in its unit files."""
    config = dict(config)
    config.setdefault("contact", "none")  # recorded only when not "none"
    layouts, scene = config.pop("layouts"), config.pop("scene", None)
    config.pop("targets", None)
    if scene is not None:
        dcd.register_layout(layouts[0], dcd.Scene.from_dict(scene, name=layouts[0], source="the run's scene"))
    return from_flat(ReproduceArgs, {**config, "layouts": tuple(layouts)})


def finished_unit_files(out: Path) -> list[Path]:
    """Unit files written completely (temporary files of an interrupted write start with '.')."""
    return sorted(f for f in (Path(out) / "units").glob("*.npz") if not f.name.startswith("."))


def _remove_stale_temporaries(out: Path) -> None:
    for f in (Path(out) / "units").glob(".*.tmp*"):
        f.unlink(missing_ok=True)


def load_units(out: Path) -> dict[str, dict]:
    units = {}
    for f in finished_unit_files(out):
        with np.load(f) as z:
            units[f.stem] = {k: z[k] for k in z.files}
    return units


def check_run_folder(args: ReproduceArgs) -> None:
    """ValueError when args.out holds a run of another configuration (nothing is written)."""
    cfg_path = Path(args.out) / "config.json"
    if cfg_path.exists():
        saved = json.loads(cfg_path.read_text())
        if saved.get("config") != to_jsonable(_config_record(args)):
            raise ValueError(f"{args.out} holds a run with another configuration; choose another --out or remove it")


def prepare_run_folder(args: ReproduceArgs) -> Path:
    """The run folder of resolved args, its configuration recorded (or checked against the one
    there); stale temporaries of an interrupted write removed."""
    check_run_folder(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = out / "config.json"
    if not cfg_path.exists():
        atomic_write_text(cfg_path, json.dumps(to_jsonable({"config": _config_record(args), "environment": environment()}),
                                               indent=1))
    _remove_stale_temporaries(out)
    return out


def _replays_in_background(args: ReproduceArgs) -> bool:
    return args.verify_mujoco and wp.get_device().is_cuda


def run_reproduce(args: ReproduceArgs, log=print, make_report: bool = True) -> Path:
    args = args.resolved()
    out = prepare_run_folder(args)
    units = plan_units(args)
    from tqdm import tqdm

    bar = tqdm(total=sum(len(u.targets) for u in units), unit="target", file=sys.stderr, dynamic_ncols=True,
               disable=not args.progress, leave=False)
    # on a GPU the CPU is idle while a unit optimises: each unit's MuJoCo replay then runs in a
    # worker interpreter beside the next units (the same numbers as inline, tests/test_reproduce.py)
    background = _replays_in_background(args)
    # started now, the interpreters import matplotlib and the toolkit while the first unit optimises
    pool = workers.WorkerPool(BACKGROUND_WORKERS, preload=WORKER_MODULES) if background else None
    replays = {}

    def finish(unit_index, data):
        unit = units[unit_index]
        atomic_save_npz(out / "units" / f"{unit.key}.npz", **data)
        bar.update(len(unit.targets))
        log(f"[{unit_index + 1}/{len(units)}] {unit.key}: {len(unit.targets)} targets in {float(data['seconds']):.1f} s "
            f"(optimisation {float(data['optimisation_seconds']):.1f} s, of it objective "
            f"{float(data['objective_seconds']):.1f} s), mean final error {np.mean(data['warp_final_error']):.4f} m")

    def collect(wait_all=False):
        for future in list(replays):
            if wait_all or future.done():
                unit_index, data = replays.pop(future)
                finish(unit_index, with_replay(data, future.result()[0]))

    try:
        for i, unit in enumerate(units):
            path = out / "units" / f"{unit.key}.npz"
            bar.set_postfix_str(unit.key, refresh=True)
            if path.exists():
                log(f"[{i + 1}/{len(units)}] {unit.key}: done earlier, skipped")
                bar.update(len(unit.targets))
                continue
            if background:
                data, replay = optimise_unit(args, unit)
                replays[pool.submit([(replay_unit, (replay,))])] = (i, data)
                collect()
            else:
                finish(i, run_unit(args, unit))
        collect(wait_all=True)
        bar.close()
        if make_report:
            from .report import build_report

            build_report(out, args, load_units(out), pool=pool)
    finally:
        if pool is not None:
            pool.close(cancel=True)
    return out
