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

from .engine import RecordedRollout
from .morphology import morphology_rows
from .rollout import launch_open_loop

__all__ = ["launch_open_loop", "morphology_rows_array", "record_closed_loop"]


def morphology_rows_array(morphs, dtype=wp.float32, device=None, requires_grad: bool = False) -> wp.array:
    """(N, MORPH_WIDTH) morphology rows of Morphology objects as a Warp array."""
    return wp.array(morphology_rows(morphs), dtype=dtype, device=device, requires_grad=requires_grad)


def record_closed_loop(problem, X) -> RecordedRollout:
    """The closed-loop rollout of design rows X ((P, n, dim) for a ProblemBatch, (n, dim) for an
    Objective) held on a tape, with its trajectories; see the module docstring."""
    batch = getattr(problem, "batch", problem)
    X = np.asarray(X, np.float64)
    shape = X.shape  # design_gradient() comes back in the caller's shape
    X = X[None] if problem is not batch and X.ndim == 2 else X
    worlds, _ = batch.world_batch(batch.check_designs(X))
    recorded = batch.rollout.record(worlds)
    recorded.to_design = lambda weights, morph: batch.design_gradient_of(weights, morph, worlds.bad).reshape(shape)
    return recorded
