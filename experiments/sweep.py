"""`codesign sweep`: the study over seeds x solvers x protocols x layouts x conditions on Ray.

Each (seed, solver, protocol, layout, condition) is one Ray task that runs one unit of
`codesign reproduce` (``reproduce.run_unit``) and writes it atomically to the run folder that
`codesign reproduce --solver S --protocol P --seed K --layouts <the sweep's> --case-layout ''`
would use (``<out>/runs/<solver>__<protocol>__<seed>/units/<layout>__<condition>.npz``), so
that the results are those of the same units run one after another, bit for bit, and a rerun
skips finished units. A worker that dies mid-unit is retried by Ray (``max_retries``). Without
``--address`` a local Ray instance is started on this machine (its cores and GPUs); with it the
driver joins that cluster. Units ask for ``--gpus-per-unit`` GPUs where the cluster has GPUs
(and run on the CPU where it has none). At the end the sweep writes its per-target results to
``<out>/study.csv.gz`` and their tables to ``<out>/study.md`` (``codesign study``: MuJoCo's
metrics first, comparisons clustered by seed, Holm-corrected).
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import time
from pathlib import Path

import diffcodesign as dcd
import solvers
from diffcodesign.policy import PROTOCOLS
from diffcodesign.settings import LossConfig, SimConfig

from .arguments import comma_list, embed, layout_list, option
from .records import atomic_save_npz, atomic_write_text, environment, to_jsonable
from .reproduce import ReproduceArgs, check_run_folder, plan_units, prepare_run_folder, run_unit
from .study import StudyArgs, run_study
from .tuned_settings import tuned_files

MAX_RETRIES = 3
KILL_ONCE_ENV = "DIFFCODESIGN_SWEEP_KILL_ONCE"  # tests: "<marker file>:<unit id>" dies once, mid-unit


def seed_list(text: str) -> tuple[int, ...]:
    """'0-4' -> (0, 1, 2, 3, 4); '0,2,5' and '0-2,7' likewise; ValueError for anything else."""
    seeds = []
    for part in comma_list(text):
        bounds = part.split("-")
        try:
            values = [int(b) for b in bounds]
        except ValueError:
            raise ValueError(f"seeds={text!r}: {part!r} is not an integer or a range a-b") from None
        if len(values) == 1:
            seeds.append(values[0])
        elif len(values) == 2 and values[0] <= values[1]:
            seeds.extend(range(values[0], values[1] + 1))
        else:
            raise ValueError(f"seeds={text!r}: {part!r} must be a range a-b with a <= b")
    if not seeds or min(seeds) < 0:
        raise ValueError(f"seeds={text!r} must name one or more integers >= 0, e.g. 0-4 or 0,2,5")
    return tuple(dict.fromkeys(seeds))


@dataclasses.dataclass
class SweepArgs:
    seeds: str = option("0-2", "seeds: ranges and lists, e.g. 0-4 or 0,2,5")
    solvers: tuple = option(("ga", "cmaes", "adam", "hybrid"), "comma-separated registered solvers", parse=comma_list)
    protocols: tuple = option(("equal-width",), f"comma-separated from {','.join(PROTOCOLS)}", parse=comma_list)
    layouts: tuple = option(tuple("abcde"), "layouts: letters (abcde) or comma-separated names", parse=layout_list)
    quick: bool = option(False, "coarse grids, few generations (as reproduce --quick)")
    generations: int | None = option(None, "as reproduce: default 100 (full) / 30 (quick)")
    popsize: int | None = option(None, "as reproduce: default 64 (full) / 32 (quick)")
    spacing: float | None = option(None, "as reproduce: grid spacing (m)")
    sim: SimConfig = embed(SimConfig, "horizon", "contact")
    loss: LossConfig = embed(LossConfig, "terminal_weight")
    gradient_cost: float | None = option(None, "rollout-equivalents charged per gradient row (default: the declared "
                                               "cost of the device, diffcodesign/gradient_costs.py)")
    tuned: tuple = option((), "tuned-settings files (codesign tune), one for each solver, comma-separated; "
                              "default: every solver's defaults", parse=comma_list)
    ablations: tuple = option((), "as reproduce: co-design variants, comma-separated", parse=comma_list)
    verify_mujoco: bool = option(True, "skip the MuJoCo replay of every solution", flag="--no-mujoco")
    address: str | None = option(None, "Ray cluster to join (ray start --head elsewhere); default: a local instance")
    gpus_per_unit: float | None = option(None, "GPUs a unit asks for; default 1 where the cluster has GPUs, else 0")
    workers: int | None = option(None, "units at a time on the local instance (its CPUs); default: this machine's cores")
    out: str = option("runs/sweep", "output folder")
    progress: bool = option(True, "hide the progress bar")


@dataclasses.dataclass(frozen=True)
class SweepUnit:
    run: ReproduceArgs  # the reproduce run (solver, protocol, seed) the unit belongs to, resolved
    key: str  # the unit's key within it: <layout>__<condition>

    @property
    def id(self) -> str:
        return f"{self.run.solver}__{self.run.protocol}__{self.run.seed}/{self.key}"

    @property
    def path(self) -> Path:
        return Path(self.run.out) / "units" / f"{self.key}.npz"


def _runs(args: SweepArgs) -> list[ReproduceArgs]:
    for name, values, allowed in (("solvers", args.solvers, sorted(solvers.SOLVERS)), ("protocols", args.protocols, PROTOCOLS),
                                  ("layouts", args.layouts, dcd.layout_names())):
        bad = [v for v in values if v not in allowed]
        if bad or not values:
            raise ValueError(f"{name}={','.join(values)!r}: {bad or 'none given'} not allowed; allowed: {list(allowed)}")
    out = Path(args.out) / "runs"
    tuned = tuned_files(args.tuned, args.solvers) if args.tuned else {}
    return [ReproduceArgs(quick=args.quick, solver=s, protocol=p, layouts=tuple(args.layouts), spacing=args.spacing,
                          generations=args.generations, popsize=args.popsize, sim=args.sim, loss=args.loss,
                          gradient_cost=args.gradient_cost, tuned=tuned.get(s), seed=seed, case_layout="",
                          ablations=tuple(args.ablations), verify_mujoco=args.verify_mujoco,
                          out=str(out / f"{s}__{p}__{seed}")).resolved()
            for s in args.solvers for p in args.protocols for seed in seed_list(args.seeds)]


def plan(args: SweepArgs) -> list[SweepUnit]:
    """Every unit of the sweep, validated (ValueError naming a bad value; nothing is written)."""
    runs = _runs(args)
    for run in runs:
        check_run_folder(run)
    return [SweepUnit(run, unit.key) for run in runs for unit in plan_units(run)]


def _unit_task(run: ReproduceArgs, key: str) -> str:
    """A Ray task: run one reproduce unit and write it atomically; returns its id."""
    unit = next(u for u in plan_units(run) if u.key == key)
    marker_and_id = os.environ.get(KILL_ONCE_ENV, "")
    data = run_unit(run, unit)
    if marker_and_id:
        marker, victim = marker_and_id.split(":", 1)
        if victim == SweepUnit(run, key).id and not Path(marker).exists():
            Path(marker).write_text("killed once")
            os._exit(1)  # the worker dies before the unit is written: Ray must retry it
    atomic_save_npz(SweepUnit(run, key).path, **data)
    return SweepUnit(run, key).id


def check_reachable(address: str, timeout: float = 5.0) -> None:
    """ValueError unless a TCP connection to the head's host:port opens within `timeout` s (Ray
    itself would retry an unreachable address for minutes). 'auto' is left to Ray."""
    if address == "auto":
        return
    host_port = address.split("://", 1)[-1]
    host, _, port = host_port.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"address={address!r} must be host:port (e.g. 10.0.0.5:6379), ray://host:port or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as error:
        raise ValueError(f"address={address!r} is unreachable ({error}); start the head with `ray start --head` "
                         "there, or leave --address out for a local instance") from None


def _connect(args: SweepArgs):
    import ray

    if args.address:
        check_reachable(args.address)
    try:
        if args.address:
            ray.init(address=args.address, log_to_driver=False, logging_level="ERROR")
        else:
            env = {k: v for k, v in os.environ.items() if k == KILL_ONCE_ENV}
            ray.init(num_cpus=args.workers or os.cpu_count(), log_to_driver=False, logging_level="ERROR",
                     include_dashboard=False,
                     runtime_env={"env_vars": env} if env else None)
    except (ConnectionError, RuntimeError, ValueError) as error:
        raise ValueError(f"address={args.address!r}: no Ray cluster could be joined ({str(error).splitlines()[0]})") \
            from None
    return ray


def _result_of(ray, ref, unit: SweepUnit):
    """ray.get, with a unit's error raised as the worker's own one-line message, not Ray's wrapped
    traceback: a user error (ValueError, OSError) as ValueError, for the CLI's one line and exit
    status 2; anything else as RuntimeError."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as error:
        cause = getattr(error, "cause", None) or error
        text = str(cause).splitlines()[0] if str(cause) else type(cause).__name__
        kind = ValueError if isinstance(cause, (ValueError, OSError)) else RuntimeError
        raise kind(f"unit {unit.id}: {text}") from None


