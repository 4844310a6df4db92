"""Registrars that add the experiment subcommands to the `codesign` parser (arguments mirror the
dataclasses of each experiment)."""

from __future__ import annotations

import argparse


def _pair(text: str) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"target={text!r} must be written X,Y (metres), e.g. --target=-0.15,0.10") from None
    return x, y


def _optimize(sub):
    from .optimize import OptimizeArgs

    d = OptimizeArgs()
    p = sub.add_parser("optimize", help="optimise one condition on one target with one solver")
    p.add_argument("--solver", choices=["ga", "cmaes", "adam"], default=d.solver)
    p.add_argument("--condition", choices=["codesign", "control"], default=d.condition)
    p.add_argument("--layout", choices=list("abcde"), default=d.layout)
    p.add_argument("--target", type=_pair, default=d.target, help="X,Y in metres")
    p.add_argument("--budget", default=d.budget, help="e.g. generations=30 | rollouts=5000 | steps=1e6 | seconds=60")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--popsize", type=int, default=None, help="population (GA, CMA-ES) or number of starts (Adam)")
    p.add_argument("--protocol", choices=["equal-width", "equal-params"], default=d.protocol)
    p.add_argument("--horizon", type=float, default=d.horizon, help="seconds")
    p.add_argument("--dt", type=float, default=d.dt)
    p.add_argument("--lambda-coll", type=float, default=d.lambda_coll)
    p.add_argument("--trust-region", type=float, default=None, help="max morphology change per generation (m)")
    p.add_argument("--lr", type=float, default=None, help="Adam learning rate (scaled units)")
    p.add_argument("--out", default=None)
    p.add_argument("--no-progress", action="store_true")

    def run(a):
        from .optimize import run_optimize

        out = run_optimize(OptimizeArgs(solver=a.solver, condition=a.condition, layout=a.layout, target=a.target,
                                        budget=a.budget, seed=a.seed, popsize=a.popsize, protocol=a.protocol,
                                        horizon=a.horizon, dt=a.dt, lambda_coll=a.lambda_coll,
                                        trust_region=a.trust_region, lr=a.lr, out=a.out, progress=not a.no_progress))
        print(f"wrote {out}/result.json, history.csv, convergence.png")
        return 0

    p.set_defaults(func=run)


def _reproduce(sub):
    from .reproduce import ABLATIONS, ReproduceArgs

    d = ReproduceArgs()
    p = sub.add_parser("reproduce", help="the paper's study: every layout, every target, both conditions")
    p.add_argument("--quick", action="store_true", help="coarse grids, few generations: minutes on a CPU")
    p.add_argument("--solver", choices=["ga", "cmaes", "adam"], default=d.solver)
    p.add_argument("--protocol", choices=["equal-width", "equal-params"], default=d.protocol)
    p.add_argument("--layouts", default=d.layouts, help="e.g. abcde")
    p.add_argument("--spacing", type=float, default=None, help="grid spacing (m)")
    p.add_argument("--generations", type=int, default=None)
    p.add_argument("--popsize", type=int, default=None)
    p.add_argument("--horizon", type=float, default=d.horizon)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--case-layout", default=d.case_layout, help="layout of the case studies ('' to skip)")
    p.add_argument("--ablations", default="", help=f"comma-separated from {','.join(ABLATIONS)}")
    p.add_argument("--no-mujoco", action="store_true", help="skip the MuJoCo replay of every solution")
    p.add_argument("--out", default=None)

    def run(a):
        from .reproduce import run_reproduce

        args = ReproduceArgs(quick=a.quick, solver=a.solver, protocol=a.protocol, layouts=a.layouts, spacing=a.spacing,
                             generations=a.generations, popsize=a.popsize, horizon=a.horizon, seed=a.seed,
                             case_layout=a.case_layout,
                             ablations=tuple(x for x in a.ablations.split(",") if x),
                             verify_mujoco=not a.no_mujoco, out=a.out)
        out = run_reproduce(args)
        print(f"report: {out}/report.md")
        return 0

    p.set_defaults(func=run)


def _compare(sub):
    from .compare_solvers import CompareArgs

    d = CompareArgs()
    p = sub.add_parser("compare-solvers", help="ga, cmaes and adam on the same targets at equal budgets")
    p.add_argument("--quick", action="store_true")
    p.add_argument("--layout", choices=list("abcde"), default=d.layout)
    p.add_argument("--condition", choices=["codesign", "control"], default=d.condition)
    p.add_argument("--solvers", default=",".join(d.solvers))
    p.add_argument("--rollouts", type=float, default=None, help="rollout-equivalents per target")
    p.add_argument("--popsize", type=int, default=d.popsize)
    p.add_argument("--starts", type=int, default=d.starts)
    p.add_argument("--horizon", type=float, default=d.horizon)
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--out", default=None)

    def run(a):
        from .compare_solvers import run_compare

        out = run_compare(CompareArgs(quick=a.quick, layout=a.layout, condition=a.condition,
                                      solvers=tuple(a.solvers.split(",")), rollouts=a.rollouts, popsize=a.popsize,
                                      starts=a.starts, horizon=a.horizon, seed=a.seed, out=a.out))
        print(f"wrote {out}/compare.md")
        return 0

    p.set_defaults(func=run)


def _bench(sub):
    p = sub.add_parser("bench", help="steps/s of our rollout paths against MuJoCo C, mujoco.rollout and MuJoCo-Warp")
    p.add_argument("--quick", action="store_true", help="fewer world counts (under 5 minutes)")
    p.add_argument("--device", choices=["cpu", "cuda"], default=None)
    p.add_argument("--json", default=None, help="also write the table as JSON to this path")
    p.add_argument("--horizon-steps", type=int, default=200)

    def run(a):
        from .bench import BenchArgs, run_bench

        run_bench(BenchArgs(quick=a.quick, device=a.device, json=a.json, horizon_steps=a.horizon_steps))
        return 0

    p.set_defaults(func=run)


REGISTRARS = [_optimize, _reproduce, _compare, _bench]
