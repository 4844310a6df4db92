"""`codesign tune`: every solver's settings tuned the same way, on targets the study never
evaluates, with Optuna; one tuned-settings file per solver (experiments/tuned_settings.py).

    codesign tune --solvers ga,cmaes,adam,hybrid --quick --trials 64 --targets-per-layout 8 --out docs/data/tuned_quick

Equal tuning: each solver gets the same number of trials; each trial optimises every tuning
target of every layout in both conditions under the study's budget (generations x popsize
rollout-equivalents a target, gradient rows charged the declared cost, whatever population the
trial chose), and scores the mean best loss, the quantity every solver minimises. Trial 0 runs
the solver's defaults, so the chosen settings are never worse than the defaults on the tuning
targets. The tuning targets lie on the grid offset by half of the full grid's spacing: no
target of the quick (0.10 m) or full (0.05 m) grids is among them.

Deterministic: trial n is drawn by a TPE sampler seeded with (seed, n) from the finished trials
alone, so an interrupted tuning resumes from its file (finished trials kept) and ends with the
file an uninterrupted one writes.
"""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import time
import zlib
from pathlib import Path

import numpy as np

import diffcodesign as dcd
import solvers
from diffcodesign.policy import PROTOCOLS
from diffcodesign.settings import LossConfig, SimConfig

from .arguments import comma_list, embed, flat_fields, layout_list, option
from .records import atomic_write_text, environment, to_jsonable
from .reproduce import ReproduceArgs, solver_options
from .tuned_settings import FORMAT, read_tuned

TUNING_SPACING = 0.05  # the full grid's: the tuning grid sits at its cell centres
TUNING_OFFSET = TUNING_SPACING / 2
EVALUATION_SPACINGS = (0.10, 0.05)  # the quick and full grids, whose targets tuning must avoid
CONDITIONS = ("control", "codesign")
STARTUP_TRIALS = 8  # TPE samples at random until this many trials have finished


