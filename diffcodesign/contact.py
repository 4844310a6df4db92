"""The contact model: MuJoCo's soft contacts, with the parameters the Warp arm and the MJCF share.

``contact="none"`` (the default) keeps the arm free of contact forces: only the loss's smooth
penalty charges a link that enters an obstacle. ``contact="mujoco"`` adds MuJoCo's
soft-constraint contacts between the link capsules and the obstacles (kernels/contact.py), with
the parameters of a ``ContactModel``; ``to_mjcf(..., contact_model=...)`` writes exactly those into
the MJCF, so MuJoCo C and MuJoCo-Warp step the same model. Why these choices: docs/simulator.md.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

CONTACT_MODES = ("none", "mujoco")


@dataclasses.dataclass(frozen=True)
class ContactModel:
    """Frictionless (condim 1) soft contacts, zero margin and gap, MuJoCo's default solref and solimp.

    solref: (time constant s, damping ratio), both > 0; the time constant is raised to 2 dt in
    the step, as MuJoCo's refsafe does. solimp: (dmin, dmax, width m, midpoint, power) with
    0 < dmin <= dmax < 1, width > 0, 0 < midpoint < 1, power >= 1.
    """

    solref: tuple[float, float] = (0.02, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)

    def __post_init__(self):
        solref = tuple(float(v) for v in self.solref)
        solimp = tuple(float(v) for v in self.solimp)
        if len(solref) != 2 or not all(math.isfinite(v) and v > 0 for v in solref):
            raise ValueError(f"solref={self.solref!r} must be (time constant > 0 s, damping ratio > 0)")
        if len(solimp) != 5 or not all(math.isfinite(v) for v in solimp):
            raise ValueError(f"solimp={self.solimp!r} must be 5 finite numbers (dmin, dmax, width, midpoint, power)")
        dmin, dmax, width, mid, power = solimp
        if not (0 < dmin <= dmax < 1):
            raise ValueError(f"solimp={self.solimp!r}: dmin, dmax must satisfy 0 < dmin <= dmax < 1")
        if not (width > 0 and 0 < mid < 1 and power >= 1):
            raise ValueError(f"solimp={self.solimp!r}: width must be > 0 m, midpoint in (0, 1), power >= 1")
        object.__setattr__(self, "solref", solref)
        object.__setattr__(self, "solimp", solimp)

    def row(self, dtype=np.float32) -> np.ndarray:
        """The kernels' parameter row (kernels/contact.py, CP_*): solref then solimp."""
        return np.array(self.solref + self.solimp, dtype=dtype)

    def mjcf_attributes(self) -> str:
        """The geom attributes that make MuJoCo's contacts these."""
        ref = " ".join(repr(v) for v in self.solref)
        imp = " ".join(repr(v) for v in self.solimp)
        return f'condim="1" solref="{ref}" solimp="{imp}" margin="0" gap="0"'


def check_contact(contact: str) -> str:
    if contact not in CONTACT_MODES:
        raise ValueError(f"contact={contact!r} is unknown; allowed: {list(CONTACT_MODES)}")
    return contact


def checked_contact_model(contact_model) -> ContactModel:
    """contact_model, or the default ContactModel() for None; ValueError for anything else."""
    if contact_model is None:
        return ContactModel()
    if not isinstance(contact_model, ContactModel):
        raise ValueError(f"contact_model must be a ContactModel or None, got {type(contact_model).__name__}")
    return contact_model


def check_contact_scene(scene) -> None:
    """ValueError when contacts are asked for without the scene whose obstacles they are with."""
    if scene is None:
        raise ValueError("contact='mujoco' needs the scene whose obstacles the links collide with: pass scene=")
