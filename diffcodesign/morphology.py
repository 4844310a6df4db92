"""The arm's physical parameters (morphology) in SI units, with bounds and a flat design vector.

Mass model: each link is a uniform rod of ``linear_density`` kg/m (mass rho*l, centre of mass
at l/2, inertia rho*l^3/12 about it); an optional point mass sits at the elbow (carried by
link 1) and at the tip (carried by link 2). Longer links are heavier and have more inertia:
the trade-off the paper discusses.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .checks import finite as _check_finite
from .checks import plain
from .checks import finite_pair
from .kernels.dynamics import body_inertial_host
from .rows import (COL_DAMP1, COL_DAMP2, COL_FRIC1, COL_FRIC2, COL_L1, COL_L2, COL_M_ELBOW, COL_M_TIP, COL_RADIUS,
                   COL_RHO, COL_TAU1, COL_TAU2, COL_VSCALE, MORPH_WIDTH)


def _check_pair(name: str, value, strictly_positive: bool = True) -> tuple[float, float]:
    pair = finite_pair(name, value)
    for v in pair:
        if v < 0 or (strictly_positive and v == 0):
            raise ValueError(f"{name}={pair} must be {'> 0' if strictly_positive else '>= 0'}")
    return pair


@dataclasses.dataclass(frozen=True)
class Morphology:
    """Planar 2-DoF RR arm in the horizontal plane (no gravity acts in the plane).

    Baseline: links 0.15 m + 0.12 m, reach 0.27 m and inner radius 0.03 m, so the workspace
    holds the paper's case-study targets (e.g. (0, 0.25), (-0.25, -0.05), (0.05, 0.05)).
    """

    link_lengths: tuple[float, float] = (0.15, 0.12)  # m
    link_radius: float = 0.01  # m, capsule radius used for collision only
    linear_density: float = 0.6  # kg/m, ~0.09 kg for the baseline first link
    elbow_mass: float = 0.02  # kg, point mass at the elbow (actuator), carried by link 1
    tip_mass: float = 0.01  # kg, point mass at the end effector, carried by link 2
    damping: tuple[float, float] = (0.01, 0.01)  # N m s/rad, viscous, per joint
    friction: tuple[float, float] = (0.002, 0.002)  # N m, Coulomb level of the tanh law
    friction_velocity: float = 0.05  # rad/s, tanh scale: tau_f = -F tanh(qd / v)
    torque_limits: tuple[float, float] = (0.15, 0.08)  # N m, |tau_i| <= limit
    length_bounds: tuple[tuple[float, float], tuple[float, float]] = ((0.05, 0.30), (0.05, 0.30))
    damping_bounds: tuple[tuple[float, float], tuple[float, float]] = ((0.001, 0.1), (0.001, 0.1))
    design_damping: bool = False  # if True, the damping pair is part of the design vector

    def __post_init__(self):
        lengths = _check_pair("link_lengths", self.link_lengths)
        object.__setattr__(self, "link_lengths", lengths)
        for name in ("link_radius", "linear_density", "friction_velocity"):
            v = getattr(self, name)
            _check_finite(name, v)
            if float(v) <= 0:
                raise ValueError(f"{name}={plain(v)!r} must be > 0")
            object.__setattr__(self, name, float(v))
        for name in ("elbow_mass", "tip_mass"):
            v = getattr(self, name)
            _check_finite(name, v)
            if float(v) < 0:
                raise ValueError(f"{name}={plain(v)!r} must be >= 0")
            object.__setattr__(self, name, float(v))
        object.__setattr__(self, "damping", _check_pair("damping", self.damping, strictly_positive=False))
        object.__setattr__(self, "friction", _check_pair("friction", self.friction, strictly_positive=False))
        object.__setattr__(self, "torque_limits", _check_pair("torque_limits", self.torque_limits))
        for name in ("length_bounds", "damping_bounds"):
            bounds = getattr(self, name)
            try:
                pairs = tuple(_check_pair(f"{name}[{i}]", b, strictly_positive=True) for i, b in enumerate(bounds))
            except TypeError:
                raise ValueError(f"{name}={bounds!r} must be two (low, high) pairs") from None
            if len(pairs) != 2 or any(lo >= hi for lo, hi in pairs):
                raise ValueError(f"{name}={bounds!r} must be two (low, high) pairs with 0 < low < high")
            object.__setattr__(self, name, pairs)
        for i, (v, (lo, hi)) in enumerate(zip(lengths, self.length_bounds)):
            if not lo <= v <= hi:
                raise ValueError(f"link_lengths[{i}]={v} is outside its allowed range [{lo}, {hi}] m")
        if self.design_damping:
            for i, (v, (lo, hi)) in enumerate(zip(self.damping, self.damping_bounds)):
                if not lo <= v <= hi:
                    raise ValueError(f"damping[{i}]={v} is outside its allowed range [{lo}, {hi}] N m s/rad")

    # ---- derived quantities -------------------------------------------------------------
    @property
    def reach(self) -> float:
        return self.link_lengths[0] + self.link_lengths[1]

    @property
    def inner_radius(self) -> float:
        return abs(self.link_lengths[0] - self.link_lengths[1])

    def link_inertials(self) -> list[tuple[float, float, float]]:
        """(mass, centre-of-mass distance from the joint, inertia about the COM) per link body."""
        return [body_inertial_host(length, self.linear_density, point)
                for length, point in zip(self.link_lengths, (self.elbow_mass, self.tip_mass))]

    def to_row(self, dtype=np.float32) -> np.ndarray:
        """The kernels' per-world row (MORPH_WIDTH,), float32 (or float64 for the float64 kernels)."""
        row = np.zeros(MORPH_WIDTH, dtype=dtype)
        row[[COL_L1, COL_L2]] = self.link_lengths
        row[COL_RADIUS] = self.link_radius
        row[COL_RHO] = self.linear_density
        row[COL_M_ELBOW] = self.elbow_mass
        row[COL_M_TIP] = self.tip_mass
        row[[COL_DAMP1, COL_DAMP2]] = self.damping
        row[[COL_FRIC1, COL_FRIC2]] = self.friction
        row[COL_VSCALE] = self.friction_velocity
        row[[COL_TAU1, COL_TAU2]] = self.torque_limits
        return row

    # ---- the design vector theta_m --------------------------------------------------------
    @property
    def design_names(self) -> tuple[str, ...]:
        names = ("link_length_1", "link_length_2")
        return names + (("damping_1", "damping_2") if self.design_damping else ())

    @property
    def design_columns(self) -> tuple[int, ...]:
        """Columns of the kernels' morphology row that the design vector sets."""
        cols = (COL_L1, COL_L2)
        return cols + ((COL_DAMP1, COL_DAMP2) if self.design_damping else ())

    def _design_bounds(self) -> np.ndarray:
        """(n_design, 2) [low, high] of each designed coordinate."""
        pairs = list(self.length_bounds) + (list(self.damping_bounds) if self.design_damping else [])
        return np.array(pairs, dtype=np.float64)

    @property
    def lower(self) -> np.ndarray:
        return self._design_bounds()[:, 0]

    @property
    def upper(self) -> np.ndarray:
        return self._design_bounds()[:, 1]

    def to_vector(self) -> np.ndarray:
        v = list(self.link_lengths)
        if self.design_damping:
            v += list(self.damping)
        return np.array(v, dtype=np.float64)

    def from_vector(self, vector) -> "Morphology":
        """A copy with the designed fields replaced; raises ValueError outside the bounds."""
        v = np.asarray(vector, dtype=np.float64).reshape(-1)
        if v.shape[0] != len(self.design_names):
            raise ValueError(f"design vector has {v.shape[0]} entries, expected {len(self.design_names)} {self.design_names}")
        _check_finite("design vector", v)
        changes = {"link_lengths": (float(v[0]), float(v[1]))}
        if self.design_damping:
            changes["damping"] = (float(v[2]), float(v[3]))
        return dataclasses.replace(self, **changes)

    def project(self, vector) -> np.ndarray:
        """Euclidean projection of design vector(s) onto the box bounds (clip); works on (..., d)."""
        return np.clip(np.asarray(vector, dtype=np.float64), self.lower, self.upper)