def run_sweep(args: SweepArgs, log=print) -> Path:
    if args.workers is not None and (args.workers < 1 or args.address):
        raise ValueError(f"workers={args.workers} must be >= 1 and applies to a local instance (no --address)")
    units = plan(args)
    pending = [u for u in units if not u.path.exists()]
    ray = _connect(args)
    try:
        gpus = float(ray.cluster_resources().get("GPU", 0.0))
        per_unit = (1.0 if gpus > 0 else 0.0) if args.gpus_per_unit is None else float(args.gpus_per_unit)
        if per_unit > gpus:
            raise ValueError(f"gpus_per_unit={per_unit:g} but the cluster has {gpus:g} GPUs")
        for run in {u.run.out: u.run for u in units}.values():
            prepare_run_folder(run)
        log(f"{len(units)} units, {len(units) - len(pending)} done earlier; {len(pending)} to run on "
            f"{ray.cluster_resources().get('CPU', 0):g} CPUs and {gpus:g} GPUs ({per_unit:g} GPU a unit)")
        # max_calls=0 keeps a worker for unit after unit. Ray's default for a GPU task is a new
        # worker process each time, and each would import the toolkit, open a CUDA context and
        # load its kernels again: about 2 s a unit on an H100.
        task = ray.remote(num_cpus=1, num_gpus=per_unit, max_retries=MAX_RETRIES, max_calls=0)(_unit_task)
        started = time.perf_counter()
        waiting = {task.remote(u.run, u.key): u for u in pending}
        bar = None
        if args.progress and waiting:
            from tqdm import tqdm
            bar = tqdm(total=len(waiting), unit="unit", dynamic_ncols=True)
        while waiting:
            done, _ = ray.wait(list(waiting), num_returns=1)
            for ref in done:
                unit = waiting.pop(ref)
                _result_of(ray, ref, unit)  # a unit's error after its retries, as its own one line
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(unit.id, refresh=False)
        if bar is not None:
            bar.close()
        seconds = time.perf_counter() - started
    finally:
        ray.shutdown()
    out = Path(args.out)
    record = {"arguments": dataclasses.asdict(args), "units": len(units), "ran": len(pending),
              "seconds": seconds, "environment": environment()}
    atomic_write_text(out / "sweep_run.json", json.dumps(to_jsonable(record), indent=1))
    run_study(StudyArgs(data=str(out / "study.csv.gz"), runs=str(out / "runs"), out=str(out)), log=lambda *_: None)
    log(f"ran {len(pending)} units in {seconds:.1f} s; report: {out / 'study.md'}")
    return out
