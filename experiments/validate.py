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
    json: str | None = option(None, "also write the rows, the tolerances and the versions to this JSON file")


def versions_line() -> str:
    """The simulators this run uses, and whether they are the tested set."""
    from diffcodesign.versions import installed_versions, simulator_drift

    have = ", ".join(f"{n} {v or 'not installed'}" for n, v in installed_versions().items())
    drift = simulator_drift()
    return f"simulators: {have} ({'the tested set' if not drift else 'untested: ' + ', '.join(drift)})"


def run_validate(args: ValidateArgs, log=print) -> int:
    import dataclasses
    import json

    from diffcodesign.validation import EE_TOLERANCE, Q_TOLERANCE, format_table, validate

    from .records import atomic_write_text, environment, to_jsonable

    log(versions_line())
    refs = ("mujoco",) if args.skip_mujoco_warp else ("mujoco", "mujoco_warp")
    rows = validate(n_morphologies=args.morphologies, dts=tuple(args.dt), integrators=tuple(args.integrator),
                    duration=args.duration, seed=args.seed, references=refs)
    log(format_table(rows))
    bad = [r for r in rows if not r.ok]
    log(f"{len(rows) - len(bad)}/{len(rows)} cases within tolerance")
    if args.json:
        record = {"rows": [{**dataclasses.asdict(r), "ok": r.ok} for r in rows],
                  "tolerances": {"end_effector_m": EE_TOLERANCE, "joint_angles_rad": Q_TOLERANCE},
                  "arguments": dataclasses.asdict(args), "environment": environment()}
        atomic_write_text(args.json, json.dumps(to_jsonable(record), indent=1))
    return 1 if bad else 0
