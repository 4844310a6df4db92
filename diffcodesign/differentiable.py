"""Differentiable rollouts for Warp users: the kernels launched on the caller's ``wp.Tape``.

    import warp as wp, diffcodesign as dcd
    from diffcodesign.differentiable import launch_open_loop, morphology_rows_array

    rows = morphology_rows_array([dcd.Morphology()], requires_grad=True)      # (N, MORPH_WIDTH)
    tau = wp.zeros((T, N), dtype=wp.vec2, requires_grad=True)                  # time-major torques
    q, qd, elbow, ee = (wp.zeros((T + 1, N), dtype=wp.vec2, requires_grad=True) for _ in range(4))
    q.assign(...); qd.assign(...)                                             # the start state in row 0
    tape = wp.Tape()
    with tape:
        launch_open_loop(rows, tau, q, qd, elbow, ee, dt=0.01)
        wp.launch(my_loss, ...)          # any kernel of yours on ee, q, ...
    tape.backward(loss)                  # rows.grad, tau.grad, q.grad[0], qd.grad[0]

float32 (vec2) or float64 (vec2d) arrays: the kernels are compiled for both.
``diffcodesign.torch.simulate`` is this function on torch tensors.

For the closed loop, ``record_closed_loop(problem, X)`` runs the rollout of design rows X on a
tape it returns inside a ``RecordedRollout`` (trajectories time-major in ``.arrays()``); launch
your loss kernels under ``with recorded.tape:``, call ``recorded.tape.backward(loss)`` and read the
design-space gradient with ``recorded.design_gradient()``.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .checks import check_dt, integrator_id
from .closed_loop import RecordedRollout
from .contact import ContactModel, check_contact, check_contact_scene, checked_contact_model
from .kernels import launchable as kernels
from .kernels.contact_taped import taped_step_with_contacts
from .morphology import morphology_rows


def morphology_rows_array(morphs, dtype=wp.float32, device=None, requires_grad: bool = False) -> wp.array:
    """(N, MORPH_WIDTH) morphology rows of Morphology objects as a Warp array."""
    return wp.array(morphology_rows(morphs), dtype=dtype, device=device, requires_grad=requires_grad)


def launch_open_loop(morph_rows: wp.array, torques: wp.array, q: wp.array, qd: wp.array, elbow: wp.array,
                     ee: wp.array, dt: float = 0.01, integrator: str = "euler", scene=None, contact: str = "none",
                     contact_model: ContactModel | None = None) -> None:
    """Step q, qd (T+1, N) from their row 0 under torques (T, N), then the elbow and end effector
    of every pose, recording on the active tape. One precision throughout (vec2 or vec2d).
    contact="mujoco": the links collide with the scene's obstacles through MuJoCo's soft contacts
    (contact_model, default ContactModel()); the rows' gradient then holds every column the
    contact acceleration reads (lengths, damping, radius, density, point masses) by the
    contact step's own adjoint (kernels/contact_adjoint.py)."""
    horizon, n = torques.shape
    if tuple(q.shape) != (horizon + 1, n) or tuple(qd.shape) != (horizon + 1, n):
        raise ValueError(f"q and qd have shapes {tuple(q.shape)}, {tuple(qd.shape)}; expected ({horizon + 1}, {n})")
    if morph_rows.shape[0] != n:
        raise ValueError(f"morph_rows has {morph_rows.shape[0]} rows for {n} worlds")
    scalar = wp.float64 if morph_rows.dtype == wp.float64 else wp.float32
    step_dt, integ = scalar(check_dt(dt)), integrator_id(integrator)
    if check_contact(contact) == "mujoco":
        check_contact_scene(scene)
        np_dtype = np.float64 if scalar == wp.float64 else np.float32
        obstacles = wp.array(scene.obstacle_array().astype(np_dtype), dtype=scalar, device=q.device)
        params = wp.array(checked_contact_model(contact_model).row(np_dtype), dtype=scalar, device=q.device)
        for t in range(horizon):
            wp.launch(taped_step_with_contacts, dim=n, inputs=[t, morph_rows, torques, step_dt, integ, obstacles, params],
                      outputs=[q, qd], device=q.device)
    else:
        for t in range(horizon):
            wp.launch(kernels.step, dim=n, inputs=[t, morph_rows, torques, step_dt, integ], outputs=[q, qd],
                      device=q.device)
    wp.launch(kernels.forward_kinematics, dim=(horizon + 1, n), inputs=[morph_rows, q], outputs=[elbow, ee],
              device=q.device)


def record_closed_loop(problem, X) -> RecordedRollout:
    """The closed-loop rollout of design rows X ((P, n, dim) for a ProblemBatch, (n, dim) for an
    Objective) held on a tape, with its trajectories; see the module docstring."""
    batch = getattr(problem, "batch", problem)
    X = np.asarray(X, np.float64)
    shape = X.shape  # design_gradient() comes back in the caller's shape
    X = X[None] if problem is not batch and X.ndim == 2 else X
    worlds, _ = batch._world_batch(batch._check_X(X))
    recorded = batch.rollout.record(worlds)
    recorded.problem, recorded.bad, recorded.design_shape = batch, worlds.bad, shape
    return recorded
