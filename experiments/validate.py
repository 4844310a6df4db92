"""`codesign validate`: the Warp arm against MuJoCo C and MuJoCo-Warp, a table and an exit status."""

from __future__ import annotations

import dataclasses

from .arguments import option


@dataclasses.dataclass
class ValidateArgs:
    morphologies: int = option(5, "random morphologies per case")
    dt: tuple = option([0.01, 0.002], "time steps (s)", parse=float, nargs="+")
    integrator: tuple = option(["euler", "rk4"], "integrators", choices=("euler", "rk4"), nargs="+")
    duration: float = option(2.0, "seconds simulated per case")
    seed: int = option(0, "random seed")
    skip_mujoco_warp: bool = option(False, "MuJoCo C only (MuJoCo-Warp compiles slowly on CPU)")


def run_validate(args: ValidateArgs, log=print) -> int:
    from diffcodesign.validation import format_table, validate

    refs = ("mujoco",) if args.skip_mujoco_warp else ("mujoco", "mujoco_warp")
    rows = validate(n_morphologies=args.morphologies, dts=tuple(args.dt), integrators=tuple(args.integrator),
                    duration=args.duration, seed=args.seed, references=refs)
    log(format_table(rows))
    bad = [r for r in rows if not r.ok]
    log(f"{len(rows) - len(bad)}/{len(rows)} cases within tolerance")
    return 1 if bad else 0