def search_space(solver: str, population: int) -> dict:
    """The Optuna distributions of a solver's options; `population` is the size the study gives
    it (popsize, or starts for Adam), searched at half, equal and double."""
    from optuna.distributions import CategoricalDistribution as Choice
    from optuna.distributions import FloatDistribution as Real
    from optuna.distributions import IntDistribution as Whole

    sizes = Choice(sorted({max(2, population // 2), population, 2 * population}))
    init = Real(0.3, 10.0, log=True)  # wide: tuned scales run well above the default of 1
    spaces = {
        "ga": {"popsize": sizes, "elite": Whole(1, 4), "tournament": Whole(2, 5), "crossover_rate": Real(0.5, 1.0),
               "mutation_rate": Real(0.02, 0.5, log=True), "sigma_weights": Real(0.1, 2.0, log=True),
               "sigma_morphology": Real(0.1, 2.0, log=True), "init_sigma": init},
        "cmaes": {"popsize": sizes, "sigma0": Real(0.1, 3.0, log=True)},
        "adam": {"starts": sizes, "lr": Real(0.005, 0.5, log=True), "max_grad_norm": Real(1.0, 1000.0, log=True),
                 "init_sigma": init},
        "hybrid": {"popsize": sizes, "lr": Real(0.005, 0.5, log=True), "select_every": Whole(2, 40),
                   "survivors": Real(0.25, 0.75), "sigma_morphology": Real(0.1, 2.0, log=True), "init_sigma": init},
    }
    if solver not in spaces:
        raise ValueError(f"solver={solver!r} has no search space; tunable: {sorted(spaces)}")
    return spaces[solver]


def default_options(solver: str, space: dict, study_options: dict) -> dict:
    """The options a study run gives the solver without a tuned file, for the searched names."""
    signature = inspect.signature(solvers.get_solver(solver).__init__).parameters
    return {name: study_options.get(name, signature[name].default) for name in space}


def tuning_targets(layout: str, per_layout: int, seed: int) -> np.ndarray:
    """`per_layout` targets of a layout drawn (seeded) from the offset grid; ValueError if any lies
    within 1 cm of a target of the evaluation grids."""
    scene = dcd.layout(layout)
    pool = dcd.target_grid(scene, spacing=TUNING_SPACING, offset=TUNING_OFFSET)
    if per_layout > len(pool):
        raise ValueError(f"targets_per_layout={per_layout}: layout {layout!r} has {len(pool)} tuning targets")
    rng = np.random.default_rng([seed, zlib.crc32(layout.encode())])
    chosen = pool[np.sort(rng.choice(len(pool), per_layout, replace=False))]
    for spacing in EVALUATION_SPACINGS:
        grid = dcd.target_grid(scene, spacing=spacing)
        if len(grid) and np.linalg.norm(chosen[:, None] - grid[None], axis=-1).min() < 0.01:
            raise ValueError(f"layout {layout!r}: a tuning target lies on its {spacing} m evaluation grid")
    return chosen


@dataclasses.dataclass
class TuneArgs:
    solvers: tuple = option(("ga", "cmaes", "adam", "hybrid"), "comma-separated solvers, each tuned alike",
                            parse=comma_list)
    trials: int = option(24, "trials a solver (trial 0: its defaults)")
    quick: bool = option(False, "the quick study's budget (as reproduce --quick)")
    generations: int | None = option(None, "as reproduce: default 100 (full) / 30 (quick)")
    popsize: int | None = option(None, "as reproduce: default 64 (full) / 32 (quick)")
    protocol: str = option("equal-width", "equal-width | equal-params", choices=PROTOCOLS)
    layouts: tuple = option(tuple("abcde"), "layouts: letters (abcde) or comma-separated names", parse=layout_list)
    targets_per_layout: int = option(6, "tuning targets a layout, drawn from the offset grid")
    sim: SimConfig = embed(SimConfig, "horizon", "contact")
    loss: LossConfig = embed(LossConfig, "terminal_weight")
    gradient_cost: float | None = option(None, "rollout-equivalents charged per gradient row (default: the declared "
                                               "cost of the device)")
    seed: int = option(0, "seed of the sampler, the tuning targets and the solvers' runs")
    out: str = option("runs/tune", "folder for <solver>.json, one tuned-settings file a solver")


def _check(args: TuneArgs) -> None:
    if not (isinstance(args.trials, int) and 1 <= args.trials <= 10_000):
        raise ValueError(f"trials={args.trials!r} must be an integer in [1, 10000]")
    if not (isinstance(args.targets_per_layout, int) and 1 <= args.targets_per_layout <= 1000):
        raise ValueError(f"targets_per_layout={args.targets_per_layout!r} must be an integer in [1, 1000]")
    if not args.solvers:
        raise ValueError("solvers='': name one or more solvers")


def _tuning_record(args: TuneArgs, solver: str, run: ReproduceArgs, space: dict, targets: dict, cost) -> dict:
    """What decides a tuning's results: a file resumes only under the same record (trials aside)."""
    import optuna

    return to_jsonable({
        "library": f"optuna {optuna.__version__}",
        "sampler": "TPESampler seeded with (seed, trial) over the finished trials; trial 0 the defaults",
        "seed": args.seed, "layouts": list(run.layouts), "conditions": list(CONDITIONS),
        "targets": {k: v.tolist() for k, v in targets.items()},
        "targets_rule": f"the {TUNING_SPACING} m grid offset by {TUNING_OFFSET} m (target_grid's feasibility), "
                        f"{args.targets_per_layout} a layout drawn with the seed",
        "generations": run.generations, "popsize": run.popsize,
        "budget_rollouts_per_target": run.generations * run.popsize, "gradient_cost": cost,
        "protocol": run.protocol, "sim": dataclasses.asdict(run.sim), "loss": dataclasses.asdict(run.loss),
        "score": "mean best loss over every tuning target of every layout, both conditions",
        "search_space": {name: repr(d) for name, d in space.items()},
    })


def _score(run: ReproduceArgs, solver: str, options: dict, targets: dict, cost) -> dict:
    """One trial: every (layout, condition) problem under the study's budget; the mean best loss."""
    per_problem, losses = {}, []
    for layout, points in targets.items():
        for condition in CONDITIONS:
            problem = dcd.ProblemBatch(dcd.layout(layout), points, condition, protocol=run.protocol, sim=run.sim,
                                       loss=run.loss)
            key = f"tune-{layout}__{condition}"
            result = solvers.minimize(problem, solver, budget=solvers.Budget(rollouts=run.generations * run.popsize),
                                      seed=run.seed * 100003 + zlib.crc32(key.encode()) % 100003,
                                      gradient_cost=cost, **options)
            best = np.asarray(result.best_loss, np.float64)
            per_problem[f"{layout}__{condition}"] = float(np.mean(best))
            losses.append(best)
    score = float(np.mean(np.concatenate(losses)))
    return {"score": score if math.isfinite(score) else None, "per_problem": per_problem}


def _next_options(space: dict, finished: list, seed: int, number: int) -> dict:
    """Trial `number`'s options: TPE over the finished trials, its sampler seeded by (seed, number)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    sampler = optuna.samplers.TPESampler(seed=seed * 100003 + number, n_startup_trials=STARTUP_TRIALS)
    study = optuna.create_study(direction="minimize", sampler=sampler)
    for trial in finished:
        state = optuna.trial.TrialState.COMPLETE if trial["score"] is not None else optuna.trial.TrialState.FAIL
        study.add_trial(optuna.trial.create_trial(params=trial["options"], distributions=space, state=state,
                                                  value=trial["score"]))
    trial = study.ask(space)
    return dict(trial.params)


def _best(trials: list) -> dict:
    scored = [t for t in trials if t["score"] is not None]
    if not scored:
        raise ValueError("every trial's score was not finite")
    return min(scored, key=lambda t: (t["score"], t["number"]))


def tune_solver(args: TuneArgs, solver: str, log=print) -> Path:
    """Tune one solver into <out>/<solver>.json (resuming a file of the same tuning)."""
    run = ReproduceArgs(quick=args.quick, solver=solver, protocol=args.protocol, layouts=tuple(args.layouts),
                        generations=args.generations, popsize=args.popsize, sim=args.sim, loss=args.loss,
                        gradient_cost=args.gradient_cost, seed=args.seed, case_layout="", verify_mujoco=False,
                        out="unused").resolved()
    sizes = solver_options(run, "control")  # {population keyword: the study's size}
    space = search_space(solver, next(iter(sizes.values())))
    defaults = default_options(solver, space, sizes)
    targets = {name: tuning_targets(name, args.targets_per_layout, args.seed) for name in run.layouts}
    probe = dcd.ProblemBatch(dcd.layout(run.layouts[0]), targets[run.layouts[0]][:1], "control", sim=run.sim)
    cost = float(args.gradient_cost) if args.gradient_cost is not None else probe.gradient_cost
    tuning = _tuning_record(args, solver, run, space, targets, cost)
    path = Path(args.out) / f"{solver}.json"
    trials = []
    if path.exists():
        saved = read_tuned(path)
        if {k: v for k, v in saved.get("tuning", {}).items() if k != "trials"} != tuning or saved["solver"] != solver:
            raise ValueError(f"{path} holds another tuning; choose another --out or remove it")
        trials = saved["trials"][:args.trials]
    path.parent.mkdir(parents=True, exist_ok=True)
    environment_record = environment()
    while len(trials) < args.trials:
        number = len(trials)
        options = defaults if number == 0 else _next_options(space, trials, args.seed, number)
        start = time.perf_counter()
        outcome = _score(run, solver, options, targets, cost)
        trials.append(to_jsonable({"number": number, "options": options, **outcome,
                                   "seconds": time.perf_counter() - start}))
        best = _best(trials)
        record = {"format": FORMAT, "solver": solver, "complete": len(trials) == args.trials,
                  "options": best["options"], "default_options": defaults,
                  "score": best["score"], "default_score": trials[0]["score"],
                  "tuning": {**tuning, "trials": args.trials}, "trials": trials, "environment": environment_record,
                  "arguments": {**flat_fields(args), "solvers": [solver]}}
        atomic_write_text(path, json.dumps(to_jsonable(record), indent=1))
        score = "not finite" if outcome["score"] is None else f"{outcome['score']:.5g}"
        log(f"{solver} trial {number + 1}/{args.trials}: score {score} (best {best['score']:.5g}, trial {best['number']})")
    return path


def summary_markdown(folder) -> str:
    """The table of every complete tuned-settings file in `folder`: default and tuned scores, the
    tuned options."""
    records = [read_tuned(p) for p in sorted(Path(folder).glob("*.json"))]
    records = [r for r in records if r.get("complete")]
    order = {name: i for i, name in enumerate(("ga", "cmaes", "adam", "hybrid"))}
    records.sort(key=lambda r: (order.get(r["solver"], len(order)), r["solver"]))
    lines = ["| solver | trials | best trial | score, defaults | score, tuned | change | tuned options |",
             "|---|---|---|---|---|---|---|"]
    for r in records:
        best = min((t for t in r["trials"] if t["score"] is not None), key=lambda t: (t["score"], t["number"]))
        options = ", ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in r["options"].items())
        lines.append(f"| {r['solver']} | {len(r['trials'])} | {best['number']} | {r['default_score']:.5f} "
                     f"| {r['score']:.5f} | {100 * (r['score'] / r['default_score'] - 1):+.0f} % | {options} |")
    return "\n".join(lines) + "\n"


def run_tune(args: TuneArgs, log=print) -> int:
    _check(args)
    for solver in args.solvers:
        solvers.get_solver(solver)  # ValueError naming an unknown one, before any work
        search_space(solver, 2)
    for solver in args.solvers:
        log(f"wrote {tune_solver(args, solver, log)}")
    atomic_write_text(Path(args.out) / "tuning.md", summary_markdown(args.out))
    log(f"wrote {Path(args.out) / 'tuning.md'}")
    return 0