def arm_points(l1, l2, q) -> tuple[np.ndarray, np.ndarray]:
    """The elbow and end-effector positions (..., 2) of links l1, l2 (m) at joint angles q (..., 2)
    on the host (the kernels' kinematics is kernels.dynamics.elbow / end_effector)."""
    q = np.asarray(q, np.float64)
    l1, l2 = np.asarray(l1, np.float64)[..., None], np.asarray(l2, np.float64)[..., None]
    elbow = l1 * np.stack([np.cos(q[..., 0]), np.sin(q[..., 0])], -1)
    return elbow, elbow + l2 * np.stack([np.cos(q[..., 0] + q[..., 1]), np.sin(q[..., 0] + q[..., 1])], -1)


def morphology_rows(morphs, dtype=np.float32) -> np.ndarray:
    """Stack one Morphology or a sequence of them into the kernels' (N, MORPH_WIDTH) array."""
    if isinstance(morphs, Morphology):
        morphs = [morphs]
    morphs = list(morphs)
    if not morphs or not all(isinstance(m, Morphology) for m in morphs):
        raise ValueError("morphs must be a Morphology or a non-empty sequence of Morphology")
    return np.stack([m.to_row(dtype) for m in morphs])


DEFAULT_Q0 = (-math.pi / 4.0, math.pi / 2.0)  # rad, fixed initial pose: elbow bent, tip near (0.19, -0.02)
