"""The contract every rollout engine keeps: the worlds of a launch in, their results out."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from .records import EngineStats, RolloutResult, WorldBatch


@runtime_checkable
class RolloutEngine(Protocol):
    """A batched closed-loop rollout on one device.

    ``evaluate`` returns per-world task, C_coll and final error (with ``metrics``, the minimum
    capsule-obstacle distance and the steps in contact; with ``record``, the trajectories).
    ``value_and_grad`` returns per-world task and C_coll and the gradients of
    sum_w (task_weight_w task_w + collision_weight_w C_coll_w) with respect to each design's policy
    weights (flat layout) and morphology row, summed over the design's worlds; with ``grad_out``
    (a float64 (n_design, >= grad_column + n_params) device array) the policy gradients are written
    there from column ``grad_column`` and ``grad_weights`` is None. ``stats`` describes the last
    launches.
    """

    stats: EngineStats

    def evaluate(self, worlds: WorldBatch, record: bool = False, metrics: bool = True) -> RolloutResult: ...

    def value_and_grad(self, worlds: WorldBatch, grad_out=None, grad_column: int = 0) -> RolloutResult: ...
