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
    contacts: bool = option(True, "skip the rows in contact (MuJoCo's soft contacts, contact='mujoco')",
                            flag="--no-contacts")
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

    from diffcodesign.validation import (CONTACT_EE_LIMIT, CONTACT_EE_TOLERANCE, CONTACT_SHARE, EE_TOLERANCE,
                                         Q_TOLERANCE, contact_summary, format_contact_table, format_table, validate,
                                         validate_contacts)

    from .records import atomic_write_text, environment, to_jsonable

    log(versions_line())
    refs = ("mujoco",) if args.skip_mujoco_warp else ("mujoco", "mujoco_warp")
    rows = validate(n_morphologies=args.morphologies, dts=tuple(args.dt), integrators=tuple(args.integrator),
                    duration=args.duration, seed=args.seed, references=refs)
    log(format_table(rows))
    bad = [r for r in rows if not r.ok]
    log(f"{len(rows) - len(bad)}/{len(rows)} cases within tolerance")
    contact_rows, summaries = [], []
    if args.contacts:
        # Euler at the first time step against both references; explicit RK4 at the smallest (at
        # 0.01 s it diverges on light, strongly damped links in both simulators), MuJoCo C only
        if "euler" in args.integrator:
            contact_rows += validate_contacts(dt=args.dt[0], duration=args.duration, seed=args.seed, references=refs)
        if "rk4" in args.integrator:
            contact_rows += validate_contacts(dt=min(args.dt), duration=args.duration, seed=args.seed,
                                              references=("mujoco",), integrator="rk4")
        log("\nIn contact (MuJoCo's frictionless soft contacts with every obstacle):\n"
            + format_contact_table(contact_rows))
        summaries = [contact_summary(contact_rows, ref, precision, integrator) for ref, precision, integrator in
                     dict.fromkeys((r.reference, r.precision, r.integrator) for r in contact_rows)]
    contact_ok = all(s["ok"] for s in summaries if (s["reference"], s["precision"]) == ("mujoco", "float32"))
    if args.json:
        record = {"rows": [{**dataclasses.asdict(r), "ok": r.ok} for r in rows],
                  "tolerances": {"end_effector_m": EE_TOLERANCE, "joint_angles_rad": Q_TOLERANCE,
                                 "contact_end_effector_m": CONTACT_EE_TOLERANCE, "contact_limit_m": CONTACT_EE_LIMIT,
                                 "contact_share": CONTACT_SHARE},
                  "contact_rows": [dataclasses.asdict(r) for r in contact_rows], "contact_summary": summaries,
                  "arguments": dataclasses.asdict(args), "environment": environment()}
        atomic_write_text(args.json, json.dumps(to_jsonable(record), indent=1))
    return 1 if bad or not contact_ok else 0
