"""The records handed across the objective -> engine boundary: the worlds of a launch, what comes
back, and what the engine's last launches used.

``ProblemBatch`` builds one ``WorldBatch`` per call; every engine reads it and returns a
``RolloutResult``. Shapes and units are in the field
comments (after mujoco_warp's ``Model``/``Data``). A world is one rollout: a design row (its
policy weights), a morphology row and a target.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class WorldBatch:
    # the design rows: (n_design, weight_offset + P) float64, a numpy array or a wp.array on the
    # rollout's device (read in place); the policy weights start at column weight_offset
    weights: object
    weight_offset: int
    design_of_world: np.ndarray  # (nworld,) int32: the row of `weights` that drives each world
    morph_rows: np.ndarray  # (nworld, MORPH_WIDTH) float32, SI units, columns rows.COL_*
    targets: np.ndarray  # (nworld, 2) float32, m
    # d loss(design) / d task(world) and d loss(design) / d C_coll(world): the gradient path's seeds
    task_weight: np.ndarray  # (nworld,) float32
    collision_weight: np.ndarray  # (nworld,) float32
    bad: np.ndarray  # (n_design,) bool: non-finite design rows, neutralised before the launch

    @property
    def n_world(self) -> int:
        return len(self.design_of_world)

    @property
    def n_design(self) -> int:
        return int(self.weights.shape[0])


@dataclasses.dataclass
class RolloutResult:
    task: np.ndarray  # (nworld,) (1/T) sum_t |p_t - x*|^2, m^2
    coll: np.ndarray  # (nworld,) C_coll = dt sum_t penalty_t, m^2 s
    final_error: np.ndarray | None = None  # (nworld,) |p_T - x*|, m (forward path)
    min_distance: np.ndarray | None = None  # (nworld,) smallest capsule-obstacle distance, m (forward path)
    contact_steps: np.ndarray | None = None  # (nworld,) steps with a penetration (forward path)
    ee: np.ndarray | None = None  # (nworld, T+1, 2) m, when recorded
    q: np.ndarray | None = None  # (nworld, T+1, 2) rad, when recorded
    # gradient path: d(sum_w task_weight_w task_w + collision_weight_w C_coll_w) / d ..., per design
    grad_weights: np.ndarray | None = None  # (n_design, P) float64, flat PolicySpec layout
    grad_morph: np.ndarray | None = None  # (n_design, MORPH_WIDTH) float64, per morphology column


@dataclasses.dataclass
class EngineStats:
    """What an engine's last launches used, for ``codesign bench`` and the tests; no result reads it."""

    evaluate_bytes: int = 0  # device memory of the last evaluate
    gradient_bytes: int = 0  # device memory of the last value_and_grad
    gradient_per_step_bytes: int = 0  # of gradient_bytes, what grows with the steps held at once
    gradient_threads: int = 0  # CPU threads (slices of the worlds) the last value_and_grad ran on
