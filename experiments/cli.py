"""The `codesign` command line: validate, optimize, reproduce, compare-solvers, bench."""

from __future__ import annotations

import argparse
import sys


def _validate(args) -> int:
    from diffcodesign.validation import format_table, validate

    refs = ("mujoco",) if args.skip_mujoco_warp else ("mujoco", "mujoco_warp")
    rows = validate(n_morphologies=args.morphologies, dts=tuple(args.dt), integrators=tuple(args.integrator),
                    duration=args.duration, seed=args.seed, references=refs)
    print(format_table(rows))
    bad = [r for r in rows if not r.ok]
    print(f"{len(rows) - len(bad)}/{len(rows)} cases within tolerance")
    return 1 if bad else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="codesign", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("validate", help="compare the Warp arm with MuJoCo C and MuJoCo-Warp")
    p.add_argument("--morphologies", type=int, default=5)
    p.add_argument("--dt", type=float, nargs="+", default=[0.01, 0.002])
    p.add_argument("--integrator", nargs="+", default=["euler", "rk4"], choices=["euler", "rk4"])
    p.add_argument("--duration", type=float, default=2.0, help="seconds simulated per case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-mujoco-warp", action="store_true", help="MuJoCo C only (MuJoCo-Warp compiles slowly on CPU)")
    p.set_defaults(func=_validate)

    for register in _optional_commands():
        register(sub)
    return parser


def _optional_commands():
    """Subcommands defined next to the code they drive."""
    from . import commands

    return commands.REGISTRARS


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
