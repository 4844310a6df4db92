"""`codesign bench`: world-steps per second of our rollout paths against MuJoCo, same run, same machine.

Paths (all the same 2-link arm, dt 0.01 s):
  a  ours, fused forward closed loop with the 7->32->32->2 MLP (the evolutionary path):
     a population of 64 designs evaluated across a grid of nworld/64 targets (layout b);
  b  ours, forward + backward of the closed-loop rollout (the fused gradient, the gradient path);
  c  MuJoCo C stepped from Python with the same MLP in NumPy, one world (what the paper's setup runs);
  d  mujoco.rollout, multi-threaded C, open loop, no policy;
  e  MuJoCo-Warp batched ``step`` of the same arm (open loop) on the same device.
a and b run the kernel layout that "auto" picks at each size (each row names it).
Extra rows: a_distinct, path a with every world its own design (5184 worlds = the 81 x 64 of a
reproduce launch), and on CUDA a_distinct_lanes, the same with the lanes kernel (kernels/lanes.py);
a_ga, what a GA generation of a reproduce unit evaluates: a' at 5184 worlds, the loss alone (no
distance metrics), the kernel "auto" picks; b_distinct, path b with every world its own design at the 648
worlds (81 x 8 starts) of a gradient solver's reproduce launch, and on CUDA b_distinct_lanes,
the lanes gradient, and b_thread and b_lanes, b with each layout at every size; a_contact and
b_contact, a and b at their largest size with contact="mujoco" (MuJoCo's soft contacts), timed
alternately with the same worlds without (wall-clock and, on the CPU, CPU-time ratios of the bests),
and the share of world-steps in contact. Study gradient cost: one gradient row in forward rows at the
study's launch shapes (648 against 5184 distinct designs), with and without contacts. Memory: bytes
our buffers allocate per path and per world (and Warp's CUDA mempool high-water mark on GPU). Solvers: one row per solver over the layout-b grid,
at the study's population: seconds per generation, the share in the objective and the
overhead outside it, timed from the second generation on (the first holds the set-up).
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time

import numpy as np
import warp as wp

import diffcodesign as dcd
from diffcodesign.engine import WorldBatch
from diffcodesign.mjcf import friction_torque, to_mjcf
from diffcodesign.policy import mlp_forward, policy_features

from .arguments import option
from .records import atomic_write_text, environment
from .validate import versions_line

POPULATION = 64
REPEATS = 5  # best of: shared machines are noisy (a 2-vCPU VM swung 2x between runs), every path alike
CONTACT_REPEATS = 20  # the contact and study-cost rows: ratios of bests, measured to the precision they are read at


@dataclasses.dataclass
class BenchArgs:
    quick: bool = option(False, "fewer world counts (under 5 minutes)")
    device: str | None = option(None, "cpu | cuda (default: Warp's preferred device)", choices=("cpu", "cuda"))
    json: str | None = option(None, "also write the table as JSON to this path")
    horizon_steps: int = option(200, "steps per rollout")
    only: str | None = option(None, "one measurement alone: gradient-cost, the gradient row's cost at the study's "
                                    "launch shapes (what the table of declared costs records; minutes on a GPU)",
                              choices=("gradient-cost",))


def _sync(device):
    wp.synchronize_device(device)


def _timed(fn, device, repeats=1):
    fn()  # warm-up: compile, allocate, capture
    _sync(device)
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - start)
    return best


GA_GRID_WORLDS = 81 * POPULATION  # the layout-b grid x the population: one reproduce launch
SOLVER_STARTS = POPULATION // 8  # the gradient solvers' population, as reproduce's --starts default
GRADIENT_SOLVER_WORLDS = 81 * SOLVER_STARTS  # one gradient launch of a reproduce unit


def _problem(nworld: int, distinct: bool, horizon_steps: int, device, forward_kernel: str = "auto",
             gradient_kernel: str = "auto", contact: str = "none"):
    scene = dcd.layout("b")
    grid = dcd.target_grid(scene, spacing=0.02)
    if distinct:
        targets = grid[np.arange(nworld) % len(grid)]
        batch = dcd.ProblemBatch(scene, targets[:1], "codesign", horizon=horizon_steps * 0.01, device=device,
                                 forward_kernel=forward_kernel, gradient_kernel=gradient_kernel, contact=contact)
        n_design, per = nworld, 1
    else:
        per = max(1, nworld // POPULATION)
        targets = grid[np.arange(per) % len(grid)]
        batch = dcd.ProblemBatch(scene, targets[None], "codesign", horizon=horizon_steps * 0.01, device=device,
                                 forward_kernel=forward_kernel, gradient_kernel=gradient_kernel, contact=contact)
        n_design = POPULATION
    rng = np.random.default_rng(0)
    params = batch.policy.init(rng, n_design) * 3
    rows = np.repeat(dcd.Morphology().to_row()[None], n_design * per, axis=0)
    rows[:, :2] = np.repeat(rng.uniform(0.1, 0.2, (n_design, 2)), per, axis=0)
    dow = np.repeat(np.arange(n_design, dtype=np.int32), per)
    world_targets = targets if distinct else np.tile(targets, (n_design, 1))
    n = len(dow)
    worlds = WorldBatch(weights=params, weight_offset=0, design_of_world=dow, morph_rows=rows,
                        targets=world_targets.astype(np.float32), task_weight=np.ones(n, np.float32),
                        collision_weight=np.full(n, batch.lambda_coll, np.float32), bad=np.zeros(n_design, bool))
    return batch.rollout, worlds


def _best_interleaved(fns, device, repeats=REPEATS, cpu_time: bool = False):
    """Best wall-clock seconds of each fn, measured in alternation (a slow spell of a shared
    machine then hits every path, not only the one measured at that moment); cpu_time: also the
    best CPU seconds of this process (every thread), which time stolen by other tenants leaves out."""
    for fn in fns:  # warm-up: compile, allocate, capture
        fn()
    _sync(device)
    best, best_cpu = [np.inf] * len(fns), [np.inf] * len(fns)
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            start, start_cpu = time.perf_counter(), time.process_time()
            fn()
            _sync(device)
            best[i] = min(best[i], time.perf_counter() - start)
            best_cpu[i] = min(best_cpu[i], time.process_time() - start_cpu)
    return (best, best_cpu) if cpu_time else best


def _forward_runner(nworld, distinct, horizon_steps, device, forward_kernel="auto", metrics=True):
    """(run, world-steps per run, rollout) of path a (a' when distinct; metrics=False: the loss alone)."""
    rollout, worlds = _problem(nworld, distinct, horizon_steps, device, forward_kernel)
    if device.is_cuda:  # the weights on the device, as a GA population is: time the rollout, not the upload
        worlds = dataclasses.replace(worlds, weights=wp.array(worlds.weights, dtype=wp.float64, device=device))
    return (lambda: rollout.evaluate(worlds, metrics=metrics)), worlds.n_world * horizon_steps, rollout


def _ours_forward(nworld, distinct, horizon_steps, device, forward_kernel="auto", metrics=True):
    run, steps, rollout = _forward_runner(nworld, distinct, horizon_steps, device, forward_kernel, metrics)
    return steps / _timed(run, device, repeats=REPEATS), rollout.stats.evaluate_bytes


def _ours_gradient(nworld, horizon_steps, device, distinct=False, gradient_kernel="auto"):
    rollout, worlds = _problem(nworld, distinct, horizon_steps, device, gradient_kernel=gradient_kernel)
    n = worlds.n_world
    seconds = _timed(lambda: rollout.value_and_grad(worlds), device, repeats=REPEATS)
    memory = rollout.stats.gradient_bytes
    per_world_step = rollout.stats.gradient_per_step_bytes / (n * horizon_steps)  # states and step groups' rows
    return n * horizon_steps / seconds, memory, per_world_step, rollout.kernel_layout(rollout.options.gradient_kernel, n)


def _contact_cost(nworld_forward: int, nworld_gradient: int, horizon_steps: int, device) -> dict:
    """Paths a and b with contact="mujoco" against the same worlds without contacts, timed
    alternately: rows a_contact, b_contact, and the share of world-steps in contact."""
    out = {}
    for path, n in (("a", nworld_forward), ("b", nworld_gradient)):
        runs, contact_share = [], 0.0
        for contact in ("none", "mujoco"):
            rollout, worlds = _problem(n, False, horizon_steps, device, contact=contact)
            runs.append((lambda r=rollout, w=worlds: r.evaluate(w)) if path == "a" else
                        (lambda r=rollout, w=worlds: r.value_and_grad(w)))
            if contact == "mujoco":
                contact_share = float(np.mean(rollout.evaluate(worlds).contact_steps)) / horizon_steps
        # a ratio of two bests: more alternations than the other rows, as both need their quiet spell
        (free, with_contacts), (free_cpu, with_contacts_cpu) = _best_interleaved(runs, device, CONTACT_REPEATS,
                                                                                 cpu_time=True)
        out[path] = {"path": f"{path}_contact", "nworld": n, "steps_per_s": n * horizon_steps / with_contacts,
                     "free_steps_per_s": n * horizon_steps / free, "cost_ratio": with_contacts / free,
                     "contact_share": contact_share}
        if not device.is_cuda:  # on a GPU the host's CPU time is not the work
            out[path]["cpu_time_cost_ratio"] = with_contacts_cpu / free_cpu
    return out


def _study_gradient_cost(horizon_steps: int, device) -> list[dict]:
    """What one gradient row costs in forward rows at the study's launch shapes, per contact mode:
    a GA generation of a reproduce unit (5184 distinct designs, the loss alone) against a
    gradient solver's launch (648 distinct designs), timed alternately."""
    out = []
    for contact in ("none", "mujoco"):
        forward, fw = _problem(GA_GRID_WORLDS, True, horizon_steps, device, contact=contact)
        gradient, gw = _problem(GRADIENT_SOLVER_WORLDS, True, horizon_steps, device, contact=contact)
        if device.is_cuda:  # the populations live on the device, as in a study
            fw = dataclasses.replace(fw, weights=wp.array(fw.weights, dtype=wp.float64, device=device))
            gw = dataclasses.replace(gw, weights=wp.array(gw.weights, dtype=wp.float64, device=device))
        t_forward, t_gradient = _best_interleaved([lambda: forward.evaluate(fw, metrics=False),
                                                   lambda: gradient.value_and_grad(gw)], device, CONTACT_REPEATS)
        out.append({"contact": contact, "forward_worlds": fw.n_world, "gradient_worlds": gw.n_world,
                    "forward_seconds": t_forward, "gradient_seconds": t_gradient,
                    "gradient_cost": (t_gradient / gw.n_world) / (t_forward / fw.n_world)})
    return out


def _checkpointing(nworld: int, horizon_steps: int, segment: int, device):
    """Gradient path at a long horizon: the whole horizon held against checkpointed segments
    (memory, time); "full_tape" keeps its name from the taped path's days."""
    out, runs, rollouts = {}, [], []
    labels = ("full_tape", f"checkpoint_every_{segment}")
    for every in (None, segment):
        rollout, worlds = _problem(nworld, False, horizon_steps, device)
        rollout.configure(checkpoint_every=every)
        runs.append(lambda r=rollout, w=worlds: r.value_and_grad(w))
        rollouts.append(rollout)
    for label, rollout, seconds in zip(labels, rollouts, _best_interleaved(runs, device, repeats=2)):
        out[label] = {"bytes": rollout.stats.gradient_bytes, "seconds": seconds,
                      "steps_per_s": nworld * horizon_steps / seconds}
    full, ck = out["full_tape"], out[f"checkpoint_every_{segment}"]
    out["memory_reduction"] = full["bytes"] / ck["bytes"]
    out["time_ratio"] = ck["seconds"] / full["seconds"]
    out["nworld"], out["horizon_steps"] = nworld, horizon_steps
    return out


def _mujoco_python_policy(steps: int):
    import mujoco

    m = dcd.Morphology()
    model = mujoco.MjModel.from_xml_string(to_mjcf(m, dcd.layout("b"), dt=0.01))
    data = mujoco.MjData(model)
    spec = dcd.PolicySpec.for_condition("codesign")
    params = spec.init(np.random.default_rng(0), 1)[0] * 3
    target = np.array([-0.15, 0.10])
    site = model.site("ee").id
    data.qpos[:] = dcd.DEFAULT_Q0

    def run():
        for _ in range(steps):
            feats = policy_features(data.qpos, data.qvel, data.site_xpos[site, :2], target, m.link_lengths)
            data.ctrl[:] = mlp_forward(spec, params, feats, m.torque_limits)
            data.qfrc_applied[:] = friction_torque(m, data.qvel)
            mujoco.mj_step(model, data)

    start = time.perf_counter()
    run()
    return steps / (time.perf_counter() - start)


def _mujoco_rollout_runner(nworld: int, horizon_steps: int):
    """(run, world-steps per run, threads) of path d."""
    import mujoco
    from mujoco import rollout

    model = mujoco.MjModel.from_xml_string(to_mjcf(dcd.Morphology(), dcd.layout("b"), dt=0.01))
    threads = os.cpu_count() or 1
    datas = [mujoco.MjData(model) for _ in range(threads)]
    state = np.zeros((nworld, mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)))
    data = mujoco.MjData(model)
    data.qpos[:] = dcd.DEFAULT_Q0
    mujoco.mj_getState(model, data, state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
    state[:] = state[0]
    control = np.random.default_rng(0).uniform(-0.05, 0.05, (nworld, horizon_steps, model.nu))
    return (lambda: rollout.rollout(model, datas, state, control)), nworld * horizon_steps, threads


def _mujoco_warp(nworld: int, steps: int, device):
    import mujoco
    import mujoco_warp as mjw

    mjm = mujoco.MjModel.from_xml_string(to_mjcf(dcd.Morphology(), dcd.layout("b"), dt=0.01))
    with wp.ScopedDevice(device):
        model = mjw.put_model(mjm)
        data = mjw.make_data(mjm, nworld=nworld, nconmax=8, njmax=32)
        data.qpos.assign(np.tile(np.asarray(dcd.DEFAULT_Q0, np.float32), (nworld, 1)))
        data.ctrl.assign(np.full((nworld, 2), 0.02, np.float32))

        def run():
            for _ in range(steps):
                mjw.step(model, data)

        if device.is_cuda:
            run()  # compile
            with wp.ScopedCapture() as capture:
                run()
            seconds = _timed(lambda: wp.capture_launch(capture.graph), device, repeats=REPEATS)
        else:
            seconds = _timed(run, device)
    return nworld * steps / seconds


def _solver_row(name: str, device, generations: int, horizon_steps: int) -> dict:
    """Seconds per generation of one solver over the layout-b grid (81 targets) at the study's
    population and the bench's horizon, with the share inside the objective, from generation 2 to the last."""
    import solvers

    scene = dcd.layout("b")
    batch = dcd.ProblemBatch(scene, dcd.target_grid(scene, spacing=0.05), "codesign", horizon=horizon_steps * 0.01,
                             device=device)
    cls = solvers.SOLVERS[name]
    options = cls.study_options(POPULATION, SOLVER_STARTS)
    if name == "cmaes":
        options["implementation"] = "batched"
    solvers.minimize(batch, name, budget=2, **options)  # warm-up: compile, allocate
    history = solvers.minimize(batch, name, budget=generations, **options).history
    first, last = history[0], history[-1]
    seconds = (last["seconds"] - first["seconds"]) / (len(history) - 1)
    inside = (last["objective_seconds"] - first["objective_seconds"]) / (len(history) - 1)
    return {"solver": name, "problems": batch.n_problems, "rows_per_problem": next(iter(options.values()), None),
            "seconds_per_generation": seconds, "generations_per_s": 1.0 / seconds,
            "objective_share": inside / seconds, "overhead_seconds_per_generation": seconds - inside}


def _device_label(device) -> str:
    return f"{device} ({device.name if device.is_cuda else platform.processor() or 'CPU'})"


def _log_study_cost(study_cost, log):
    for row in study_cost:
        log(f"gradient row at the study's launch shapes, contact={row['contact']}: {row['gradient_cost']:.2f} forward "
            f"rows ({row['gradient_worlds']} distinct designs against {row['forward_worlds']})")


def _gradient_cost_only(args: BenchArgs, device, log) -> dict:
    """The study-cost rows alone, in the full bench's JSON keys."""
    study_cost = _study_gradient_cost(args.horizon_steps, device)
    _log_study_cost(study_cost, log)
    result = {"device": _device_label(device), "study_gradient_cost": study_cost, "horizon_steps": args.horizon_steps,
              "command": "codesign bench --only gradient-cost", "environment": environment()}
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=1))
    return result


