"""`codesign gradcheck`: the toolkit's gradients against float64 central differences, per parameter
class and horizon, with the gradient norms against horizon (diffcodesign/gradcheck.py)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import diffcodesign as dcd
from diffcodesign.gradcheck import DEFAULT_HORIZONS, gradcheck, plot
from diffcodesign.settings import SimConfig

from .arguments import comma_list, embed, flat_fields, number_pair, option
from .records import atomic_write_text, environment, to_jsonable
from .scene_files import load_scene, load_targets


def _horizons(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(h) for h in comma_list(text))
    except ValueError:
        raise ValueError(f"horizons={text!r} must be comma-separated seconds, e.g. 0.25,0.5,1,2") from None


@dataclasses.dataclass
class GradcheckArgs:
    layout: str = option("e", "obstacle layout", choices=lambda: dcd.layout_names())
    condition: str = option("codesign", "codesign | control", choices=dcd.CONDITIONS)
    target: tuple[float, float] = option((0.1, 0.1), "X,Y in metres", parse=number_pair)
    horizons: tuple = option(DEFAULT_HORIZONS, "comma-separated horizons (s)", parse=_horizons)
    directions: int = option(3, "random directions per parameter class")
    seed: int = option(0, "random seed of the directions")
    tolerance: float = option(1e-3, "relative error counted as within tolerance (the fraction is reported)")
    sim: SimConfig = embed(SimConfig, "integrator", "contact", contact="none")  # the penalty-only arm by default
    scene: str | None = option(None, "scene JSON file (format: docs/scenes.md; replaces --layout)")
    targets: str | None = option(None, "targets file: one design for all of them (replaces --target)")
    out: str | None = option(None, "output folder")


def run_gradcheck(args: GradcheckArgs, log=print) -> Path:
    layout = load_scene(args.scene) if args.scene else args.layout
    targets = load_targets(args.targets)
    where = {"targets": targets} if targets is not None else {"target": tuple(args.target)}
    obj = dcd.Objective(dcd.layout(layout), condition=args.condition, sim=args.sim,
                        **where)
    report = gradcheck(obj, horizons=args.horizons, directions=args.directions, seed=args.seed,
                       tolerance=args.tolerance)
    out = Path(args.out or f"runs/gradcheck__{args.condition}__{layout}")
    out.mkdir(parents=True, exist_ok=True)
    plot(report, str(out / "gradcheck.png"))
    atomic_write_text(out / "gradcheck.json", json.dumps(to_jsonable(
        {"arguments": flat_fields(args), "report": report, "environment": environment()}), indent=1))
    log("class          " + "  ".join(f"{h:>8g}s" for h in report["horizons"])
        + f"   (largest relative error; share within {args.tolerance:g} at the last horizon; norm)")
    for name, entry in report["classes"].items():
        log(f"{name:<14} " + "  ".join(f"{e:9.1e}" for e in entry["max_relative_error"])
            + f"   {100 * entry['fraction_within'][-1]:.0f} %"
            + f"   norm {entry['gradient_norm'][0]:.2g} -> {entry['gradient_norm'][-1]:.2g} ({entry['verdict']})")
    return out
