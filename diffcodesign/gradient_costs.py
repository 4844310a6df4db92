"""What a gradient row is charged, in forward rollouts, on each kind of device: the table
``gradient_cost="auto"`` reads.

Declared, never timed in a run: a budget must not depend on machine load, so the same seed and
budget on the same kind of device give the same run. Each entry is what ``codesign bench``
measured at the study's launch shapes (``study_gradient_cost``: a gradient solver's launch of
648 distinct designs against a GA generation's 5184, 20 alternations), per contact mode, in the
committed file it names; docs/performance.md explains the measurement. A device with no entry
has no declared cost: give ``gradient_cost=`` a number there.
"""

from __future__ import annotations

import math

# device class -> {contact mode -> declared cost}, with the measurement behind it
DECLARED_GRADIENT_COSTS = {
    "cpu": {"none": 4.0, "mujoco": 4.0,  # measured 3.86 and 4.00 on the 2-core CPU
            "source": "docs/data/bench_cpu_quick_2026-12-19.json"},
    "h200": {"none": 11.0, "mujoco": 16.0,  # measured 10.78 and 16.43 on one H200
             "source": "docs/data/gradient_cost_h200_2026-12-20.json"},
}


def device_class(device) -> str:
    """The table's key of a Warp device: "cpu", or the GPU's model ("h100", "h200", ...) from its name."""
    if not getattr(device, "is_cuda", False):
        return "cpu"
    name = str(getattr(device, "name", "")).lower()
    for model in ("h100", "h200", "a100", "l40s", "l4"):
        if model in name.replace(" ", "").replace("-", ""):
            return model
    return name


def declared_gradient_cost(device, contact: str) -> float:
    """The declared cost of a gradient row on `device` with contact mode `contact`."""
    key = device_class(device)
    entry = DECLARED_GRADIENT_COSTS.get(key)
    if entry is None:
        raise ValueError(f"no declared gradient cost for the device {getattr(device, 'name', device)!r} "
                         f"({key!r}); the table (diffcodesign/gradient_costs.py) has {sorted(DECLARED_GRADIENT_COSTS)}:"
                         f" pass gradient_cost=<forward rollouts per gradient row>")
    return float(entry[contact])


def check_gradient_cost(value) -> float | str:
    """A declared cost: "auto" or a finite number > 0 (ValueError naming it otherwise)."""
    if isinstance(value, str):
        if value != "auto":
            raise ValueError(f"gradient_cost={value!r} must be 'auto' or a finite number > 0")
        return value
    try:
        cost = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"gradient_cost={value!r} must be 'auto' or a finite number > 0") from None
    if not math.isfinite(cost) or cost <= 0:
        raise ValueError(f"gradient_cost={value!r} must be 'auto' or a finite number > 0")
    return cost
