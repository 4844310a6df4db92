"""Open-loop simulation: batched torque sequences through the dynamics kernels (no math here).

Array shapes: trajectories time-major on the device, ``(T+1, nworld)`` of vec2; the public
``Trajectory`` record is world-major numpy ``(N, T+1, 2)``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import warp as wp

from .checks import check_dt, integrator_id, world_pairs
from .contact import ContactModel, check_contact, check_contact_scene, checked_contact_model
from .kernels import contact as contact_kernels
from .kernels import taped_steps
from .kernels.contact import CONTACT_PARAMETERS
from .morphology import DEFAULT_Q0, morphology_rows
from .rows import OBSTACLE_WIDTH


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
    contacts: np.ndarray | None = None  # (N, T) contacts at each step's start (contact="mujoco")

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.q.shape[1]) * self.dt


def launch_open_loop(morph_rows: wp.array, torques: wp.array, q: wp.array, qd: wp.array, elbow: wp.array,
                     ee: wp.array, dt: float = 0.01, integrator: str = "euler", scene=None, contact: str = "none",
                     contact_model: ContactModel | None = None, contacts: wp.array | None = None) -> None:
    """Step q, qd (T+1, N) from their row 0 under torques (T, N), then the elbow and end effector
    of every pose, recording on the active tape. One precision throughout (vec2 or vec2d).
    contact="mujoco": the links collide with the scene's obstacles through MuJoCo's soft contacts
    (contact_model, default ContactModel()); the rows' gradient then holds every column the
    contact acceleration reads (lengths, damping, radius, density, point masses) by the
    contact step's own adjoint (kernels/contact_adjoint.py). contacts (T, N) int, with contacts:
    the contacts at the start of every step (not on the tape)."""
    horizon, n = torques.shape
    if tuple(q.shape) != (horizon + 1, n) or tuple(qd.shape) != (horizon + 1, n):
        raise ValueError(f"q and qd have shapes {tuple(q.shape)}, {tuple(qd.shape)}; expected ({horizon + 1}, {n})")
    if morph_rows.shape[0] != n:
        raise ValueError(f"morph_rows has {morph_rows.shape[0]} rows for {n} worlds")
    scalar = wp.float64 if morph_rows.dtype == wp.float64 else wp.float32
    np_dtype = np.float64 if scalar == wp.float64 else np.float32
    step_dt, integ = scalar(check_dt(dt)), integrator_id(integrator)
    device = q.device
    with_contacts = check_contact(contact) == "mujoco"
    if with_contacts:
        check_contact_scene(scene)
        # the float32 rows the MJCF export writes too, so both simulators see the same obstacles
        obstacles = wp.array(scene.obstacle_array().astype(np_dtype), dtype=scalar, device=device)
        params = wp.array(checked_contact_model(contact_model).row(np_dtype), dtype=scalar, device=device)
    else:
        obstacles = wp.zeros((0, OBSTACLE_WIDTH), dtype=scalar, device=device)
        params = wp.zeros(CONTACT_PARAMETERS, dtype=scalar, device=device)
    for t in range(horizon):
        wp.launch(taped_steps.step, dim=n, inputs=[t, morph_rows, torques, step_dt, integ, int(with_contacts),
                                                   obstacles, params], outputs=[q, qd], device=device)
    wp.launch(taped_steps.forward_kinematics, dim=(horizon + 1, n), inputs=[morph_rows, q], outputs=[elbow, ee],
              device=device)
    if with_contacts and contacts is not None:
        wp.launch(contact_kernels.count_contacts, dim=(horizon, n),
                  inputs=[morph_rows, torques, step_dt, integ, obstacles, params, q, qd], outputs=[contacts],
                  device=device, record_tape=False)


def simulate(morphs, torques, q0=DEFAULT_Q0, qd0=(0.0, 0.0), dt: float = 0.01, integrator: str = "euler", device=None,
             scene=None, contact: str = "none", contact_model: ContactModel | None = None,
             precision: str = "float32") -> Trajectory:
    """Open-loop batched rollout: one Morphology (shared) or a list of N, torques (N, T, 2) N m,
    from q0, qd0 (one pose for every world, or (N, 2)).

    Torques are clamped to each morphology's limits, as MuJoCo clamps ``ctrl`` to ctrlrange.
    contact="mujoco": the links collide with the scene's obstacles through MuJoCo's soft contacts
    (contact_model, default ContactModel(); Euler, circle obstacles), and the trajectory counts
    the contacts of every step. precision: "float32" (the kernels of the optimisation) or
    "float64".
    """
    dt = check_dt(dt)
    integrator_id(integrator)  # checked before anything is allocated
    check_contact(contact)
    if precision not in ("float32", "float64"):
        raise ValueError(f"precision={precision!r} is unknown; allowed: ['float32', 'float64']")
    if contact == "mujoco":
        check_contact_scene(scene)
    contact_model = checked_contact_model(contact_model)
    scalar, vec, np_dtype = ((wp.float64, wp.vec2d, np.float64) if precision == "float64"
                             else (wp.float32, wp.vec2, np.float32))
    tau = np.asarray(torques, dtype=np.float64)
    if tau.ndim != 3 or tau.shape[2] != 2 or tau.shape[1] < 1:
        raise ValueError(f"torques has shape {tau.shape}; expected (N, T, 2) with T >= 1")
    if not np.all(np.isfinite(tau)):
        raise ValueError("torques contain NaN or inf; every entry must be finite")
    rows = morphology_rows(morphs, np_dtype)
    n, horizon = tau.shape[0], tau.shape[1]
    if rows.shape[0] == 1 and n > 1:
        rows = np.repeat(rows, n, axis=0)
    if rows.shape[0] != n:
        raise ValueError(f"{rows.shape[0]} morphologies for {n} torque sequences; give 1 or {n}")
    device = resolve_device(device)
    morph = wp.array(rows, dtype=scalar, device=device)
    tau_dev = wp.array(np.ascontiguousarray(tau.transpose(1, 0, 2)), dtype=vec, device=device)
    q = wp.full((horizon + 1, n), vec(math.inf, math.inf), dtype=vec, device=device)
    qd = wp.full((horizon + 1, n), vec(math.inf, math.inf), dtype=vec, device=device)
    starts = (world_pairs("q0", q0, n), world_pairs("qd0", qd0, n))
    for array, start in zip((q, qd), starts):
        wp.copy(array, wp.array(start[None].astype(np_dtype), dtype=vec, device=device), count=n)
    contacts = wp.zeros((horizon, n), dtype=int, device=device) if contact == "mujoco" else None
    elbow = wp.empty((horizon + 1, n), dtype=vec, device=device)
    ee = wp.empty((horizon + 1, n), dtype=vec, device=device)
    launch_open_loop(morph, tau_dev, q, qd, elbow, ee, dt, integrator, scene, contact, contact_model, contacts)

    def world_major(a):
        return a.numpy().transpose(1, 0, 2).astype(np.float64)

    return Trajectory(q=world_major(q), qd=world_major(qd), ee=world_major(ee), elbow=world_major(elbow), dt=dt,
                      contacts=None if contacts is None else contacts.numpy().T.copy())
