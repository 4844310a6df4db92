"""Open-loop simulation: batched torque sequences through the dynamics kernels (no math here).

Array shapes: trajectories time-major on the device, ``(T+1, nworld)`` of vec2; the public
``Trajectory`` record is world-major numpy ``(N, T+1, 2)``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp

from .checks import check_dt, finite_pair, integrator_id
from .kernels import launchable as kernels
from .morphology import DEFAULT_Q0, morphology_rows


def resolve_device(device=None):
    return wp.get_device(device) if device is not None else wp.get_device()


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """A batch of rollouts; every array is numpy (N, T+1, 2)."""

    q: np.ndarray  # joint angles, rad
    qd: np.ndarray  # joint velocities, rad/s
    ee: np.ndarray  # end-effector position, m
    elbow: np.ndarray  # elbow (end of link 1) position, m; the base is at the origin
    dt: float

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.q.shape[1]) * self.dt


def simulate(morphs, torques, q0=DEFAULT_Q0, qd0=(0.0, 0.0), dt: float = 0.01, integrator: str = "euler", device=None) -> Trajectory:
    """Open-loop batched rollout: one Morphology (shared) or a list of N, torques (N, T, 2) N m.

    Torques are clamped to each morphology's limits, as MuJoCo clamps ``ctrl`` to ctrlrange.
    """
    dt = check_dt(dt)
    integ = integrator_id(integrator)
    q0 = finite_pair("q0", q0)
    qd0 = finite_pair("qd0", qd0)
    tau = np.asarray(torques, dtype=np.float64)
    if tau.ndim != 3 or tau.shape[2] != 2 or tau.shape[1] < 1:
        raise ValueError(f"torques has shape {tau.shape}; expected (N, T, 2) with T >= 1")
    if not np.all(np.isfinite(tau)):
        raise ValueError("torques contain NaN or inf; every entry must be finite")
    rows = morphology_rows(morphs)
    n, horizon = tau.shape[0], tau.shape[1]
    if rows.shape[0] == 1 and n > 1:
        rows = np.repeat(rows, n, axis=0)
    if rows.shape[0] != n:
        raise ValueError(f"{rows.shape[0]} morphologies for {n} torque sequences; give 1 or {n}")
    device = resolve_device(device)
    morph = wp.array(rows, dtype=float, device=device)
    tau_dev = wp.array(np.ascontiguousarray(tau.transpose(1, 0, 2)), dtype=wp.vec2, device=device)
    q = wp.full((horizon + 1, n), wp.vec2(math.inf, math.inf), dtype=wp.vec2, device=device)
    qd = wp.full((horizon + 1, n), wp.vec2(math.inf, math.inf), dtype=wp.vec2, device=device)
    wp.copy(q, wp.array(np.tile(np.array(q0, np.float32), (1, n, 1)), dtype=wp.vec2, device=device), count=n)
    wp.copy(qd, wp.array(np.tile(np.array(qd0, np.float32), (1, n, 1)), dtype=wp.vec2, device=device), count=n)
    for t in range(horizon):
        wp.launch(kernels.step, dim=n, inputs=[t, morph, tau_dev, dt, integ], outputs=[q, qd], device=device)
    elbow = wp.empty((horizon + 1, n), dtype=wp.vec2, device=device)
    ee = wp.empty((horizon + 1, n), dtype=wp.vec2, device=device)
    wp.launch(kernels.forward_kinematics, dim=(horizon + 1, n), inputs=[morph, q], outputs=[elbow, ee], device=device)

    def world_major(a):
        return a.numpy().transpose(1, 0, 2).astype(np.float64)

    return Trajectory(q=world_major(q), qd=world_major(qd), ee=world_major(ee), elbow=world_major(elbow), dt=dt)
