"""The problem's settings, declared once with their defaults: the simulation (SimConfig) and the
loss (LossConfig). ``ProblemBatch`` takes them whole (``sim=``, ``loss=``) or field by field
(``dt=0.005``); the command line's argument classes embed them (experiments/arguments.py), so a
default lives here and nowhere else. Each field's metadata carries its help text and choices for
the command line. Values are checked at construction (ValueError naming the value and its range).
"""

from __future__ import annotations

import dataclasses

from .checks import check_dt, finite_pair, in_range, integrator_id
from .contact import CONTACT_MODES, ContactModel, check_contact, checked_contact_model
from .morphology import DEFAULT_Q0


def _setting(default, help: str, choices=None, cli: bool = True):
    return dataclasses.field(default=default, metadata={"help": help, "choices": choices, "cli": cli})


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """How the arm is simulated."""

    dt: float = _setting(0.01, "time step (s)")
    horizon: float = _setting(2.0, "seconds simulated")
    integrator: str = _setting("euler", "euler (MuJoCo's semi-implicit Euler) | rk4", choices=("euler", "rk4"))
    q0: tuple[float, float] = _setting(DEFAULT_Q0, "start pose (rad)", cli=False)
    qd0: tuple[float, float] = _setting((0.0, 0.0), "start joint velocities (rad/s)", cli=False)
    contact: str = _setting("mujoco", "mujoco: MuJoCo's soft contacts in the Warp arm | none: the penalty-only arm",
                            choices=CONTACT_MODES)
    contact_model: ContactModel | None = _setting(None, "solref and solimp of the contacts (None: MuJoCo's)",
                                                  cli=False)

    def __post_init__(self):
        dt = check_dt(self.dt)
        checked = {"dt": dt, "horizon": in_range("horizon", self.horizon, high=60.0),
                   "q0": finite_pair("q0", self.q0), "qd0": finite_pair("qd0", self.qd0),
                   "contact": check_contact(self.contact), "contact_model": checked_contact_model(self.contact_model)}
        integrator_id(self.integrator)
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    @property
    def horizon_steps(self) -> int:
        return max(1, int(round(self.horizon / self.dt)))


@dataclasses.dataclass(frozen=True)
class LossConfig:
    """L = (1/T) sum_t |p_t - x*|^2 + terminal_weight |p_T - x*|^2 + lambda_coll C_coll (+ the
    morphology regularisers)."""

    lambda_coll: float = _setting(100.0, "collision weight lambda")
    penalty_margin: float = _setting(0.005, "the penalty starts this far outside an obstacle (m)")
    penalty_smoothness: float = _setting(0.005, "width of the penalty hinge's quadratic part (m)")
    success_threshold: float = _setting(0.02, "final error counted as a success (m)")
    reg_length: float = _setting(0.0, "regulariser weight on l1 + l2 (per m)")
    reg_inertia: float = _setting(0.0, "regulariser weight on the shoulder inertia's growth over the baseline's")
    reg_damping: float = _setting(0.0, "regulariser weight on the designed damping")
    terminal_weight: float = _setting(0.0, "weight of the terminal error |p_T - x*|^2 added to the time-averaged "
                                           "tracking term (0: the paper's loss)")

    def __post_init__(self):
        checked = {"lambda_coll": in_range("lambda_coll", self.lambda_coll, inclusive_low=True),
                   "penalty_margin": in_range("penalty_margin", self.penalty_margin, high=0.1, inclusive_low=True),
                   "penalty_smoothness": in_range("penalty_smoothness", self.penalty_smoothness, high=0.1),
                   "success_threshold": in_range("success_threshold", self.success_threshold, high=1.0)}
        checked.update({name: in_range(name, getattr(self, name), inclusive_low=True)
                        for name in ("reg_length", "reg_inertia", "reg_damping", "terminal_weight")})
        for name, value in checked.items():
            object.__setattr__(self, name, value)


def split_settings(owner: str, settings: dict, *configs):
    """configs (dataclass instances) with the fields named in settings replaced; a name no config
    declares is a TypeError, as an unknown keyword is."""
    fields = [{f.name for f in dataclasses.fields(c)} for c in configs]
    unknown = set(settings) - set().union(*fields)
    if unknown:
        raise TypeError(f"{owner}() got an unexpected keyword argument {sorted(unknown)[0]!r}")
    return tuple(dataclasses.replace(c, **{k: v for k, v in settings.items() if k in names}) if
                 set(settings) & names else c for c, names in zip(configs, fields))