def run_bench(args: BenchArgs, log=print) -> dict:
    device = wp.get_device(args.device) if args.device else wp.get_device()
    T = args.horizon_steps
    log(versions_line())
    if args.only == "gradient-cost":
        return _gradient_cost_only(args, device, log)
    if device.is_cuda:
        worlds = [2**12, 2**16, 2**18] if args.quick else [2**12, 2**16, 2**18, 2**20]
        grad_worlds = [2**12, 2**16] if args.quick else [2**12, 2**16, 2**18]
        mjw_worlds, mjw_steps = ([2**12, 2**16] if args.quick else [2**12, 2**16, 2**18]), 50
    else:
        worlds = [256, 1024] if args.quick else [256, 1024, 4096]
        grad_worlds = [256] if args.quick else [256, 1024]
        mjw_worlds, mjw_steps = [256], 5
    rows, extra, memory, d_rows = [], [], {}, []
    for n in worlds:  # a, interleaved with d where d runs (its state output is nworld x T x nstate float64)
        run_a, steps_a, rollout = _forward_runner(n, False, T, device)
        if n <= 2**16 or (n <= 2**18 and not device.is_cuda):  # d saturates by 2^16 (15 s a run at 2^18)
            run_d, steps_d, threads = _mujoco_rollout_runner(n, T)
            seconds_a, seconds_d = _best_interleaved([run_a, run_d], device)
            d_rows.append(({"path": "d", "nworld": n, "steps_per_s": steps_d / seconds_d}, threads))
        else:
            (seconds_a,) = _best_interleaved([run_a], device)
        sps, mem = steps_a / seconds_a, rollout.stats.evaluate_bytes
        kernel = rollout.kernel_layout(rollout.options.forward_kernel, n)  # what "auto" runs at this size
        rows.append({"path": "a", "nworld": n, "steps_per_s": sps, "bytes_per_world": mem / n, "kernel": kernel})
        memory[f"a@{n}"] = mem
        log(f"a  nworld {n:>8}: {sps:12.4g} steps/s  ({mem / 2**20:.1f} MiB, {kernel} kernel)")
    # every world its own weights: bounded by host memory for the weights (float64 on the host)
    distinct = [GA_GRID_WORLDS, 2**16, 2**18] if device.is_cuda else ([256] if args.quick else [256, 1024])
    kernels_distinct = ("thread", "lanes") if device.is_cuda else ("thread",)  # lanes on the CPU: a test's path
    for n in distinct:
        for kernel in kernels_distinct:
            sps, mem = _ours_forward(n, True, T, device, kernel)
            path = "a_distinct" if kernel == "thread" else "a_distinct_lanes"
            extra.append({"path": path, "nworld": n, "steps_per_s": sps, "bytes_per_world": mem / n})
            log(f"a' nworld {n:>8}: {sps:12.4g} steps/s  (every world its own design, {kernel} kernel, "
                f"{mem / n:.0f} B per world)")
    # what a GA generation of a reproduce unit evaluates: a' at its launch size, the loss alone (no
    # distance metrics), the kernel "auto" picks
    run, steps, rollout = _forward_runner(GA_GRID_WORLDS, True, T, device, metrics=False)
    sps, kernel = steps / _timed(run, device, repeats=REPEATS), rollout.kernel_layout("auto", GA_GRID_WORLDS)
    extra.append({"path": "a_ga", "nworld": GA_GRID_WORLDS, "steps_per_s": sps, "kernel": kernel})
    log(f"a' nworld {GA_GRID_WORLDS:>8}: {sps:12.4g} steps/s  (the GA's evaluation: every world its own design, the "
        f"loss alone, {kernel} kernel)")
    for n in grad_worlds:
        sps, mem, per, kernel = _ours_gradient(n, T, device)
        rows.append({"path": "b", "nworld": n, "steps_per_s": sps, "kernel": kernel})
        memory[f"b@{n}"] = mem
        memory[f"b@{n}_bytes_per_world_step"] = per
        log(f"b  nworld {n:>8}: {sps:12.4g} steps/s  ({mem / 2**20:.1f} MiB, {per:.0f} B per world-step, {kernel} "
            "kernel)")
    # b': every world its own design at the size of a gradient solver's reproduce launch (81 targets x
    # 8 starts): there one world's latency, not the throughput, sets the time
    for kernel in ("thread", "lanes") if device.is_cuda else ("thread",):
        sps, _, _, _ = _ours_gradient(GRADIENT_SOLVER_WORLDS, T, device, distinct=True, gradient_kernel=kernel)
        extra.append({"path": "b_distinct" if kernel == "thread" else "b_distinct_lanes",
                      "nworld": GRADIENT_SOLVER_WORLDS, "steps_per_s": sps})
        log(f"b' nworld {GRADIENT_SOLVER_WORLDS:>8}: {sps:12.4g} steps/s  (every world its own design, {kernel} kernel)")
    if device.is_cuda:  # b's rows ran what "auto" picks at each size; here both layouts at every size
        for n in grad_worlds:
            for kernel in ("thread", "lanes"):
                sps, _, _, _ = _ours_gradient(n, T, device, gradient_kernel=kernel)
                extra.append({"path": f"b_{kernel}", "nworld": n, "steps_per_s": sps})
                log(f"b  nworld {n:>8}: {sps:12.4g} steps/s  ({kernel} kernel)")
    contact = _contact_cost(worlds[-1], grad_worlds[-1], T, device)
    for row in contact.values():
        extra.append(row)
        cpu = f", {row['cpu_time_cost_ratio']:.2f}x its CPU time" if "cpu_time_cost_ratio" in row else ""
        log(f"{row['path']:9s} nworld {row['nworld']:>8}: {row['steps_per_s']:12.4g} steps/s with MuJoCo's contacts, "
            f"{row['cost_ratio']:.2f}x the time without{cpu} ({100 * row['contact_share']:.0f} % of world-steps in "
            "contact)")
    study_cost = _study_gradient_cost(T, device)
    _log_study_cost(study_cost, log)
    ck = _checkpointing(2**14 if device.is_cuda else (256 if args.quick else 1024), 1000, 32, device)
    log(f"b  T=1000, nworld {ck['nworld']}: whole horizon {ck['full_tape']['bytes'] / 2**20:.1f} MiB, checkpointed "
        f"(32-step segments) {ck['checkpoint_every_32']['bytes'] / 2**20:.1f} MiB: {ck['memory_reduction']:.1f}x less "
        f"memory for {ck['time_ratio']:.2f}x the time")
    c = _mujoco_python_policy(2000 if args.quick else 10000)
    rows.append({"path": "c", "nworld": 1, "steps_per_s": c})
    log(f"c  nworld        1: {c:12.4g} steps/s  (MuJoCo C + NumPy MLP, Python loop)")
    for row, threads in d_rows:
        rows.append(row)
        log(f"d  nworld {row['nworld']:>8}: {row['steps_per_s']:12.4g} steps/s  (mujoco.rollout, {threads} threads, "
            "open loop, timed alternately with a)")
    for n in mjw_worlds:
        e = _mujoco_warp(n, mjw_steps, device)
        rows.append({"path": "e", "nworld": n, "steps_per_s": e})
        log(f"e  nworld {n:>8}: {e:12.4g} steps/s  (MuJoCo-Warp step, open loop)")

    def at_largest_common(p, q):
        ns = sorted({r["nworld"] for r in rows if r["path"] == p} & {r["nworld"] for r in rows if r["path"] == q})
        if not ns:
            ns = [max(r["nworld"] for r in rows if r["path"] == p)]
            pick = {p: ns[0], q: max(r["nworld"] for r in rows if r["path"] == q)}
        else:
            pick = {p: ns[-1], q: ns[-1]}
        get = lambda path: next(r["steps_per_s"] for r in rows if r["path"] == path and r["nworld"] == pick[path])  # noqa: E731
        return get(p) / get(q)

    ratios = {"a/c": at_largest_common("a", "c"), "a/d": at_largest_common("a", "d"),
              "a/e": at_largest_common("a", "e"), "b/a": at_largest_common("b", "a"),
              # time with contacts over the time without (target <= 1.5), not a ratio of steps/s
              "a_contact_cost": contact["a"]["cost_ratio"], "b_contact_cost": contact["b"]["cost_ratio"]}
    solver_rows = []
    for name in ("ga", "cmaes", "adam", "hybrid"):
        row = _solver_row(name, device, 3 if args.quick else (20 if device.is_cuda else 5), args.horizon_steps)
        solver_rows.append(row)
        log(f"{name:6s} over the layout-b grid ({row['problems']} targets x {row['rows_per_problem']}): "
            f"{row['generations_per_s']:.3g} generations/s, {100 * row['objective_share']:.0f} % in the objective, "
            f"{1e3 * row['overhead_seconds_per_generation']:.1f} ms per generation outside it")
    ga = solver_rows[0]
    if device.is_cuda and hasattr(wp, "get_mempool_used_mem_high"):
        memory["cuda_mempool_high"] = int(wp.get_mempool_used_mem_high(device))
    result = {"device": _device_label(device),
              "rows": rows, "ratios": ratios, "extra_rows": extra, "memory_bytes": memory, "checkpointing": ck,
              "study_gradient_cost": study_cost, "solvers": solver_rows, "ga_generations_per_s": ga["generations_per_s"],
              "ga_grid_targets": ga["problems"], "ga_objective_share": ga["objective_share"], "horizon_steps": T,
              "environment": environment()}
    log("ratios: " + ", ".join(f"{k} = {v:.3g}" for k, v in ratios.items()))
    if args.json:
        atomic_write_text(args.json, json.dumps(result, indent=1))
    return result
